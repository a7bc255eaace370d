"""Scene files: a run described in TOML (read with the stdlib ``tomllib``), checked before anything is
compiled.

A scene file names a scene builder and sets what the run needs::

    scene = "lobovsky"          # a key of jisph.scenes.SCENES, or a builder of the user's own:
                                # "my_scenes.py:column" (a file, relative to this scene file) or
                                # "my_package.scenes:column" (an importable module); required
    description = "free text"   # optional, copied into the run's metadata
    end_time = 0.5              # s (required; may come from --set end_time=...)
    output_interval = 0.02      # s between particle snapshots (default: end_time / 10)
    sensor_interval = 0.001     # s between sensor samples (default: every step)
    speed_limit = 3.0           # the run fails once a particle is faster than this multiple of the
                                # scene's velocity scale (default 3; "none" switches the check off)

    [parameters]                # keyword arguments of the scene builder (see `jisph scenes`)
    dim = 2
    dx = 0.01
    water_height = 0.3
    gate_speed = 4.53           # an argument that may be None takes the string "none"

    [config]                    # fields of jisph.Config (kernel, h_over_dx_max, cfl, dt, dtype, ...)
    h_over_dx_max = 1.4

    [config.boundary]           # the wall treatment (jisph.boundary.BOUNDARIES) and its options; or
    name = "pseudo_neumann"     # boundary = "pseudo_neumann" in [config] for its defaults
    marker = "plain"

    [config.ppe]                # option tables: ppe, surface, walls, guard, packing, time_step
    tol = 1e-5                  # (see `jisph scenes`)

    [config.time_step]          # a step chosen per chunk from the speeds reached (jisph.timestep)
    adaptive = true

    [params]                    # h_over_dx, marker_scale, relaxation_time, sound_speed (jisph.default_params;
    h_over_dx = 1.3             # marker_scale defaults to 1 under mvmrg, 2 under pseudo_neumann)

    [effects]
    particle_shifting = false   # false removes an effect of the scene, true adds one with its defaults

    [effects.laminar_viscosity] # parameters of an effect (the arguments of its builder in
    nu = 1e-6                   # jisph.effects.EFFECTS); an effect the scene lacks is added

    [[sensors]]                 # if the key is given, these sensors replace the scene's (sensors = []
    name = "s2"                 # removes them all)
    position = [1.61, 0.015]    # m, dim numbers
    normal = [-1.0, 0.0]        # into the fluid, dim numbers, not zero (normalised here)
    face = 0.0042               # m, optional (default 0: a point)

Overrides (``--set`` on the command line) are ``key=value`` with a dotted key, for example
``parameters.dx=0.02``, ``config.boundary=pseudo_neumann``, ``config.ppe.tol=1e-6``, ``end_time=1``,
``effects.particle_shifting=false``; the value is read as a TOML value and, if it is not one, taken as a
bare string. They are applied to the file's table before it is checked.

Everything is checked before any JAX compilation: unknown keys at any level, an unknown scene or
effect, builder arguments the builder does not take (``inspect.signature``), values of the wrong type
(from the annotations or defaults), non-positive times, ``h_over_dx`` outside [1, h_over_dx_max],
sensors with the wrong number of coordinates or a zero normal, and whatever ``Config`` and the builder
reject themselves. Each problem raises ``SceneFileError`` (a ``ValueError``) whose message reads
``<file>: <dotted key>: <problem>`` and lists the allowed keys or the range.

``load_scene_file(path_or_name, overrides)`` returns a ``RunSpec`` (the scene is built: numpy only);
``build(spec)`` returns ``(solver, params)``. A bare scene name instead of a path means
``scene = NAME`` with every other key at its default (``end_time`` must then come from an override).
"""
from __future__ import annotations

import dataclasses
import inspect
import math
import os
import tomllib
import types
import typing
from dataclasses import dataclass

from . import effects as fx
from .config import Config
from .run import SPEED_LIMIT
from .scene import Scene, Sensor
from .scenes import SCENES
from .step import default_params
from .validate import InputError

__all__ = ["SceneFileError", "RunSpec", "load_scene_file", "parse_overrides", "apply_overrides", "build",
           "dump_toml", "builder_parameters", "config_fields", "effect_parameters", "TOP_LEVEL_KEYS"]

