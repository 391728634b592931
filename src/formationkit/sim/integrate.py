"""Integration of a closed loop: fixed-step Euler/RK4 under one jitted ``lax.scan``, or diffrax.

Fixed steps draw the measurement noise once per step (step k's sample is a
function of the run's key and k alone, :meth:`ClosedLoop.noise_of_steps`, drawn
many steps at a time), apply the law's ``reset`` after every step and record
every ``save_dt``. The adaptive method hands the noise-free
loop to diffrax. A run whose state stops being finite raises
:class:`~formationkit.errors.SimulationError` naming the time, the variable and
the agent, and returns nothing.
"""

from __future__ import annotations

import diffrax
import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from formationkit.errors import FormationError, SimulationError
from formationkit.sim.system import ClosedLoop
from formationkit.sim.trajectory import Trajectory

METHODS = ("euler", "rk4", "adaptive")
# An adaptive run stops as diverged once a state entry exceeds this: beyond it squares (norms,
# distances) overflow, and diffrax would otherwise grind towards the overflow in ever smaller steps.
_DIVERGED = float(np.sqrt(np.finfo(np.float64).max))


def _axpy(a, x, y):
    """``y + a * x`` leaf by leaf."""
    return jax.tree_util.tree_map(lambda xi, yi: yi + a * xi, x, y)


def fixed_step(loop: ClosedLoop, method: str, t, state, key, dt):
    """One Euler or classical RK4 step of ``loop`` from ``(t, state)``, then the law's reset.

    The measurement noise is drawn once from ``key`` and held through the stages.
    """
    return _step_with(loop, method, t, state, loop.draw_noise(key), dt)


def _step_with(loop: ClosedLoop, method: str, t, state, noise: dict, dt):
    """:func:`fixed_step` under a given noise sample of :meth:`ClosedLoop.draw_noise`."""
    k1 = loop.rate_with(t, state, noise)
    if method == "euler":
        new = _axpy(dt, k1, state)
    else:
        k2 = loop.rate_with(t + dt / 2, _axpy(dt / 2, k1, state), noise)
        k3 = loop.rate_with(t + dt / 2, _axpy(dt / 2, k2, state), noise)
        k4 = loop.rate_with(t + dt, _axpy(dt, k3, state), noise)
        incr = jax.tree_util.tree_map(
            lambda a, b, c, d: (a + 2 * b + 2 * c + d) / 6, k1, k2, k3, k4
        )
        new = _axpy(dt, incr, state)
    return loop.reset_with(t + dt, new, noise)


def _leaf_names(state) -> list[str]:
    names = []
    for path, _ in jax.tree_util.tree_flatten_with_path(state)[0]:
        head = "plant" if path[0].idx == 0 else "law"
        rest = ".".join(
            str(getattr(p, "key", getattr(p, "name", getattr(p, "idx", p)))) for p in path[1:]
        )
        names.append(f"{head}.{rest}" if rest else head)
    return names


def _first_bad(state):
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


def _largest(state):
    """(leaf, agent row, value) of the largest ``|entry|`` of a finite state."""
    leaves = jax.tree_util.tree_leaves(state)
    rows = [
        jnp.abs(leaf.reshape(leaf.shape[0], -1) if leaf.ndim else leaf.reshape(1, 1))
        for leaf in leaves
    ]
    peaks = jnp.array([r.max() for r in rows])
    agents = jnp.array([jnp.argmax(r.max(axis=1)) for r in rows])
    leaf = jnp.argmax(peaks)
    return leaf, agents[leaf], peaks[leaf]


def _all_finite(state):
    """True if every entry of every leaf of ``state`` is finite."""
    leaves = jax.tree_util.tree_leaves(state)
    return jnp.all(jnp.stack([jnp.all(jnp.isfinite(leaf)) for leaf in leaves]))


