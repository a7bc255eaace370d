"""Batched parameter sweeps: many parameter sets of one scene in one compiled call.

``sweep(solver, params_list, n_steps)`` stacks the parameter sets (``stack_params``), runs
``jisph.rollout`` under ``jax.vmap`` over the stack and, when more than one JAX device is available,
spreads the batch across them (``jax.sharding``: the batch axis is split over a one-axis device mesh,
each device runs its share). It returns the final states and the per-step Diagnostics with a leading
batch axis; ``unstack`` splits them again.

Every member starts from the same initial state (``solver.init``) with a neighbour list of
``extra_capacity`` more slots than the initial positions need: inside ``vmap`` the list cannot be
re-allocated, so check ``diagnostics.overflow`` (``sweep`` raises if any member overflowed and says
which) and give more capacity if needed. Under ``vmap`` the neighbour rebuild is computed every step
for every member (a batched condition runs both branches), so a batch costs somewhat more per member
than separate runs; the gain is one compilation and, on several devices, parallel members.

Several hosts: call ``jax.distributed.initialize()`` first on each; ``jax.devices()`` then lists all
hosts' devices and the same mesh spans them.

CPU test: ``XLA_FLAGS=--xla_force_host_platform_device_count=2`` (set before jax is imported) gives
two CPU devices; tests/test_sweep.py (in the default test run) checks the sharded
sweep against unbatched runs.
"""
from __future__ import annotations

from typing import Sequence

import jax
import jax.numpy as jnp
import numpy as np

from .run import rollout
from .state import Params


def stack_params(params_list: Sequence[Params]) -> Params:
    """One Params whose leaves have a leading batch axis (all members must have the same structure)."""
    if not params_list:
        raise ValueError("stack_params: no parameter sets given")
    return jax.tree_util.tree_map(lambda *a: jnp.stack([jnp.asarray(v) for v in a]), *params_list)


def unstack(tree, n: int) -> list:
    """The inverse of stacking: a list of ``n`` trees, member k taking index k of every leaf."""
    return [jax.tree_util.tree_map(lambda a: a[k], tree) for k in range(n)]


def sweep(solver, params_list: Sequence[Params], n_steps: int, extra_capacity: int = 16, devices=None,
          state=None):
    """Run ``n_steps`` for every parameter set; returns (states, diagnostics), batched.

    ``devices``: the JAX devices to spread the batch over (default ``jax.devices()``); the batch is
    padded with copies of its last member to a multiple of their number and the padding dropped from
    the result."""
    n = len(params_list)
    batch = stack_params(params_list)
    if state is None:
        state = solver.init(params_list[0], extra_capacity=extra_capacity)
    devices = list(devices) if devices is not None else jax.devices()
    n_dev = min(len(devices), n)
    pad = (-n) % n_dev
    if pad:
        batch = jax.tree_util.tree_map(lambda a: jnp.concatenate([a, jnp.repeat(a[-1:], pad, axis=0)]), batch)

    def one(prm):
        return rollout(solver.step, state, prm, n_steps)

    run = jax.vmap(one)
    if n_dev > 1:
        mesh = jax.sharding.Mesh(np.asarray(devices[:n_dev]), ("batch",))
        split = jax.sharding.NamedSharding(mesh, jax.sharding.PartitionSpec("batch"))
        batch = jax.device_put(batch, split)
        run = jax.jit(run, in_shardings=split, out_shardings=split)
    else:
        run = jax.jit(run)
    states, diags = run(batch)
    if pad:
        states, diags = (jax.tree_util.tree_map(lambda a: a[:n], t) for t in (states, diags))
    over = np.asarray(jnp.any(diags.overflow, axis=1))
    if over.any():
        raise RuntimeError(f"sweep: the neighbour list overflowed for member(s) {np.nonzero(over)[0].tolist()}; "
                           f"run again with a larger extra_capacity (now {extra_capacity})")
    return states, diags