TOP_LEVEL_KEYS = ("scene", "description", "end_time", "output_interval", "sensor_interval", "speed_limit", "parameters",
                  "config", "params", "effects", "sensors")
SENSOR_KEYS = ("name", "position", "normal", "face")
DEFAULT_SNAPSHOTS = 10  # output_interval defaults to end_time / DEFAULT_SNAPSHOTS


class SceneFileError(ValueError):
    """A problem in a scene file or an override: ``key`` is the dotted key, ``source`` the file."""

    def __init__(self, source: str, key: str, problem: str):
        self.source, self.key, self.problem = source, key, problem
        super().__init__(f"{source}: {key}: {problem}" if key else f"{source}: {problem}")


@dataclass(frozen=True, eq=False)
class RunSpec:
    """A checked run description. ``scene`` is built (sensors and effects of the file applied);
    ``params`` holds plain floats (``build`` makes the ``Params`` pytree)."""

    scene: Scene
    config: Config
    params: dict  # h_over_dx, marker_scale, relaxation_time, sound_speed
    end_time: float
    output_interval: float
    sensor_interval: float | None
    scene_name: str  # the key of SCENES, or a user's builder FILE.py:FUNCTION (absolute) / MODULE:FUNCTION
    parameters: dict  # the builder's arguments, defaults filled in
    data: dict  # the file's table with the overrides applied
    source: str  # the file path, or "scene 'NAME'"
    source_text: str = ""  # the file as written ("" for a bare scene name)
    overrides: tuple = ()
    description: str = ""
    path: str | None = None
    speed_limit: float | None = SPEED_LIMIT  # x the scene's velocity scale; None: no check
    warnings: tuple = ()  # the JisphWarnings of loading (values outside their verified range), kept for the metadata

    @property
    def name(self) -> str:
        """File stem, or the scene name."""
        if self.path:
            return os.path.splitext(os.path.basename(self.path))[0]
        return self.scene_name.rpartition(":")[2]  # a user's builder: its function's name

    def effective_toml(self) -> str:
        """The scene file that reproduces this spec: the original text if nothing was overridden,
        else the table with the overrides applied (comments are then lost)."""
        if self.source_text and not self.overrides and tomllib.loads(self.source_text).get("scene") == self.scene_name:
            return self.source_text
        head = [f"# generated by jisph from {self.source}"]
        if self.overrides:
            head.append("# overrides: " + " ".join(self.overrides))
        return "\n".join(head) + "\n" + dump_toml(self.data)

    def resolved(self) -> dict:
        """JSON-able description of everything resolved (for run metadata)."""
        sc = self.scene
        return dict(
            scene=self.scene_name,
            parameters=_jsonable(self.parameters),
            config=_jsonable(config_table(self.config)),
            params=_jsonable(self.params),
            effects={e.name: _jsonable(_effect_values(e)) for e in sc.effects},
            sensors=[dict(name=s.name, position=list(map(float, s.position)), normal=list(map(float, s.normal)),
                          face=float(s.face)) for s in sc.sensors],
            end_time=self.end_time,
            output_interval=self.output_interval,
            sensor_interval=self.sensor_interval,
            speed_limit=self.speed_limit,
        )


# ----------------------------------------------------------------------------------------------- introspection

def _type_hints(obj) -> dict:
    try:
        return typing.get_type_hints(obj)
    except Exception:  # unresolvable annotations: fall back to the defaults' types
        return {}


def builder_parameters(builder) -> dict:
    """name -> (annotation or None, default or inspect.Parameter.empty) of a builder's keyword arguments."""
    hints = _type_hints(builder)
    out = {}
    for name, p in inspect.signature(builder).parameters.items():
        if p.kind in (p.VAR_POSITIONAL, p.VAR_KEYWORD):
            continue
        out[name] = (hints.get(name), p.default)
    return out


def config_fields() -> dict:
    """The keys of [config]: scalar Config field -> (annotation, default); option table (walls,
    surface, ppe, guard) -> {option: (annotation, default)}; ``boundary`` -> {treatment name:
    {option: (annotation, default)}}."""
    from .boundary import BOUNDARIES
    from .config import OPTIONS

    out = {}
    for name, (tp, d) in _dataclass_fields(Config).items():
        if name == "boundary":
            out[name] = {b: _dataclass_fields(cls) for b, cls in BOUNDARIES.items()}
        elif name in OPTIONS:
            out[name] = _dataclass_fields(OPTIONS[name])
        else:
            out[name] = (tp, d)
    return out


