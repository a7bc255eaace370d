"""The protocol every wall treatment implements, and the registry by name."""
from __future__ import annotations

import dataclasses
from typing import Any, Callable, ClassVar, NamedTuple, Protocol, runtime_checkable

import jax.numpy as jnp

from ..operators import row_sum
from ..walls import Markers, NeumannData, WallTable, marker_pressure


class SolveInputs(NamedTuple):
    """What a treatment sees at the solve stage of a step.

    rhs_fixed: the PPE's right-hand side without the walls' part (n_fluid,); diag_f, aw_sum: the sums
    of the fluid and the wall coefficients of each row; interior: rows solved for (the others are
    Dirichlet); solve(rhs, p0): the preconditioned CG solve of the step's matrix (Dirichlet rows
    already set), returning (p, pressure.SolveInfo); p0: its warm start; p_prev: the last step's
    pressure; a_w: the wall pairs' PPE coefficients on the wall table (R, Kw); plain_offset: the
    hydrostatic offset from each marker to its wall particle (n_wall,), for the plain marker value;
    fluid_volume: dx^dim."""

    rhs_fixed: jnp.ndarray
    diag_f: jnp.ndarray
    aw_sum: jnp.ndarray
    interior: jnp.ndarray
    solve: Callable
    p0: jnp.ndarray
    p_prev: jnp.ndarray
    table: WallTable
    a_w: jnp.ndarray
    neumann: NeumannData
    markers: Markers
    plain_offset: jnp.ndarray
    fluid_volume: float

    def marker_pressure(self, p, plain=False):
        """P_w from the markers (``jisph.walls.marker_pressure``)."""
        return marker_pressure(self.markers, self.table, p, self.neumann.hydro_marker, plain, self.plain_offset)

    def wall_rhs(self, p_wall_pair):
        """The walls' part of the right-hand side for known per-pair wall pressures: sum_w a_iw p_w^(i)."""
        return self.table.to_rows(row_sum(self.a_w * p_wall_pair))


class WallSolve(NamedTuple):
    p: jnp.ndarray  # fluid pressure (n_fluid,)
    p_wall_pair: jnp.ndarray  # the wall pressure each wall pair sees, p_w^(i) (R, Kw)
    iterations: jnp.ndarray  # CG iterations of the step
    info: Any  # pressure.SolveInfo of the last solve


@runtime_checkable
class Boundary(Protocol):
    """A wall treatment: a frozen dataclass whose fields are its options.

    name: the registry key; default_marker_scale: Params.marker_scale when none is given (the marker
    at X_w + s d n); wall_diagonal(aw_sum): what the wall pairs add to each PPE row's diagonal (the
    row sums of a_iw for a treatment whose wall values are known, 0 for one that eliminates them);
    solve(inputs): the pressure of the step and the per-pair wall pressures; wall_pressure(inputs,
    p): the pressure stored at each wall particle after the step (State.p_wall)."""

    name: ClassVar[str]
    default_marker_scale: ClassVar[float]

    def wall_diagonal(self, aw_sum): ...

    def solve(self, inputs: SolveInputs) -> WallSolve: ...

    def wall_pressure(self, inputs: SolveInputs, p): ...


BOUNDARIES: dict[str, type] = {}


def options_from_table(cls, table: dict, label: str):
    """``cls(**table)`` for an option dataclass, an unknown key named with the options there are."""
    names = [f.name for f in dataclasses.fields(cls)]
    unknown = sorted(set(table) - set(names))
    if unknown:
        raise ValueError(f"{label} has no option {unknown[0]!r}; its options are {names}")
    return cls(**table)


def register(cls):
    """Class decorator: add a treatment to ``BOUNDARIES`` under ``cls.name``: a frozen dataclass whose
    options all have defaults (a scene file may name it alone), with a ``name`` of its own."""
    if not (isinstance(cls, type) and dataclasses.is_dataclass(cls) and cls.__dataclass_params__.frozen):
        raise TypeError(f"{getattr(cls, '__name__', cls)}: a wall treatment must be a frozen dataclass (its options are static)")
    for attr in ("name", "default_marker_scale", "wall_diagonal", "solve", "wall_pressure"):
        if not hasattr(cls, attr):
            raise TypeError(f"{cls.__name__}: a wall treatment needs '{attr}' (jisph.boundary.Boundary)")
    if "name" not in cls.__dict__:
        raise TypeError(f"{cls.__name__}: give the treatment a name of its own (it inherits {cls.name!r})")
    held = BOUNDARIES.get(cls.name)
    if held is not None and (held.__module__, held.__qualname__) != (cls.__module__, cls.__qualname__):
        raise ValueError(f"{cls.__name__}: the name {cls.name!r} is taken by {held.__module__}.{held.__qualname__}")
    try:
        hash(cls())
    except TypeError as e:
        raise TypeError(f"{cls.__name__}: every option needs a default and a hashable value ({e})") from None
    BOUNDARIES[cls.name] = cls
    return cls


def get_boundary(spec) -> Boundary:
    """A treatment from a registered name, a {"name": ..., option: value} table, or a treatment."""
    if isinstance(spec, str):
        spec = {"name": spec}
    if isinstance(spec, dict):
        spec = dict(spec)
        name = spec.pop("name", "mvmrg")  # a table without a name: options of the default treatment
        if name not in BOUNDARIES:
            raise ValueError(f"boundary = {name!r} is not one of {sorted(BOUNDARIES)}")
        return options_from_table(BOUNDARIES[name], spec, f"boundary '{name}'")
    if not isinstance(spec, type) and type(spec) is BOUNDARIES.get(getattr(spec, "name", None)):
        return spec  # an instance of a registered treatment (not the class, not an unregistered subclass)
    raise ValueError(f"boundary must be a registered treatment's name, a table with 'name', or a treatment "
                     f"(one of {sorted(BOUNDARIES)}), got {spec!r}")
