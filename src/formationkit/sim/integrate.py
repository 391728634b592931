"""Integration of a closed loop by a solver object (:mod:`formationkit.sim.solvers`): single
runs and vmapped batches.

A run whose state stops being finite raises
:class:`~formationkit.errors.SimulationError` naming the time, the variable and
the agent, and returns nothing.
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from formationkit.errors import SimulationError
from formationkit.sim.scan import (
    blow_up,
    check_records_fit,
    leaf_names,
    noise_draws,
    scan_fixed,
    time_grid,
    unpack,
)
from formationkit.sim.solvers import RK4, Solver, as_solver
from formationkit.sim.system import ClosedLoop
from formationkit.sim.trajectory import Trajectory

__all__ = ["simulate", "simulate_batch"]

CHECKED_RECORDS = 1000
"""Runs of this many records or more are checked to fit in memory before they start (a
shorter run's records would need over a million numbers each to fill half of this machine's
memory); a scenario's run is always checked when it is built."""


def simulate(
    loop: ClosedLoop,
    state0,
    t1: float,
    dt: float,
    *,
    solver: Solver = RK4(),
    save_dt: float | None = None,
    key=None,
    seed: int = 0,
    t0: float = 0.0,
    attrs: dict | None = None,
) -> Trajectory:
    """Simulate ``loop`` from ``state0 = (x0, z0)`` over ``[t0, t1]``.

    Parameters
    ----------
    solver:
        A :class:`~formationkit.sim.solvers.Solver`: ``RK4()`` (default) or ``Euler()``,
        fixed steps of ``dt``; or ``Adaptive(rtol=..., atol=..., solver=diffrax.Tsit5())``,
        error-controlled with first step ``dt`` (noise-free loops, laws whose jumps it
        can locate).
    save_dt:
        Recording interval, a whole multiple of ``dt`` (default ``dt``).
    key, seed:
        Noise key (default ``PRNGKey(seed)``).
    attrs:
        Extra attributes stored with the result (e.g. the scenario's TOML text).

    Raises
    ------
    FormationError
        Naming the field: a ``solver`` that is not a solver object or cannot run this
        loop, a time grid that is not whole.
    SimulationError
        If the state becomes non-finite; the message names time, variable and agent.
    """
    solver = as_solver(solver)
    n_save, steps_per_save = time_grid(float(t0), float(t1), float(dt), save_dt)
    solver.check(loop)
    if n_save >= CHECKED_RECORDS:  # a short run's records are far below any memory
        check_records_fit(loop, state0, n_save)
    if key is None and loop.noisy:  # a noise-free run needs no key
        key = jax.random.PRNGKey(int(seed))
    times, recs, meta = solver.run(
        loop, state0, key, float(t0), float(t1), float(dt), n_save, steps_per_save
    )
    meta = {**meta, "dt": float(dt), "seed": int(seed), **(attrs or {})}
    return Trajectory.from_records(loop, times, recs, meta)


def simulate_batch(
    loop: ClosedLoop,
    states0,
    t1: float,
    dt: float,
    *,
    keys=None,
    solver: Solver = RK4(),
    save_dt: float | None = None,
    t0: float = 0.0,
    loop_axes=None,
):
    """Many fixed-step runs at once by ``jax.vmap``: over initial states, keys and optionally gains.

    ``solver`` is a fixed-step solver (``RK4()`` or ``Euler()``).

    ``states0`` is a state pytree with a leading run axis of size B; ``keys``
    is ``(B, 2)`` (default ``PRNGKey(0..B-1)``). ``loop_axes`` is an
    ``eqx.filter_vmap`` ``in_axes`` spec for the loop (e.g. a loop whose gain
    leaves carry a leading run axis), or ``None`` to share one loop.

    Returns
    -------
    dict
        Record name -> array ``(B, T, ...)``, plus ``"time"``; non-finite runs
        raise :class:`SimulationError` naming the first bad run.
    """
    solver = as_solver(solver, batches=True)
    n_save, steps_per_save = time_grid(float(t0), float(t1), float(dt), save_dt)
    batch = jax.tree_util.tree_leaves(states0)[0].shape[0]
    if n_save * batch >= CHECKED_RECORDS:
        one = jax.tree_util.tree_map(lambda a: a[0], states0)
        check_records_fit(_select_run(loop, loop_axes, 0), one, n_save, runs=batch)
    keys = jax.vmap(jax.random.PRNGKey)(jnp.arange(batch)) if keys is None else keys

    packed, _, bad_save = run_batch(
        loop, states0, keys, float(t0), float(dt), n_save, steps_per_save, solver, loop_axes
    )
    bad_save = np.asarray(bad_save)
    if np.any(bad_save >= 0):
        run = int(np.argmax(bad_save >= 0))
        one = jax.tree_util.tree_map(lambda a: a[run], states0)
        one_loop = _select_run(loop, loop_axes, run)
        names = leaf_names(jax.tree_util.tree_map(lambda a: a[0], states0))
        t_bad, name, agent = blow_up(
            one_loop, one, keys[run], t0, dt, int(bad_save[run]), steps_per_save, solver, names
        )
        raise SimulationError(
            f"run {run} blew up at t = {t_bad:.6g}: {name} of agent {agent} is not finite",
            time=t_bad,
            variable=name,
        )
    out = unpack(packed)
    out["time"] = float(t0) + float(dt) * steps_per_save * np.arange(n_save + 1)
    return out


@eqx.filter_jit
def run_batch(loop, states0, keys, t0, dt, n_save: int, steps_per_save: int, solver, loop_axes):
    """:func:`scan_fixed` vmapped over runs, compiled once per shape and ``loop_axes``."""

    def one(lp, s0, k):
        draws = noise_draws(lp, n_save, steps_per_save, whole_run=False)
        return scan_fixed(lp, s0, k, t0, dt, n_save, steps_per_save, solver, False, draws)

    return eqx.filter_vmap(one, in_axes=(loop_axes, 0, 0))(loop, states0, keys)


def _select_run(loop, loop_axes, run: int):
    """The loop of one run of a batch: leaves batched by ``loop_axes`` indexed at ``run``."""
    if loop_axes is None:
        return loop
    axes = jax.tree_util.tree_map(lambda _: None, loop) if loop_axes is None else loop_axes
    return jax.tree_util.tree_map(
        lambda axis, leaf: leaf if axis is None else jnp.take(leaf, run, axis=axis),
        axes,
        loop,
        is_leaf=lambda v: v is None,
    )