def _dataclass_fields(cls) -> dict:
    """field -> (annotation or None, default or inspect.Parameter.empty)."""
    hints = _type_hints(cls)
    out = {}
    for f in dataclasses.fields(cls):
        if f.default is not dataclasses.MISSING:
            d = f.default
        elif f.default_factory is not dataclasses.MISSING:
            d = f.default_factory()
        else:
            d = inspect.Parameter.empty
        out[f.name] = (hints.get(f.name), d)
    return out


def config_table(config: Config) -> dict:
    """A Config as the [config] table that rebuilds it (the treatment as {"name": ..., options})."""
    out = {}
    for f in dataclasses.fields(config):
        v = getattr(config, f.name)
        if f.name == "boundary":
            out[f.name] = {"name": v.name, **dataclasses.asdict(v)}
        elif dataclasses.is_dataclass(v):
            out[f.name] = dataclasses.asdict(v)
        else:
            out[f.name] = v
    return out


def _load_config(ck, table) -> Config:
    """The [config] table as a Config: each key checked against its field or option, old flat keys
    named with what replaced them, each value the option itself refuses named by its dotted key."""
    from .boundary import BOUNDARIES
    from .config import OPTIONS, renamed

    fields = config_fields()
    for k in table:
        why = renamed(k)
        if why:
            raise ck.error(f"config.{k}", why)
    ck.keys(table, tuple(fields), "config")
    kw = {}
    for k, v in table.items():
        if k == "boundary":
            kw[k] = _load_boundary(ck, v, BOUNDARIES)
        elif k in OPTIONS:
            opts = ck.fields(v if isinstance(v, dict) else ck.table(table, k), fields[k], f"config.{k}")
            for o, ov in opts.items():  # name the option the class rejects
                try:
                    OPTIONS[k](**{o: ov})
                except ValueError as e:
                    raise ck.error(f"config.{k}.{o}", str(e)) from None
            kw[k] = OPTIONS[k](**opts)
        else:
            kw[k] = ck.value(v, f"config.{k}", *fields[k])
            try:
                Config(**{k: kw[k]})
            except ValueError as e:
                raise ck.error(f"config.{k}", str(e)) from None
    try:
        return Config(**kw)
    except ValueError as e:
        raise ck.error("config", str(e)) from None


def _load_boundary(ck, v, registry):
    """``config.boundary``: a registered treatment's name, or a table with ``name`` (default
    "mvmrg") and that treatment's options."""
    spec = {"name": v} if isinstance(v, str) else v
    if not isinstance(spec, dict):
        raise ck.error("config.boundary", f"expected a treatment's name or a table, got {_type_name(v)} {v!r}")
    spec = dict(spec)
    name = spec.pop("name", "mvmrg")
    if name not in registry:
        raise ck.error("config.boundary" + (".name" if not isinstance(v, str) else ""),
                       f"{name!r} is not a wall treatment; allowed: " + ", ".join(registry))
    cls = registry[name]
    opts = ck.fields(spec, _dataclass_fields(cls), "config.boundary")
    for o, ov in opts.items():
        try:
            cls(**{o: ov})
        except ValueError as e:
            raise ck.error(f"config.boundary.{o}", str(e)) from None
    return cls(**opts)


def params_fields() -> dict:
    """Keys of [params] -> (annotation, default): the arguments of ``default_params`` but scene/boundary."""
    bp = builder_parameters(default_params)
    return {k: v for k, v in bp.items() if k not in ("scene", "boundary")}


def effect_parameters(name: str) -> dict:
    return builder_parameters(fx.EFFECTS[name])


def _effect_values(e) -> dict:
    vals = dict(e.defaults)
    if e.body_force is not None and e.name in fx.EFFECTS and "g" in effect_parameters(e.name):
        vals["g"] = tuple(e.body_force)
    return vals


# ----------------------------------------------------------------------------------------------- value checks

class _Mismatch(Exception):
    pass


def _type_name(v) -> str:
    return {bool: "a boolean", int: "an integer", float: "a number", str: "a string", list: "an array",
            dict: "a table"}.get(type(v), type(v).__name__)


