"""One chunk of a sweep: its runs vmapped through one compiled loop, reduced to metrics.

A :class:`ChunkTask` holds everything its runs need (the loops as NumPy
leaves, the initial states, the seeds), so a worker process or a Dask worker
runs it without the sweep file. Chunks of a group are padded to the same size
with copies of their last run, so a group compiles once.

Per-run metrics (docs/sweep-format.md), from the recorded samples:

* ``shape_error`` e(t) = max over constraint edges of abs(d_ij - d_ij*):
  ``final_shape_error`` e(t_end), ``peak_shape_error`` max_t e(t),
  ``rms_shape_error`` over edges and the times after the transient,
  ``shape_settling_time`` the first record time after which e < tolerance;
* the same four for ``tracking_error`` (max over tracked agents of ||p_i - p_i*||);
* ``effort`` = integral of sum_i ||u_i||^2 dt (trapezoid over the records);
* ``failed``, and for a run that blew up ``fail_time``, ``fail_variable``,
  ``fail_agent``: its first non-finite step, named exactly (the run is
  replayed step by step).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import partial

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

METRICS = (
    "final_shape_error",
    "peak_shape_error",
    "rms_shape_error",
    "shape_settling_time",
    "final_tracking_error",
    "peak_tracking_error",
    "rms_tracking_error",
    "tracking_settling_time",
    "effort",
)
"""Float metrics of every run (NaN where a run has no such error or blew up)."""

FAILURES = {
    "failed": ("bool", False),
    "fail_time": ("float64", np.nan),
    "fail_variable": (str, ""),
    "fail_agent": ("int32", 0),
}
"""How a run failed: name -> (store dtype, fill value, the value of a run that did not fail)."""


@dataclass
class ChunkTask:
    """A chunk's runs: ``runs`` are store indices; arrays are padded to ``size`` runs."""

    chunk: int
    first: int
    count: int
    size: int
    loops: list
    loop_of: np.ndarray
    batched_loop: bool
    states0: list
    x0: dict | None
    seeds: np.ndarray
    run_kwargs: dict
    transient: float
    tolerance: float
    record_variables: tuple[str, ...]
    record_stride: int


@dataclass
class ChunkResult:
    """What a chunk writes to the store: per-run arrays for its ``count`` runs."""

    chunk: int
    first: int
    count: int
    metrics: dict
    failures: dict
    trajectories: dict


def numpy_leaves(tree):
    """``tree`` with its array leaves as NumPy arrays: what a chunk ships to a worker."""
    return jax.tree_util.tree_map(lambda x: np.asarray(x) if eqx.is_array(x) else x, tree)


def make_task(plan, chunk: int, variables=(), stride: int = 1) -> ChunkTask:
    """The :class:`ChunkTask` of chunk number ``chunk`` of ``plan``."""
    group_id, first, end = plan.chunks[chunk]
    g = plan.groups[group_id]
    count, size = end - first, plan.chunk_size
    local = np.arange(first, end) - g.runs.start
    local = np.concatenate([local, np.full(size - count, local[-1])])  # pad with the last run
    used = np.unique(g.loop_of[local])
    remap = {int(b): k for k, b in enumerate(used)}
    x0 = None
    if g.starts:
        # each run's own plant state (a unicycle's heading, say, may be swept too), then its start
        own = [g.states0[int(b)][0] for b in g.loop_of[local]]
        x0 = {name: np.stack([np.asarray(s[name]) for s in own]) for name in g.template_x0}
        for key, values in g.starts.items():
            x0["position" if key == "initial.positions" else "velocity"] = values[local]
    return ChunkTask(
        chunk=chunk,
        first=first,
        count=count,
        size=size,
        loops=[numpy_leaves(g.loops[int(b)]) for b in used],
        loop_of=np.asarray([remap[int(b)] for b in g.loop_of[local]], dtype=np.int64),
        batched_loop=len(g.loops) > 1,
        states0=[numpy_leaves(g.states0[int(b)]) for b in used],
        x0=x0,
        seeds=np.asarray(plan.coords["seed"][g.runs.start + local], dtype=np.int64),
        run_kwargs=g.run_kwargs,
        transient=plan.transient,
        tolerance=plan.sweep.tolerance,
        record_variables=tuple(variables),
        record_stride=int(stride),
    )


def _stack(trees: list):
    """Array leaves stacked on a new leading axis; other leaves must agree and are kept."""
    return jax.tree_util.tree_map(
        lambda *xs: np.stack(xs) if eqx.is_array(xs[0]) else xs[0], *trees
    )


def _axes(tree):
    """``in_axes`` batching every array leaf of ``tree`` on axis 0."""
    return jax.tree_util.tree_map(lambda x: 0 if eqx.is_array(x) else None, tree)


@eqx.filter_jit
def _initial_states(loop, x0, loop_axes):
    """``loop.initial_state`` of every run's plant state ``x0`` (leading axis the run)."""
    return eqx.filter_vmap(lambda lp, x: lp.initial_state(x), in_axes=(loop_axes, 0))(loop, x0)


