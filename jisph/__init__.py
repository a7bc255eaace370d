"""jisph: differentiable incompressible SPH (stabilized ISPH) in JAX."""
__version__ = "0.1.0"

import os as _os

# XLA:CPU's YNNPACK fusions (jaxlib 0.10) made the step slower: 2-D dam break, same state, interleaved
# runs on 2 cores with one other job: dx 10 mm 37-41 against 48-52 ms per step with them, dx 5 mm
# 86-98 against 150-186 ms. Turned off here, before jax starts its CPU backend, unless XLA_FLAGS
# already sets them or JISPH_KEEP_XLA_FLAGS=1 (the flag is read when the backend starts: importing
# jisph after the first jax computation leaves it as it was).
_YNN_OFF = "--xla_cpu_experimental_ynn_fusion_type="
if _os.environ.get("JISPH_KEEP_XLA_FLAGS") != "1" and "xla_cpu_experimental_ynn_fusion_type" not in _os.environ.get("XLA_FLAGS", ""):
    _os.environ["XLA_FLAGS"] = (_os.environ.get("XLA_FLAGS", "") + " " + _YNN_OFF).strip()

from . import boundary, effects, geometry, kernels, neighbors, operators, pressure, scenes, sensors, validate
from .config import Config, time_step
from .run import History, RunFailed, enable_compilation_cache, rollout, simulate
from .scene import Body, Scene, Sensor
from .state import Diagnostics, Params, State
from .step import Solver, default_params, make_solver

__all__ = [
    "Body", "Config", "Diagnostics", "boundary", "History", "Params", "RunFailed", "Scene", "Sensor", "Solver", "State",
    "default_params", "effects", "enable_compilation_cache", "geometry", "kernels", "make_solver", "neighbors", "operators", "pressure",
    "rollout", "scenes", "sensors", "simulate", "time_step", "validate",
]