def _describe(tp, default=inspect.Parameter.empty) -> str:
    if tp is None:
        if isinstance(default, tuple):
            return "an array of finite numbers"
        tp = type(default) if default not in (None, inspect.Parameter.empty) else None
        if tp is None:
            return "any value"
    origin = typing.get_origin(tp)
    if origin in (typing.Union, types.UnionType):
        args = [a for a in typing.get_args(tp) if a is not type(None)]
        d = " or ".join(_describe(a) for a in args)
        return d + ' or "none"' if type(None) in typing.get_args(tp) else d
    return {float: "a finite number", int: "an integer", str: "a string", bool: "a boolean"}.get(tp, str(tp))


def _coerce(v, tp, default=inspect.Parameter.empty, allow_inf=False):
    """Check ``v`` against annotation ``tp`` (or the default's type when tp is None); return the
    converted value or raise _Mismatch."""
    if tp is None:
        if isinstance(default, tuple):
            if not isinstance(v, list) or not all(isinstance(e, (int, float)) and not isinstance(e, bool) for e in v):
                raise _Mismatch
            out = tuple(float(e) for e in v)
            if not all(math.isfinite(e) for e in out):
                raise _Mismatch
            return out
        if default in (None, inspect.Parameter.empty):
            return v
        tp = float if isinstance(default, float) else type(default)
    origin = typing.get_origin(tp)
    if origin in (typing.Union, types.UnionType):
        args = typing.get_args(tp)
        if type(None) in args and (v is None or (isinstance(v, str) and v.strip().lower() == "none")):
            return None
        for a in args:
            if a is type(None):
                continue
            try:
                return _coerce(v, a, allow_inf=allow_inf)
            except _Mismatch:
                pass
        raise _Mismatch
    if tp is bool:
        if isinstance(v, bool):
            return v
        raise _Mismatch
    if tp is int:
        if isinstance(v, int) and not isinstance(v, bool):
            return v
        raise _Mismatch
    if tp is float:
        if isinstance(v, (int, float)) and not isinstance(v, bool):
            v = float(v)
            if math.isnan(v) or (math.isinf(v) and not allow_inf):
                raise _Mismatch
            return v
        raise _Mismatch
    if tp is str:
        if isinstance(v, str):
            return v
        raise _Mismatch
    return v  # an annotation we do not check


class _Checker:
    def __init__(self, source: str, override_keys=()):
        self.source = source
        self.override_keys = tuple(override_keys)

    def error(self, key, problem) -> SceneFileError:
        k = key.replace("[", ".").replace("]", "")  # sensors[0].name -> sensors.0.name
        hits = [o for o in self.override_keys if k == o or k.startswith(o + ".") or o.startswith(k + ".")]
        if hits:
            problem += " (set by --set " + ", ".join(hits) + ")"
        return SceneFileError(self.source, key, problem)

    def keys(self, table, allowed, prefix):
        for k in table:
            if k not in allowed:
                key = f"{prefix}.{k}" if prefix else k
                raise self.error(key, "unknown key; allowed: " + (", ".join(allowed) if allowed else
                                                                  "none (it takes no keys)"))

    def fields(self, table, fields, prefix):
        """Check ``table``'s keys against ``fields`` (name -> (type, default)) and coerce its values."""
        self.keys(table, tuple(fields), prefix)
        return {k: self.value(v, f"{prefix}.{k}", *fields[k]) for k, v in table.items()}

    def table(self, data, key):
        v = data.get(key, {})
        if not isinstance(v, dict):
            raise self.error(key, f"expected a table, got {_type_name(v)} {v!r}")
        return v

    def value(self, v, key, tp, default=inspect.Parameter.empty, allow_inf=False):
        try:
            return _coerce(v, tp, default, allow_inf)
        except _Mismatch:
            raise self.error(key, f"expected {_describe(tp, default)}, got {_type_name(v)} {v!r}") from None

    def positive(self, v, key, required=False):
        if v is None:
            if required:
                raise self.error(key, "required (a time in s > 0; add it to the file or use --set "
                                      f"{key}=...)")
            return None
        v = self.value(v, key, float)
        if not v > 0:
            raise self.error(key, f"must be > 0 (s), got {v}")
        return v


# ----------------------------------------------------------------------------------------------- overrides

def _parse_value(text: str):
    try:
        return tomllib.loads(f"v = {text}")["v"]
    except tomllib.TOMLDecodeError:
        return text.strip()