def run_chunk(task: ChunkTask) -> ChunkResult:
    """Run a chunk's runs as one vmapped batch and reduce them to metrics and trajectories."""
    import formationkit  # noqa: F401  (float64 in a fresh worker)
    from formationkit.sim.integrate import run_batch
    from formationkit.sim.scan import blow_up, leaf_names, time_grid

    kw = task.run_kwargs
    t0, dt, solver = 0.0, float(kw["dt"]), kw["solver"]
    n_save, steps_per_save = time_grid(t0, float(kw["t1"]), dt, kw["save_dt"])
    if task.batched_loop:
        loop = _stack([task.loops[k] for k in task.loop_of])
        loop_axes = _axes(loop)
    else:
        loop, loop_axes = task.loops[0], None
    if task.x0 is not None:
        states0 = _initial_states(loop, {k: jnp.asarray(v) for k, v in task.x0.items()}, loop_axes)
    else:
        states0 = _stack([task.states0[k] for k in task.loop_of])
    keys = jax.vmap(jax.random.PRNGKey)(jnp.asarray(task.seeds))
    packed, _, bad_save = run_batch(
        loop, states0, keys, t0, dt, n_save, steps_per_save, solver, loop_axes
    )
    rows, layout = packed
    times = t0 + dt * steps_per_save * np.arange(n_save + 1)
    bad_save = np.asarray(bad_save)[: task.count]
    # the records stay where they were computed: only metrics and the kept samples come back
    metrics, kept = _reduce(
        rows,
        jnp.asarray(times),
        layout=layout,
        transient=float(task.transient),
        tolerance=float(task.tolerance),
        variables=tuple(task.record_variables),
        stride=int(task.record_stride),
    )
    metrics = {name: np.array(v[: task.count]) for name, v in metrics.items()}
    failed = bad_save >= 0
    failures = {
        "failed": failed,
        "fail_time": np.full(task.count, np.nan),
        "fail_variable": np.full(task.count, "", dtype=object),
        "fail_agent": np.zeros(task.count, dtype=np.int32),
    }
    if failed.any():
        names = leaf_names(jax.tree_util.tree_map(lambda a: a[0], states0))
        for r in np.flatnonzero(failed):
            one_loop = task.loops[task.loop_of[r]]
            one_state = jax.tree_util.tree_map(lambda a, r=r: a[r], states0)
            time, name, agent = blow_up(
                one_loop, one_state, keys[r], t0, dt, int(bad_save[r]), steps_per_save,
                solver, names,
            )  # fmt: skip
            failures["fail_time"][r] = time
            failures["fail_variable"][r] = name
            failures["fail_agent"][r] = agent
        for name in metrics:
            metrics[name][failed] = np.nan
    trajectories = {name: np.asarray(v[: task.count]) for name, v in kept.items()}
    return ChunkResult(task.chunk, task.first, task.count, metrics, failures, trajectories)


def settling_times(times, error, level: float):
    """Per run, the first record time after which ``error`` (runs, T) stays below ``level``.

    ``times[0]`` if it never reaches ``level``; ``inf`` if it is at or above it at the end.
    """
    above = error >= level
    any_above = above.any(axis=1)
    last = error.shape[1] - 1 - jnp.argmax(above[:, ::-1], axis=1)
    after = times[jnp.minimum(last + 1, len(times) - 1)]
    return jnp.where(any_above, jnp.where(last + 1 < len(times), after, jnp.inf), times[0])


@partial(jax.jit, static_argnames=("layout", "transient", "tolerance", "variables", "stride"))
def _reduce(rows, times, *, layout, transient, tolerance, variables, stride):
    """Metrics of :data:`METRICS` and the kept samples of ``variables``, from packed rows."""
    from formationkit.sim.scan import unpack_rows

    records = unpack_rows(rows, layout)
    metrics = run_metrics(records, times, transient, tolerance)
    return metrics, {name: records[name][:, ::stride] for name in variables}


def run_metrics(records: dict, times, transient: float, tolerance: float) -> dict:
    """The metrics of :data:`METRICS` of every run of a chunk's records ``(runs, T, ...)``."""
    runs = records["control"].shape[0]
    out = {name: jnp.full(runs, jnp.nan) for name in METRICS}
    late = times >= times[0] + transient - 1e-12
    late = jnp.where(late.any(), late, jnp.arange(len(times)) == len(times) - 1)
    for kind in ("shape", "tracking"):
        name = "distance_error" if kind == "shape" else "tracking_error"
        if name not in records:
            continue
        values = jnp.abs(records[name]).reshape(runs, len(times), -1)
        worst = values.max(axis=2)
        out[f"final_{kind}_error"] = worst[:, -1]
        out[f"peak_{kind}_error"] = worst.max(axis=1)
        squares = jnp.where(late[None, :, None], values**2, 0.0)
        count = late.sum() * values.shape[2]
        out[f"rms_{kind}_error"] = jnp.sqrt(squares.sum(axis=(1, 2)) / count)
        out[f"{kind}_settling_time"] = settling_times(times, worst, tolerance)
    u = records["control"].reshape(runs, len(times), -1)
    power = jnp.sum(u**2, axis=2)
    out["effort"] = jnp.sum((power[:, 1:] + power[:, :-1]) / 2 * jnp.diff(times), axis=1)
    return out