def _step_noise(loop: ClosedLoop, key, k) -> dict:
    """The noise of step ``k`` (:meth:`ClosedLoop.noise_of_steps`); nothing if noise-free."""
    if not loop.sensor.noisy:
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
    if not loop.sensor.noisy:
        return "none", 1
    shapes = loop.sensor.noise_shapes(loop.plant.dim, loop.plan()).values()
    size = sum(int(np.prod(shape, dtype=int)) for shape in shapes)
    if whole_run and (n_save * steps_per_save + 1) * size <= RUN_DRAW_LIMIT:
        return "run", n_save
    per_block = max(1, min(n_save, BLOCK_STEPS // steps_per_save))
    while per_block > 1 and (per_block * steps_per_save + 1) * size > BLOCK_DRAW_LIMIT:
        per_block //= 2
    if (per_block * steps_per_save + 1) * size <= BLOCK_DRAW_LIMIT:
        return "block", per_block
    return "step", 1


def _scan_fixed(
    loop,
    state0,
    key,
    t0,
    dt,
    n_save: int,
    steps_per_save: int,
    method: str,
    checkpoint: bool = False,
    draws: tuple[str, int] = ("step", 1),
):
    """The run as nested scans: records every ``steps_per_save`` steps, finiteness at records.

    ``draws`` says how the noise is drawn (:func:`noise_draws`; a noise-free loop
    draws none whatever it says). ``checkpoint`` wraps each record interval in
    :func:`jax.checkpoint`, so that reverse mode keeps one state per record
    instead of the residuals of every step (:func:`formationkit.sim.simulate_records`).

    Returns the packed records and their layout (:func:`_unpack`), the final
    state and the index of the first record interval after which the state was
    not finite (-1 if none), which :func:`_locate_blow_up` replays step by step.
    """
    mode, per_block = ("none", 1) if not loop.sensor.noisy else draws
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
        return _step_with(loop, method, t0 + k * dt, state, noise, dt), None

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
    """What :func:`_unpack` needs to cut packed rows: (treedef, shapes, dtype names), all static."""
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


def _unpack(packed) -> dict:
    """Records from ``(rows, layout)`` as NumPy arrays."""
    rows, layout = packed
    return unpack_rows(np.asarray(rows), layout)


_run_fixed = eqx.filter_jit(_scan_fixed)


@eqx.filter_jit
def _locate_blow_up(loop, state0, key, t0, dt, bad_save, steps_per_save: int, method: str):
    """Replay a run up to record interval ``bad_save``, then check its steps one by one.

    The run checks finiteness at record times only; this names the first
    non-finite step exactly. Returns (first non-finite leaf, its first
    non-finite agent row, the number of the step after which it was found),
    or -1s if the replay stays finite.
    """

    def advance(k, state):
        return _step_with(loop, method, t0 + k * dt, state, _step_noise(loop, key, k), dt)

    k0 = bad_save * steps_per_save
    start = jax.lax.fori_loop(0, k0, advance, state0)

    def one_step(carry, k):
        state, bad_leaf, bad_agent, bad_step = carry
        new = advance(k, state)
        leaf, agent = _first_bad(new)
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


def time_grid(t0: float, t1: float, dt: float, save_dt: float | None) -> tuple[int, int]:
    """``(n_save, steps_per_save)`` of a run; FormationError naming the field unless whole."""
    for name, value in (("t0", t0), ("t1", t1), ("dt", dt)):
        if not np.isfinite(value):
            raise FormationError(f"{name}: must be finite, got {value}")
    if dt <= 0:
        raise FormationError(f"dt: must be > 0, got {dt}")
    if t1 <= t0:
        raise FormationError(f"t1: must be > t0 = {t0}, got {t1}")
    save_dt = dt if save_dt is None else float(save_dt)
    if not (np.isfinite(save_dt) and save_dt > 0):
        raise FormationError(f"save_dt: must be a finite number > 0, got {save_dt}")
    steps_per_save = round(save_dt / dt)
    if steps_per_save < 1 or abs(steps_per_save * dt - save_dt) > 1e-9 * save_dt:
        raise FormationError(f"save_dt: must be a whole multiple of dt = {dt}, got {save_dt}")
    n_save = round((t1 - t0) / save_dt)
    if abs(n_save * save_dt - (t1 - t0)) > 1e-9 * (t1 - t0):
        raise FormationError(
            f"t1: t1 - t0 must be a whole multiple of save_dt = {save_dt}, got {t1}"
        )
    return n_save, steps_per_save


def simulate(
    loop: ClosedLoop,
    state0,
    t1: float,
    dt: float,
    *,
    method: str = "rk4",
    save_dt: float | None = None,
    key=None,
    seed: int = 0,
    t0: float = 0.0,
    rtol: float = 1e-8,
    atol: float = 1e-10,
    solver: str = "tsit5",
    attrs: dict | None = None,
) -> Trajectory:
    """Simulate ``loop`` from ``state0 = (x0, z0)`` over ``[t0, t1]``.

    Parameters
    ----------
    method:
        ``"euler"``, ``"rk4"`` (fixed step ``dt``) or ``"adaptive"`` (diffrax with
        ``solver`` ``"tsit5"`` or the implicit ``"kvaerno5"``, tolerances ``rtol``,
        ``atol``, initial step ``dt``; noise-free loops and laws without resets only).
    save_dt:
        Recording interval, a whole multiple of ``dt`` (default ``dt``).
    key, seed:
        Noise key (default ``PRNGKey(seed)``).
    attrs:
        Extra attributes stored with the result (e.g. the scenario's TOML text).

    Raises
    ------
    SimulationError
        If the state becomes non-finite; the message names time, variable and agent.
    """
    if method not in METHODS:
        raise FormationError(f"method: must be one of {METHODS}, got {method!r}")
    n_save, steps_per_save = time_grid(float(t0), float(t1), float(dt), save_dt)
    if key is None and loop.sensor.noisy:  # a noise-free run needs no key
        key = jax.random.PRNGKey(int(seed))
    names = _leaf_names(state0)
    if method == "adaptive":
        recs = _run_adaptive(
            loop, state0, key, float(t0), float(t1), float(dt), n_save, rtol, atol, solver
        )
        times = float(t0) + (float(t1) - float(t0)) * np.arange(n_save + 1) / n_save
    else:
        draws = noise_draws(loop, n_save, steps_per_save, whole_run=True)
        packed, _, bad_save = _run_fixed(
            loop, state0, key, float(t0), float(dt), n_save, steps_per_save, method, False, draws
        )
        if int(bad_save) >= 0:
            time, name, agent = _blow_up(
                loop, state0, key, t0, dt, int(bad_save), steps_per_save, method, names
            )
            raise SimulationError(
                f"simulation blew up at t = {time:.6g}: {name} of agent {agent} is not finite "
                "(try a smaller dt or smaller gains)",
                time=time,
                variable=name,
            )
        recs = _unpack(packed)
        times = float(t0) + float(dt) * steps_per_save * np.arange(n_save + 1)
    meta = {"integrator": method, "dt": float(dt), "seed": int(seed)}
    if method == "adaptive":
        meta.update(rtol=rtol, atol=atol, solver=solver)
    meta.update(attrs or {})
    return Trajectory.from_records(loop, times, recs, meta)


def _blow_up(loop, state0, key, t0, dt, bad_save, steps_per_save, method, names):
    """(time, variable, 1-based agent) of the first non-finite step in interval ``bad_save``."""
    leaf, agent, step = (
        int(v)
        for v in _locate_blow_up(
            loop, state0, key, float(t0), float(dt), bad_save, steps_per_save, method
        )
    )
    if leaf < 0:  # not reproduced step by step: name the end of the interval
        leaf, agent, step = 0, 0, (bad_save + 1) * steps_per_save
    return float(t0) + step * float(dt), names[leaf], agent + 1


def _run_adaptive(loop, state0, key, t0, t1, dt0, n_save, rtol, atol, solver):
    if loop.law.has_reset:
        raise FormationError(
            "method: 'adaptive' cannot apply the law's resets after each step; use 'rk4' "
            "(an adaptive law runs without them with law.resetting = 'none')"
        )
    if loop.sensor.noisy:
        raise FormationError("method: 'adaptive' needs a noise-free sensor; use 'rk4' with noise")
    solvers = {"tsit5": diffrax.Tsit5, "kvaerno5": diffrax.Kvaerno5}
    if solver not in solvers:
        raise FormationError(f"solver: must be one of {tuple(solvers)}, got {solver!r}")
    ts = jnp.linspace(t0, t1, n_save + 1)
    # A step size collapsing below dtmin ends the solve (instead of grinding to max_steps).
    dtmin = 1e-12 * (t1 - t0)
    recs, ok, event, message, t_end, bad, biggest = _adaptive_core(
        loop, state0, key, ts, dt0, rtol, atol, dtmin, solvers[solver]()
    )
    names = _leaf_names(state0)
    leaf, agent, kind = (int(v) for v in bad)  # kind: 0 state, 1 rate non-finite, 2 largest
    if bool(ok) and kind == 2:
        return recs
    t_end = float(t_end)
    why = "non-finite state" if bool(ok) else diffrax.RESULTS[message]
    if bool(event):
        why = f"stopped once |state| > {_DIVERGED:.3g}"
    if kind == 2 and not float(biggest) > _DIVERGED:
        raise SimulationError(
            f"adaptive solver stopped at t = {t_end:.6g} with a bounded state ({why}); "
            "the loop may be stiff or discontinuous: try solver='kvaerno5' or method='rk4'",
            time=t_end,
        )
    what = ("it is not finite", "its rate is not finite", f"|value| = {float(biggest):.3g}")[kind]
    raise SimulationError(
        f"simulation blew up at t = {t_end:.6g}: {names[leaf]} of agent {agent + 1} "
        f"diverges ({what}; adaptive solver: {why})",
        time=t_end,
        variable=names[leaf],
    )


def _diverged(t, y, args, **kwargs):
    """Event: some state entry is non-finite or larger than ``_DIVERGED``."""
    leaves = jax.tree_util.tree_leaves(y)
    return jnp.any(jnp.array([~jnp.all(jnp.abs(leaf) <= _DIVERGED) for leaf in leaves]))


@eqx.filter_jit
def _adaptive_core(loop, state0, key, ts, dt0, rtol, atol, dtmin, solver):
    term = diffrax.ODETerm(lambda t, y, args: loop.rate(t, y, key))
    sol = diffrax.diffeqsolve(
        term,
        solver,
        t0=ts[0],
        t1=ts[-1],
        dt0=dt0,
        y0=state0,
        saveat=diffrax.SaveAt(ts=ts, t1=True),
        stepsize_controller=diffrax.PIDController(
            rtol=rtol, atol=atol, dtmin=dtmin, force_dtmin=False
        ),
        max_steps=2_000_000,
        event=diffrax.Event(_diverged),
        throw=False,
    )
    n = ts.shape[0]
    recs = jax.vmap(lambda t, y: loop.record(t, y, key))(
        ts, jax.tree_util.tree_map(lambda a: a[:n], sol.ys)
    )
    # On failure diffrax packs the saves it reached first, then the final state, then infs.
    last = jnp.argmax(jnp.where(jnp.isfinite(sol.ts), sol.ts, -jnp.inf))
    t_end = sol.ts[last]
    y_end = jax.tree_util.tree_map(lambda a: a[last], sol.ys)
    leaf, agent = _first_bad(y_end)
    rate_leaf, rate_agent = _first_bad(loop.rate(t_end, y_end, key))
    big_leaf, big_agent, biggest = _largest(y_end)
    kind = jnp.where(leaf >= 0, 0, jnp.where(rate_leaf >= 0, 1, 2))
    bad = jnp.stack(
        [
            jnp.select([kind == 0, kind == 1], [leaf, rate_leaf], big_leaf),
            jnp.select([kind == 0, kind == 1], [agent, rate_agent], big_agent),
            kind,
        ]
    )
    ok = sol.result == diffrax.RESULTS.successful
    event = sol.result == diffrax.RESULTS.event_occurred
    return recs, ok, event, sol.result, t_end, bad, biggest


def simulate_batch(
    loop: ClosedLoop,
    states0,
    t1: float,
    dt: float,
    *,
    keys=None,
    method: str = "rk4",
    save_dt: float | None = None,
    t0: float = 0.0,
    loop_axes=None,
):
    """Many fixed-step runs at once by ``jax.vmap``: over initial states, keys and optionally gains.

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
    if method not in ("euler", "rk4"):
        raise FormationError(f"method: batches use 'euler' or 'rk4', got {method!r}")
    n_save, steps_per_save = time_grid(float(t0), float(t1), float(dt), save_dt)
    batch = jax.tree_util.tree_leaves(states0)[0].shape[0]
    keys = jax.vmap(jax.random.PRNGKey)(jnp.arange(batch)) if keys is None else keys

    packed, _, bad_save = _run_batch(
        loop, states0, keys, float(t0), float(dt), n_save, steps_per_save, method, loop_axes
    )
    bad_save = np.asarray(bad_save)
    if np.any(bad_save >= 0):
        run = int(np.argmax(bad_save >= 0))
        one = jax.tree_util.tree_map(lambda a: a[run], states0)
        one_loop = _select_run(loop, loop_axes, run)
        names = _leaf_names(jax.tree_util.tree_map(lambda a: a[0], states0))
        t_bad, name, agent = _blow_up(
            one_loop, one, keys[run], t0, dt, int(bad_save[run]), steps_per_save, method, names
        )
        raise SimulationError(
            f"run {run} blew up at t = {t_bad:.6g}: {name} of agent {agent} is not finite",
            time=t_bad,
            variable=name,
        )
    out = _unpack(packed)
    out["time"] = float(t0) + float(dt) * steps_per_save * np.arange(n_save + 1)
    return out


@eqx.filter_jit
def _run_batch(loop, states0, keys, t0, dt, n_save: int, steps_per_save: int, method, loop_axes):
    """:func:`_scan_fixed` vmapped over runs, compiled once per shape and ``loop_axes``."""

    def one(lp, s0, k):
        draws = noise_draws(lp, n_save, steps_per_save, whole_run=False)
        return _scan_fixed(lp, s0, k, t0, dt, n_save, steps_per_save, method, False, draws)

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
