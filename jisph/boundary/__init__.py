"""Wall treatments: how the walls enter the pressure equation and what pressure each wall pair
sees (docs/method.md step 4).

A treatment is a frozen dataclass (hashable, so its options are static under ``jit``) implementing
``jisph.boundary.base.Boundary``; ``register`` adds it to ``BOUNDARIES`` under its ``name``, which is
what scene files (``config.boundary = "NAME"`` or a ``[config.boundary]`` table) and ``--set`` use.
A new treatment is one module with one registered class; step.py, config.py and the scene-file
loader need no change.

- ``mvmrg``: marker on the surface, the Neumann condition solved in the PPE (the seed paper's MVMRG);
- ``pseudo_neumann``: mirror marker, wall pressure explicit from the last step (the seed paper's);
- ``generalised_wall``: the wall pressure extrapolated to the wall particle itself (Adami, Hu &
  Adams 2012), explicit like pseudo-Neumann.
"""
from .base import BOUNDARIES, Boundary, SolveInputs, WallSolve, get_boundary, register
from .mvmrg import MVMRG
from .pseudo_neumann import PseudoNeumann
from .generalised_wall import GeneralisedWall

__all__ = ["BOUNDARIES", "Boundary", "GeneralisedWall", "MVMRG", "PseudoNeumann", "SolveInputs", "WallSolve",
           "get_boundary", "register"]
