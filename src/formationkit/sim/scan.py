"""The fixed-step engine: steps of a fixed-step solver (Euler, RK4) under nested ``lax.scan``.

Fixed steps draw the measurement noise once per step (step k's sample is a
function of the run's key and k alone, :meth:`ClosedLoop.noise_of_steps`, drawn
many steps at a time), apply the law's ``reset`` after every step, record every
``save_dt`` (packed into one row per record time) and check finiteness at the
record times; a run that blew up is replayed step by step to name the step.
:func:`formationkit.sim.simulate` and :func:`formationkit.sim.simulate_batch`
run it; :func:`formationkit.sim.simulate_records` traces it.
"""

from __future__ import annotations

import os

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from formationkit.errors import FormationError
from formationkit.sim.system import ClosedLoop


def fixed_step(loop: ClosedLoop, solver, t, state, key, dt):
    """One step of a fixed-step ``solver`` (:class:`formationkit.sim.solvers.FixedStep`) of
    ``loop`` from ``(t, state)``, then the law's reset.

    The measurement noise is drawn once from ``key`` and held through the stages.
    """
    return _step_with(loop, solver, t, state, loop.draw_noise(key), dt)


def _step_with(loop: ClosedLoop, solver, t, state, noise: dict, dt):
    """:func:`fixed_step` under a given noise sample of :meth:`ClosedLoop.draw_noise`.

    A solver's ``schedule`` (:attr:`formationkit.sim.solvers.FixedStep.schedule`) splits the
    steps that start before each phase's ``until`` into that phase's sub-steps (each followed
    by the law's reset, under the step's noise); ``t`` is shared by the runs of a batch, so
    the branch is taken once for all of them.
    """
    schedule = solver.schedule
    if not schedule:
        return _one_step(loop, solver.advance, t, state, noise, dt)

    def phase(steps: int, fine: bool):
        h = dt / steps
        advance = solver.fine_advance if fine else solver.sub_advance

        def run(s):
            def sub(i, s):
                return _one_step(loop, advance, t + i * h, s, noise, h)

            return jax.lax.fori_loop(0, steps, sub, s)

        return run

    branches = [phase(steps, fine) for _, steps, fine in schedule]
    branches.append(lambda s: _one_step(loop, solver.advance, t, s, noise, dt))
    index = sum(jnp.where(t < until - 0.5 * dt, 0, 1) for until, _, _ in schedule)
    return jax.lax.switch(index, branches, state)


def _one_step(loop: ClosedLoop, advance, t, state, noise: dict, dt):
    """One (sub-)step by ``advance`` (a solver's ``advance``, ``sub_advance`` or
    ``fine_advance``), the plant's own step, then the law's reset."""
    state = loop.before_step(t, state, noise)
    new = advance(loop, t, state, noise, dt)
    new = loop.step_plant(t, state, new, noise, dt)
    return loop.reset_with(t + dt, new, noise)


def leaf_names(state) -> list[str]:
    """Names of the state's leaves for messages: ``plant.position``, ``law.theta_hat``, ..."""
    names = []
    for path, _ in jax.tree_util.tree_flatten_with_path(state)[0]:
        head = "plant" if path[0].idx == 0 else "law"
        rest = ".".join(
            str(getattr(p, "key", getattr(p, "name", getattr(p, "idx", p)))) for p in path[1:]
        )
        names.append(f"{head}.{rest}" if rest else head)
    return names


def first_bad(state):
    """(index of the first non-finite leaf or -1, first agent row in it or -1)."""
    leaves = jax.tree_util.tree_leaves(state)
    leaf_bad = jnp.array([~jnp.all(jnp.isfinite(leaf)) for leaf in leaves])
    agent_bad = []
    for leaf in leaves:
        rows = leaf.reshape(leaf.shape[0], -1) if leaf.ndim else leaf.reshape(1, 1)
        agent_bad.append(jnp.argmax(~jnp.all(jnp.isfinite(rows), axis=1)))
    leaf_index = jnp.where(jnp.any(leaf_bad), jnp.argmax(leaf_bad), -1)
    agent = jnp.array(agent_bad)[jnp.maximum(leaf_index, 0)]
    return leaf_index, jnp.where(leaf_index >= 0, agent, -1)