def parse_overrides(overrides) -> list[tuple[str, object]]:
    """``["a.b=1", ...]`` -> ``[("a.b", 1), ...]``; values read as TOML, else bare strings."""
    out = []
    for o in overrides:
        if "=" not in o:
            raise SceneFileError("--set", o, "expected key=value (e.g. parameters.dx=0.02)")
        key, text = o.split("=", 1)
        key = key.strip()
        parts = key.split(".")
        if not key or any(not p.strip() for p in parts):
            raise SceneFileError("--set", o, "empty key (expected key=value with a dotted key, e.g. parameters.dx=0.02)")
        out.append((".".join(p.strip() for p in parts), _parse_value(text)))
    return out


def apply_overrides(data: dict, overrides) -> dict:
    """A copy of ``data`` with ``[(dotted key, value), ...]`` set (intermediate tables created; an
    effect switched off by ``false`` becomes a table when one of its parameters is set)."""
    import copy

    data = copy.deepcopy(data)
    for key, value in overrides:
        parts = key.split(".")
        node = data
        for i, p in enumerate(parts[:-1]):
            nxt = node.get(p)
            if isinstance(nxt, str) and parts[:i + 1] == ["config", "boundary"]:  # a treatment by name
                nxt = node[p] = {"name": nxt}
            if nxt is None or isinstance(nxt, bool):
                nxt = node[p] = {}
            elif not isinstance(nxt, dict):
                where = ".".join(parts[: i + 1])
                raise SceneFileError("--set", key, f"{where} is {_type_name(nxt)}, not a table"
                                     + ("; set sensors whole, e.g. sensors=[{name=\"s\", position=[0.1, 0.0], "
                                        "normal=[0.0, 1.0]}]" if p == "sensors" else ""))
            node = nxt
        node[parts[-1]] = value
    return data


# ----------------------------------------------------------------------------------------------- loading

def _read(path_or_name):
    """(data, text, source, path)."""
    s = os.fspath(path_or_name)
    if os.path.isfile(s):
        try:
            with open(s, "rb") as f:
                raw = f.read()
        except OSError as e:
            raise SceneFileError(s, "", f"cannot be read: {e.strerror}") from None
        try:
            text = raw.decode("utf-8-sig")  # a byte-order mark, as some editors write, is not TOML
        except UnicodeDecodeError as e:
            raise SceneFileError(s, "", f"not UTF-8 text (byte {e.start}: {raw[e.start:e.start + 1]!r}); save it as "
                                        "UTF-8") from None
        try:
            data = tomllib.loads(text)
        except tomllib.TOMLDecodeError as e:
            raise SceneFileError(s, "", f"not valid TOML: {e}") from None
        return data, text, s, s
    if is_builder_ref(s):  # a user's builder, FILE.py:FUNCTION or MODULE:FUNCTION
        return {"scene": s}, "", f"scene {s!r}", None
    if s.endswith(".toml") or os.sep in s or "/" in s:
        raise SceneFileError(s, "", "no such scene file")
    if s in SCENES:
        return {"scene": s}, "", f"scene {s!r}", None
    raise SceneFileError(s, "scene", "neither a scene file nor a scene name; scenes: " + ", ".join(SCENES))


def is_builder_ref(name: str) -> bool:
    """``FILE.py:FUNCTION`` or ``MODULE:FUNCTION`` (a scene builder outside jisph.scenes.SCENES)."""
    head, sep, func = name.rpartition(":")
    return bool(sep and head and func.isidentifier() and not os.path.isdir(head))


