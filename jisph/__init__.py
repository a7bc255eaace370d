"""jisph: differentiable incompressible SPH (stabilized ISPH) in JAX."""
__version__ = "0.1.0"

from . import effects, geometry, kernels, neighbors, operators, pressure, scenes, sensors
from .config import Config, time_step
from .run import History, RunFailed, rollout, simulate
from .scene import Body, Scene, Sensor
from .state import Diagnostics, Params, State
from .step import Solver, default_params, make_solver

__all__ = [
    "Body", "Config", "Diagnostics", "History", "Params", "RunFailed", "Scene", "Sensor", "Solver", "State",
    "default_params", "effects", "geometry", "kernels", "make_solver", "neighbors", "operators", "pressure",
    "rollout", "scenes", "sensors", "simulate", "time_step",
]