def _all_finite(state):
    """True if every entry of every leaf of ``state`` is finite."""
    leaves = jax.tree_util.tree_leaves(state)
    return jnp.all(jnp.stack([jnp.all(jnp.isfinite(leaf)) for leaf in leaves]))


def _step_noise(loop: ClosedLoop, key, k) -> dict:
    """The noise of step ``k`` (:meth:`ClosedLoop.noise_of_steps`); nothing if noise-free."""
    if not loop.noisy:
        return {}
    noise = loop.noise_of_steps(key, jnp.reshape(k, (1,)))
    return jax.tree_util.tree_map(lambda a: a[0], noise)


BLOCK_STEPS = 128
"""Steps whose noise a batched run draws in one call (whole record intervals of them)."""
BLOCK_DRAW_LIMIT = 1 << 18
"""Most noise samples a batched run draws ahead (2 MiB of float64 a run)."""
RUN_DRAW_LIMIT = 1 << 21
"""Most noise samples a single run draws ahead for all its steps (16 MiB of float64)."""


def noise_draws(loop: ClosedLoop, n_save: int, steps_per_save: int, whole_run: bool):
    """How a run draws its noise: ``(mode, intervals per draw)``.

    ``mode`` is ``"none"`` (noise-free), ``"run"`` (every step's noise in one
    call, a single run that fits :data:`RUN_DRAW_LIMIT`), ``"block"`` (the noise
    of whole record intervals, about :data:`BLOCK_STEPS` steps, in one call:
    batches, whose runs are vmapped) or ``"step"`` (one draw a step, when even
    one interval's noise is larger than :data:`BLOCK_DRAW_LIMIT`). Every mode
    gives the same samples (step k's are a function of the key and k,
    :meth:`formationkit.sensing.Sensor.noise_of_steps`); a draw has a fixed
    cost far above its cost a sample, so fewer, larger draws cost less.
    """
    if not loop.noisy:
        return "none", 1
    size = loop.noise_size()
    if whole_run and (n_save * steps_per_save + 1) * size <= RUN_DRAW_LIMIT:
        return "run", n_save
    per_block = max(1, min(n_save, BLOCK_STEPS // steps_per_save))
    while per_block > 1 and (per_block * steps_per_save + 1) * size > BLOCK_DRAW_LIMIT:
        per_block //= 2
    if (per_block * steps_per_save + 1) * size <= BLOCK_DRAW_LIMIT:
        return "block", per_block
    return "step", 1


def scan_fixed(
    loop,
    state0,
    key,
    t0,
    dt,
    n_save: int,
    steps_per_save: int,
    solver,
    checkpoint: bool = False,
    draws: tuple[str, int] = ("step", 1),
):
    """The run as nested scans: records every ``steps_per_save`` steps, finiteness at records.

    ``draws`` says how the noise is drawn (:func:`noise_draws`; a noise-free loop
    draws none whatever it says). ``checkpoint`` wraps each record interval in
    :func:`jax.checkpoint`, so that reverse mode keeps one state per record
    instead of the residuals of every step (:func:`formationkit.sim.simulate_records`).

    Returns the packed records and their layout (:func:`unpack`), the final
    state and the index of the first record interval after which the state was
    not finite (-1 if none), which :func:`_locate_blow_up` replays step by step.
    """
    mode, per_block = ("none", 1) if not loop.noisy else draws
    if mode == "run":
        per_block = n_save
    span = per_block * steps_per_save  # steps of one draw; it also holds the next record's

    def draw_block(b):  # float32 standard normals, one row a step: one array to slice
        return loop.standard_noise(key, b * span + jnp.arange(span + 1))

    def one_step(state, xs):
        if mode in ("run", "block"):
            k, z = xs
            noise = loop.scale_noise(z)
        else:
            k, noise = xs, _step_noise(loop, key, xs)
        return _step_with(loop, solver, t0 + k * dt, state, noise, dt), None

    def one_save(carry, s):
        state, bad_save, block = carry
        ks = s * steps_per_save + jnp.arange(steps_per_save)
        if mode in ("run", "block"):
            if mode == "block" and per_block > 1:
                fresh = (s % per_block == 0) & (s > 0)
                block = jax.lax.cond(fresh, lambda: draw_block(s // per_block), lambda: block)
            elif mode == "block":
                block = draw_block(s)
            start = (s % per_block) * steps_per_save
            window = jax.lax.dynamic_slice_in_dim(block, start, steps_per_save + 1)
            xs = (ks, window[:-1])
            record_noise = loop.scale_noise(window[-1])
        else:
            xs, record_noise = ks, _step_noise(loop, key, (s + 1) * steps_per_save)
        state, _ = jax.lax.scan(one_step, state, xs)
        k_end = (s + 1) * steps_per_save
        rec = loop.record_with(t0 + k_end * dt, state, record_noise)
        bad_save = jnp.where((bad_save < 0) & ~_all_finite(state), s, bad_save)
        return (state, bad_save, block), _pack(rec)

    block0 = draw_block(0) if mode in ("run", "block") else jnp.zeros((0,))
    rec0 = loop.record_with(t0, state0, _step_noise(loop, key, 0))
    # Every record is packed into one row: one stacked output per record time instead of one
    # per recorded variable (measured faster, for small formations, than one buffer each).
    body = jax.checkpoint(one_save, prevent_cse=False) if checkpoint else one_save
    carry0 = (state0, jnp.array(-1), block0)
    (state, bad_save, _), rows = jax.lax.scan(body, carry0, jnp.arange(n_save))
    rows = jnp.concatenate([_pack(rec0)[None], rows])
    return (rows, _layout(rec0)), state, bad_save


def _pack(rec: dict):
    """The leaves of a record flattened into one float64 row."""
    leaves = jax.tree_util.tree_leaves(rec)
    return jnp.concatenate([jnp.ravel(leaf).astype(jnp.float64) for leaf in leaves])


def _layout(rec: dict) -> tuple:
    """What :func:`unpack` needs to cut packed rows: (treedef, shapes, dtype names), all static."""
    leaves, treedef = jax.tree_util.tree_flatten(rec)
    return treedef, tuple(leaf.shape for leaf in leaves), tuple(str(leaf.dtype) for leaf in leaves)


def unpack_rows(rows, layout) -> dict:
    """Cut packed record rows ``(..., T, P)`` into the recorded names.

    Works on NumPy arrays (views, no copy) and on JAX arrays (traceable);
    ``layout`` is the static ``(treedef, shapes, dtype names)`` of :func:`_layout`.
    """
    treedef, shapes, dtypes = layout
    lead = rows.shape[:-1]
    out, offset = [], 0
    for shape, dtype in zip(shapes, dtypes, strict=True):
        size = int(np.prod(shape, dtype=int))
        part = rows[..., offset : offset + size].reshape(*lead, *shape)
        out.append(part if dtype == "float64" else part.astype(dtype))
        offset += size
    return jax.tree_util.tree_unflatten(treedef, out)


def unpack(packed) -> dict:
    """Records from ``(rows, layout)`` as NumPy arrays."""
    rows, layout = packed
    return unpack_rows(np.asarray(rows), layout)


run_fixed = eqx.filter_jit(scan_fixed)


@eqx.filter_jit
def _locate_blow_up(loop, state0, key, t0, dt, bad_save, steps_per_save: int, solver):
    """Replay a run up to record interval ``bad_save``, then check its steps one by one.

    The run checks finiteness at record times only; this names the first
    non-finite step exactly. Returns (first non-finite leaf, its first
    non-finite agent row, the number of the step after which it was found),
    or -1s if the replay stays finite.
    """

    def advance(k, state):
        return _step_with(loop, solver, t0 + k * dt, state, _step_noise(loop, key, k), dt)

    k0 = bad_save * steps_per_save
    start = jax.lax.fori_loop(0, k0, advance, state0)

    def one_step(carry, k):
        state, bad_leaf, bad_agent, bad_step = carry
        new = advance(k, state)
        leaf, agent = first_bad(new)
        first = (bad_leaf < 0) & (leaf >= 0)
        return (
            new,
            jnp.where(first, leaf, bad_leaf),
            jnp.where(first, agent, bad_agent),
            jnp.where(first, k + 1, bad_step),
        ), None

    carry0 = (start, jnp.array(-1), jnp.array(-1), jnp.array(-1))
    (_, leaf, agent, step), _ = jax.lax.scan(one_step, carry0, k0 + jnp.arange(steps_per_save))
    return leaf, agent, step


MAX_STEPS = 10**12
"""Most fixed steps a run may take (a million steps take about a second here)."""


def time_grid(t0: float, t1: float, dt: float, save_dt: float | None) -> tuple[int, int]:
    """``(n_save, steps_per_save)`` of a run; FormationError naming the field unless whole.

    Refused too: a run of more than :data:`MAX_STEPS` steps (``dt`` far too small for the
    duration).
    """
    for name, value in (("t0", t0), ("t1", t1), ("dt", dt)):
        if not np.isfinite(value):
            raise FormationError(f"must be finite, got {value}", field=name)
    if dt <= 0:
        raise FormationError(f"must be > 0, got {dt}", field="dt")
    if t1 <= t0:
        raise FormationError(f"must be > t0 = {t0}, got {t1}", field="t1")
    if (t1 - t0) / dt > MAX_STEPS:
        raise FormationError(
            f"{(t1 - t0) / dt:.3g} steps of {dt:g} over {t1 - t0:g} s is more than "
            f"{MAX_STEPS:.0e}; take a larger step",
            field="dt",
        )
    save_dt = dt if save_dt is None else float(save_dt)
    if not (np.isfinite(save_dt) and save_dt > 0):
        raise FormationError(f"must be a finite number > 0, got {save_dt}", field="save_dt")
    steps_per_save = round(save_dt / dt)
    if steps_per_save < 1 or abs(steps_per_save * dt - save_dt) > 1e-9 * save_dt:
        raise FormationError(
            f"must be a whole multiple of dt = {dt}, got {save_dt}", field="save_dt"
        )
    n_save = round((t1 - t0) / save_dt)
    if abs(n_save * save_dt - (t1 - t0)) > 1e-9 * (t1 - t0):
        raise FormationError(
            f"t1 - t0 must be a whole multiple of save_dt = {save_dt}, got {t1}", field="t1"
        )
    return n_save, steps_per_save


def available_memory() -> int:
    """Bytes of memory free for a run's records (the machine's available pages)."""
    try:
        return os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
    except (ValueError, OSError, AttributeError):  # not POSIX: no limit known
        return 1 << 62


_WIDTHS: dict = {}
"""Record widths by loop and state structure: a new gain or start does not trace again."""


def _signature(tree) -> tuple:
    leaves, treedef = jax.tree_util.tree_flatten(tree)
    return treedef, tuple(getattr(x, "shape", None) for x in leaves)


def record_width(loop, state0) -> int:
    """Numbers in one packed record of ``loop`` from states shaped like ``state0``."""
    key = (_signature(loop), _signature(state0))
    if key not in _WIDTHS:
        noise_key = jax.random.PRNGKey(0)

        def packed(s):
            return _pack(loop.record_with(0.0, s, _step_noise(loop, noise_key, 0)))

        if len(_WIDTHS) > 256:
            _WIDTHS.clear()
        _WIDTHS[key] = int(jax.eval_shape(packed, state0).shape[-1])
    return _WIDTHS[key]


def check_records_fit(loop, state0, n_save: int, runs: int = 1) -> int:
    """Bytes of the records of ``runs`` runs of ``n_save + 1`` records; FormationError on
    ``save_dt`` naming the sizes when they are more than half the memory free."""
    row = record_width(loop, state0)
    need = (n_save + 1) * row * 8 * runs
    free = available_memory()
    if need > free // 2:
        raise FormationError(
            f"the records need {need / 2**30:.3g} GiB ({n_save + 1} records of {row} numbers), "
            f"more than half the {free / 2**30:.3g} GiB free; record less often "
            "(a larger save_dt) or run for less time",
            field="save_dt",
        )
    return need


def blow_up(loop, state0, key, t0, dt, bad_save, steps_per_save, solver, names):
    """(time, variable, 1-based agent) of the first non-finite step in interval ``bad_save``."""
    leaf, agent, step = (
        int(v)
        for v in _locate_blow_up(
            loop, state0, key, float(t0), float(dt), bad_save, steps_per_save, solver
        )
    )
    if leaf < 0:  # not reproduced step by step: name the end of the interval
        leaf, agent, step = 0, 0, (bad_save + 1) * steps_per_save
    return float(t0) + step * float(dt), names[leaf], agent + 1