def resolve_builder(ck, name: str, base_dir: str | None):
    """``(builder, reference)`` for the scene key: a name of SCENES, or a user's builder
    ``FILE.py:FUNCTION`` (FILE relative to ``base_dir``, the scene file's folder; the reference made
    absolute so a copy of the file elsewhere, e.g. a run's scene.toml, still finds it) or
    ``MODULE:FUNCTION``."""
    import importlib
    import importlib.util
    import sys

    if name in SCENES:
        return SCENES[name], name
    if not is_builder_ref(name):
        raise ck.error("scene", f"unknown scene {name!r}; allowed: " + ", ".join(SCENES)
                       + ', or a builder of your own as "FILE.py:FUNCTION" or "MODULE:FUNCTION"')
    head, _, func = name.rpartition(":")
    if head.endswith(".py"):
        path = head if os.path.isabs(head) else os.path.join(base_dir or os.getcwd(), head)
        path = os.path.normpath(os.path.abspath(path))
        if not os.path.isfile(path):
            raise ck.error("scene", f"{name!r}: no such file {path}")
        mod_name = "jisph_user_scene_" + "".join(c if c.isalnum() else "_" for c in path)
        module = sys.modules.get(mod_name)
        if module is None:
            spec = importlib.util.spec_from_file_location(mod_name, path)
            module = importlib.util.module_from_spec(spec)
            try:
                spec.loader.exec_module(module)
            except Exception as e:
                raise ck.error("scene", f"{name!r}: importing {path} failed: {type(e).__name__}: {e}") from None
            sys.modules[mod_name] = module
        ref = f"{path}:{func}"
    else:
        try:
            module = importlib.import_module(head)
        except ImportError as e:
            raise ck.error("scene", f"{name!r}: cannot import module {head!r}: {e}") from None
        ref = name
    builder = getattr(module, func, None)
    if not callable(builder):
        raise ck.error("scene", f"{name!r}: {getattr(module, '__file__', head)} has no function {func!r}")
    return builder, ref


def _load_params(ck, prtab, config) -> dict:
    """[params] as plain floats: marker_scale defaults to the treatment's."""
    pfields = params_fields()
    ck.keys(prtab, tuple(pfields), "params")
    params = {}
    for k, (tp, default) in pfields.items():
        if k in prtab:
            tp = (float | None) if k == "marker_scale" else float  # marker_scale "none": by boundary
            v = ck.value(prtab[k], f"params.{k}", tp, allow_inf=(k in ("relaxation_time", "sound_speed")))
        else:
            v = default
        params[k] = v
    if params.get("marker_scale") is None:
        params["marker_scale"] = config.boundary.default_marker_scale
    lo, hi = 1.0, config.h_over_dx_max
    if not lo <= params["h_over_dx"] <= hi:
        raise ck.error("params.h_over_dx", f"{params['h_over_dx']} outside [{lo}, {hi}] (the upper end is "
                                           "config.h_over_dx_max)")
    for k in ("marker_scale", "relaxation_time", "sound_speed"):
        if not params[k] > 0:
            raise ck.error(f"params.{k}", f"must be > 0, got {params[k]}")
    return params


def _apply_effects(ck, scene, eff_args):
    """The scene with the file's [effects] removed, added or re-parametrised (checked values)."""
    dim = scene.dim
    effs = list(scene.effects)
    for ename, val in eff_args.items():
        key = f"effects.{ename}"
        idx = next((i for i, e in enumerate(effs) if e.name == ename), None)
        if val is False:
            if idx is not None:
                effs.pop(idx)
            continue
        current = _effect_values(effs[idx]) if idx is not None else {}
        if val is True:
            if idx is None:
                val = {}
            else:
                continue
        if ename == "gravity" and "g" not in {**current, **val}:
            current["g"] = (0.0, -9.81) + ((0.0,) if dim == 3 else ())
        merged = {**current, **val}
        if "g" in merged and len(merged["g"]) != dim:
            raise ck.error(f"{key}.g", f"expected {dim} numbers (the scene is {dim}-D), got {list(merged['g'])}")
        try:
            new = fx.EFFECTS[ename](**merged)
        except InputError as e:
            raise ck.error(e.key, e.problem) from None
        except (ValueError, TypeError) as e:
            raise ck.error(key, str(e)) from None
        if idx is None:
            effs.append(new)
        else:
            effs[idx] = new
    return dataclasses.replace(scene, effects=tuple(effs))


def _load_sensors(ck, sens_data, dim):
    """[[sensors]] as Sensors (structure checked before the build, dimension here)."""
    sensors = []
    seen = set()
    for i, s in enumerate(sens_data):
        key = f"sensors[{i}]"
        for req in ("name", "position", "normal"):
            if req not in s:
                raise ck.error(f"{key}.{req}", "required (a sensor needs name, position, normal; face optional)")
        sname = ck.value(s["name"], f"{key}.name", str)
        if sname in seen:
            raise ck.error(f"{key}.name", f"duplicate sensor name {sname!r}")
        seen.add(sname)
        pos = ck.value(s["position"], f"{key}.position", None, (0.0,))
        nrm = ck.value(s["normal"], f"{key}.normal", None, (0.0,))
        for k, v in (("position", pos), ("normal", nrm)):
            if len(v) != dim:
                raise ck.error(f"{key}.{k}", f"expected {dim} numbers (the scene is {dim}-D), got {list(v)}")
        norm = math.sqrt(sum(c * c for c in nrm))
        if not norm > 0:
            raise ck.error(f"{key}.normal", "must not be zero (the unit normal into the fluid)")
        face = ck.value(s.get("face", 0.0), f"{key}.face", float)
        if face < 0:
            raise ck.error(f"{key}.face", f"must be >= 0 (m), got {face}")
        sensors.append(Sensor(sname, tuple(pos), tuple(c / norm for c in nrm), face))
    return tuple(sensors)


def load_scene_file(path_or_name, overrides=()) -> RunSpec:
    """Read, override and check a scene file (or a bare scene name); build the scene (numpy only).
    Its JisphWarnings are raised again after loading and kept in ``spec.warnings``."""
    import warnings

    from .validate import JisphWarning, collected

    with collected() as msgs:
        spec = _load_scene_file(path_or_name, overrides)
    for m in msgs:
        warnings.warn(m, JisphWarning, stacklevel=2)
    return dataclasses.replace(spec, warnings=tuple(msgs))


def _load_scene_file(path_or_name, overrides=()) -> RunSpec:
    overrides = tuple(overrides)
    data, text, source, path = _read(path_or_name)
    parsed = parse_overrides(overrides)
    data = apply_overrides(data, parsed)
    ck = _Checker(source, [k for k, _ in parsed])
    ck.keys(data, TOP_LEVEL_KEYS, "")

    # scene and times
    if "scene" not in data:
        raise ck.error("scene", "required; one of " + ", ".join(SCENES))
    name = ck.value(data["scene"], "scene", str)
    builder, ref = resolve_builder(ck, name, os.path.dirname(os.path.abspath(path)) if path else None)
    if ref != name:  # the user's file made absolute: the run's scene.toml resumes from anywhere
        data = dict(data, scene=ref)
        name = ref
    description = ck.value(data.get("description", ""), "description", str)
    end_time = ck.positive(data.get("end_time"), "end_time", required=True)
    output_interval = ck.positive(data.get("output_interval"), "output_interval")
    if output_interval is None:
        output_interval = end_time / DEFAULT_SNAPSHOTS
    sensor_interval = ck.positive(data.get("sensor_interval"), "sensor_interval")
    if sensor_interval is not None and sensor_interval > end_time:  # it recorded no sample at all
        raise ck.error("sensor_interval", f"{sensor_interval} s is longer than end_time ({end_time} s)")
    speed_limit = data.get("speed_limit", SPEED_LIMIT)
    if isinstance(speed_limit, str) and speed_limit.lower() == "none":
        speed_limit = None
    else:
        speed_limit = ck.value(speed_limit, "speed_limit", float)
        if not speed_limit > 0:
            raise ck.error("speed_limit", f"must be > 0 (a multiple of the scene's velocity scale) or \"none\", got {speed_limit}")

    # builder arguments
    bparams = builder_parameters(builder)
    kwargs = ck.fields(ck.table(data, "parameters"), bparams, "parameters")
    if "dim" in kwargs and kwargs["dim"] not in (2, 3):
        raise ck.error("parameters.dim", f"must be 2 or 3, got {kwargs['dim']}")
    resolved = {k: (kwargs[k] if k in kwargs else d) for k, (_, d) in bparams.items()}

    # config
    config = _load_config(ck, ck.table(data, "config"))

    params = _load_params(ck, ck.table(data, "params"), config)

    # effects: checked before the (numpy) scene build
    etab = ck.table(data, "effects")
    eff_args = {}
    for ename, val in etab.items():
        key = f"effects.{ename}"
        if ename not in fx.EFFECTS:
            raise ck.error(key, "unknown effect; allowed: " + ", ".join(fx.EFFECTS))
        if isinstance(val, bool):
            eff_args[ename] = val
            continue
        if not isinstance(val, dict):
            raise ck.error(key, f"expected a table of parameters, true or false; got {_type_name(val)} {val!r}")
        eparams = effect_parameters(ename)
        eff_args[ename] = ck.fields(val, eparams, key)

    # sensors: structure checked now, dimension after the build
    sens_data = data.get("sensors")
    if sens_data is not None:
        if not isinstance(sens_data, list) or not all(isinstance(s, dict) for s in sens_data):
            raise ck.error("sensors", "expected an array of tables ([[sensors]] with name, position, normal, face)")
        for i, s in enumerate(sens_data):
            ck.keys(s, SENSOR_KEYS, f"sensors[{i}]")

    # the scene
    try:
        scene = builder(**kwargs)
    except InputError as e:  # a builder's (or the scene's) range check names its argument
        raise ck.error(e.key if e.key.startswith(("effects.", "params.")) else f"parameters.{e.key}", e.problem) from None
    except (ValueError, TypeError, OSError) as e:  # OSError: a data file not found
        raise ck.error("parameters", str(e)) from None
    except Exception as e:  # a user's builder failing in its own way: name it, no traceback
        raise ck.error("scene", f"{name!r} raised {type(e).__name__}: {e}") from None
    if not isinstance(scene, Scene):
        raise ck.error("scene", f"{name!r} returned {type(scene).__name__}, not a jisph.Scene")
    dim = scene.dim

    scene = _apply_effects(ck, scene, eff_args)

    if sens_data is not None:
        scene = dataclasses.replace(scene, sensors=_load_sensors(ck, sens_data, dim))

    return RunSpec(scene=scene, config=config, params=params, end_time=end_time, output_interval=output_interval,
                   sensor_interval=sensor_interval, speed_limit=speed_limit, scene_name=name, parameters=resolved, data=data, source=source,
                   source_text=text, overrides=overrides, description=description, path=path)


def build(spec: RunSpec):
    """``(solver, params)`` for a spec. Builds the step (nothing is compiled until the first run). A
    spec with ``config.dtype = "float64"`` switches on ``jax_enable_x64`` (a global JAX setting)."""
    import jax

    from .step import make_solver

    if spec.config.dtype == "float64" and not jax.config.jax_enable_x64:
        jax.config.update("jax_enable_x64", True)
    params = default_params(spec.scene, boundary=spec.config.boundary, **spec.params)
    return make_solver(spec.scene, spec.config, params), params


# ----------------------------------------------------------------------------------------------- writing TOML

def _jsonable(v):
    if isinstance(v, dict):
        return {str(k): _jsonable(e) for k, e in v.items()}
    if isinstance(v, (list, tuple)):
        return [_jsonable(e) for e in v]
    if hasattr(v, "tolist"):  # numpy / jax scalars and arrays
        return _jsonable(v.tolist())
    return v


def _toml_key(k: str) -> str:
    import re

    return k if re.fullmatch(r"[A-Za-z0-9_-]+", k) else '"' + k.replace("\\", "\\\\").replace('"', '\\"') + '"'


def _toml_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if math.isnan(v):
            return "nan"
        if math.isinf(v):
            return "inf" if v > 0 else "-inf"
        return repr(v)
    if isinstance(v, str):
        return '"' + v.replace("\\", "\\\\").replace('"', '\\"').replace("\n", "\\n") + '"'
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_toml_value(e) for e in v) + "]"
    if isinstance(v, dict):
        return "{" + ", ".join(f"{_toml_key(k)} = {_toml_value(e)}" for k, e in v.items()) + "}"
    if v is None:
        return '"none"'
    raise TypeError(f"cannot write {type(v).__name__} as TOML")


def dump_toml(data: dict) -> str:
    """TOML text for a scene table (scalars and arrays first, then tables, arrays of tables last)."""
    lines = []

    def emit(table, prefix):
        scalars = {k: v for k, v in table.items() if not isinstance(v, dict)
                   and not (isinstance(v, list) and v and all(isinstance(e, dict) for e in v))}
        for k, v in scalars.items():
            lines.append(f"{_toml_key(k)} = {_toml_value(v)}")
        for k, v in table.items():
            if isinstance(v, dict):
                name = f"{prefix}.{_toml_key(k)}" if prefix else _toml_key(k)
                lines.append("")
                lines.append(f"[{name}]")
                emit(v, name)
        for k, v in table.items():
            if isinstance(v, list) and v and all(isinstance(e, dict) for e in v):
                name = f"{prefix}.{_toml_key(k)}" if prefix else _toml_key(k)
                for e in v:
                    lines.append("")
                    lines.append(f"[[{name}]]")
                    for kk, vv in e.items():
                        lines.append(f"{_toml_key(kk)} = {_toml_value(vv)}")

    emit(data, "")
    return "\n".join(lines).lstrip("\n") + "\n"
