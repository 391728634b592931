"""Run-only speed of the formationkit engine against bare JAX, numba and scipy, in one process.

Every formationkit time is shown as a ratio against a baseline timed in the same process (the
compile times, which need a fresh process each, are the exception). Sections (``--only NAME``):

* ``regulation``: the regulation law (3.24) on a chain MPF through ``simulate``, against a bare
  ``jax.lax.scan`` RK4 of the same law written by hand in jnp, and a numba ``@njit`` RK4;
* ``cfsfc``: CFSFC (3.4)-(3.5) on the Henneberg MPF of ``formationkit compare --agents N``,
  against a bare ``lax.scan`` RK4 of the same right-hand side with ``jax.ops.segment_sum``;
* ``compile``: first call minus run-only, each case in a fresh subprocess (fig3.6 and the
  1000-agent chain), and the import time;
* ``noise``: a noisy sensor against the noise-free one (chain and fig3.6), with the cost of
  ``jax.random.normal`` per number on this machine;
* ``batch``: ``simulate_batch`` of perturbed fig3.6 runs, per run, against a bare ``jax.vmap``
  of the ``lax.scan`` RK4 and a ``scipy.integrate.solve_ivp`` loop.

Each measurement is called once (the first call: compile + run), then repeated; the table gives
the minimum and the median of the repeats (run only), and ratios of the minima. Run
``python benchmarks/engine_benchmark.py`` (a few minutes) or ``--quick`` (N = 5, 2 s of motion,
no numba: a smoke test, its numbers are not the targets'). numba is a benchmark-only extra
(``pip install -e ".[bench]"``); without it the numba rows say "numba not installed".
"""

from __future__ import annotations

import argparse
import functools
import json
import os
import platform
import statistics
import subprocess
import sys
import time
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
SECTIONS = ("regulation", "cfsfc", "compile", "noise", "batch")
DT = 0.01  # chain and CFSFC runs: RK4 step ...
SAVE_DT = 0.1  # ... and record interval
GAIN = 2.0
VELOCITY = (0.5, 0.25)  # chain: p1*(t) = [0.5 t, 0.25 t]; CFSFC: the leader's velocity
SEED = 1
PERTURBATION = 0.05  # standard deviation of the perturbation of the starts
NOISE_STD = 0.01
FACTOR = 2.0  # "within 2x"
IVP_FACTOR = 300.0  # the batch, per run, at least this far below solve_ivp per run
COMPILE_LIMIT = 1.0  # seconds
RUN_LIMIT = 0.2  # seconds, run-only of the 1000-agent chain
MAX_RUNS = 50


@dataclass(frozen=True)
class Config:
    """What one invocation measures."""

    agents: tuple[int, ...]  # chain and CFSFC sizes
    duration: float  # seconds of motion of the chain and CFSFC runs
    fig_duration: float | None  # of the fig3.6 runs (None: the scenario's 50 s)
    batch: int  # runs in the fig3.6 batch
    ivp_runs: int  # solve_ivp runs timed
    min_runs: int  # repeats of each measurement: at least this many ...
    budget: float  # ... and more until they add up to this many seconds (at most MAX_RUNS)
    compile_cases: tuple[str, ...]
    processes: int  # fresh processes per compile case
    quick: bool = False


FULL = Config((5, 100, 1000), 50.0, None, 1000, 20, 5, 2.0, ("fig3.6", "chain1000"), 3)
QUICK = Config((5,), 2.0, 2.0, 16, 3, 3, 0.02, ("fig3.6",), 1, quick=True)


# ---------------------------------------------------------------- timing and rows


@dataclass(frozen=True)
class Timing:
    """One measurement: its first call (compile + run) and the repeats after it (run only)."""

    first: float
    runs: tuple[float, ...]

    @property
    def best(self) -> float:
        return min(self.runs)

    @property
    def median(self) -> float:
        return statistics.median(self.runs)

    @property
    def compile(self) -> float:
        """First call minus run-only."""
        return self.first - self.best

    def per(self, count: int) -> Timing:
        """The same timing divided by ``count`` (per run of a batch)."""
        return Timing(self.first / count, tuple(r / count for r in self.runs))


def timed(fn, cfg: Config) -> tuple[Timing, object]:
    """Call ``fn`` once, then repeat it (see :class:`Config`); (timing, last result).

    ``fn`` must return host values (NumPy), so that its time covers the whole computation.
    """
    tic = time.perf_counter()
    out = fn()
    first = time.perf_counter() - tic
    runs: list[float] = []
    while len(runs) < cfg.min_runs or (sum(runs) < cfg.budget and len(runs) < MAX_RUNS):
        tic = time.perf_counter()
        out = fn()
        runs.append(time.perf_counter() - tic)
    return Timing(first, tuple(runs)), out


@dataclass(frozen=True)
class Row:
    """A table row: formationkit's time, the baseline's, their ratio and the target."""

    section: str
    measurement: str
    n: object
    fk: str  # formationkit's time [s], formatted
    baseline: str
    base: str  # the baseline's time [s], formatted
    ratio: str = "-"
    target: str = "-"
    met: bool | None = None


def _s(t: Timing | float) -> str:
    """``min (median)`` of a timing, or one number, in seconds."""
    if isinstance(t, Timing):
        return f"{t.best:.3g} ({t.median:.3g})"
    return f"{t:.3g}"


def compared(section, what, n, fk: Timing, baseline: str, base: Timing, label: str,
             limit: float | None = None, inverse: bool = False, note: str = "") -> Row:  # fmt: skip
    """formationkit against a baseline: ``fk/base`` (``base/fk`` if ``inverse``) of the minima.

    With ``limit`` the row is judged: the ratio must be at most ``limit`` (at least, if inverse).
    """
    value = base.best / fk.best if inverse else fk.best / base.best
    target, met = "-", None
    if limit is not None:
        target = f"{'>=' if inverse else '<='} {limit:g}x{note}"
        met = value >= limit if inverse else value <= limit
    return Row(section, what, n, _s(fk), baseline, _s(base), f"{label} {value:.3g}x", target, met)


# ---------------------------------------------------------------- a hand-written RK4 in JAX


def rk4_scan(rhs, y0, n_save: int, per_save: int, dt: float, noise=None, per_interval=False):
    """Classical RK4 of ``y' = rhs(t, y, w)`` (y a pytree) as nested ``lax.scan``s.

    The outer scan runs over the records, the inner one over the ``per_save`` steps between
    them; returns the records ``(n_save + 1, ...)``, ``y0`` first. ``w`` is the step's noise
    sample, held through its four stages: ``noise(k)`` drawn in step k or, with
    ``per_interval``, the samples of a record interval's steps drawn at once by
    ``vmap(noise)`` before its inner scan; ``None`` without ``noise``. Not jitted.
    """
    import jax
    import jax.numpy as jnp

    def axpy(a, x, y):
        return jax.tree.map(lambda xi, yi: yi + a * xi, x, y)

    def step(y, kw):
        k, w = kw
        if noise is not None and not per_interval:
            w = noise(k)
        t = k * dt
        k1 = rhs(t, y, w)
        k2 = rhs(t + dt / 2, axpy(dt / 2, k1, y), w)
        k3 = rhs(t + dt / 2, axpy(dt / 2, k2, y), w)
        k4 = rhs(t + dt, axpy(dt, k3, y), w)
        incr = jax.tree.map(lambda a, b, c, d: (a + 2 * b + 2 * c + d) / 6, k1, k2, k3, k4)
        return axpy(dt, incr, y), None

    def record(y, s):
        ks = s * per_save + jnp.arange(per_save)
        w = jax.vmap(noise)(ks) if noise is not None and per_interval else None
        y, _ = jax.lax.scan(step, y, (ks, w))
        return y, y

    _, saved = jax.lax.scan(record, y0, jnp.arange(n_save))
    return jax.tree.map(lambda a, b: jnp.concatenate([a[None], b]), y0, saved)


def _grid(duration: float, dt: float, save_dt: float) -> tuple[int, int]:
    """(records after the first, steps per record)."""
    return round(duration / save_dt), round(save_dt / dt)


# ---------------------------------------------------------------- 1. regulation on a chain MPF


def chain_spec(n: int):
    """Edges (2,1) and (i,i-1), (i,i-2) for i >= 3; agent i desired at (-i, i % 2)."""
    from formationkit.control.setup import FormationSpec

    edges = [(2, 1)] + [e for i in range(3, n + 1) for e in ((i, i - 1), (i, i - 2))]
    shape = np.array([[-float(i), float(i % 2)] for i in range(1, n + 1)])
    return FormationSpec(tuple(edges), shape)


def chain_problem(n: int):
    """The chain regulation loop, built through the library as a user would, and the arrays
    of the hand-written baselines; (loop, state0, problem). The start is the shape perturbed
    by N(0, 0.05^2), seed 1."""
    from formationkit.control import FormationProblem, InitialState, LeaderMotion
    from formationkit.control.regulation import RegulationLaw
    from formationkit.references import Reference
    from formationkit.scenarios.build import compose

    spec = chain_spec(n)
    p0 = spec.shape + PERTURBATION * np.random.default_rng(SEED).standard_normal(spec.shape.shape)
    motion = LeaderMotion(Reference.from_strings([f"{VELOCITY[0]}*t", f"{VELOCITY[1]}*t"]))
    params = RegulationLaw.Params(gains=[GAIN] * n)
    loop, state0 = compose(RegulationLaw, FormationProblem(spec, motion, InitialState(p0)), params)
    # The baselines' arrays, by hand: agent i (0-based) follows i - 1, r_ji* = p_j* - p_i*.
    chain = np.arange(-1, n - 1)
    rstar = np.zeros((n, 2))
    rstar[1:] = spec.shape[chain[1:]] - spec.shape[1:]
    problem = {"chain": chain, "rstar": rstar, "gains": np.full(n, GAIN), "p0": p0}
    return loop, state0, problem


def bare_regulation(problem, reference, n_save: int, per_save: int, dt: float, noise=None,
                    per_interval=False):  # fmt: skip
    """The regulation law in jnp with an index gather, integrated by :func:`rk4_scan`.

    Leader ``v_1 = -k_1 (p_1 - p_1*(t))``; follower ``v_i = k_i ((p_j - p_i) - r_ji*)``
    with j its chain leader (``problem["chain"]``, -1 for the leader). With ``noise``
    (``k -> (N, dim)``, see :func:`rk4_scan`) row i is added to what agent i reads: the
    leader's own position, follower i's r_ij. Returns the unjitted
    ``p0 -> positions (n_save + 1, N, dim)``.
    """
    import jax.numpy as jnp

    chain = problem["chain"]
    leader = int(np.flatnonzero(chain < 0)[0])
    j = jnp.asarray(np.where(chain < 0, leader, chain))  # the leader's row is replaced below
    gains = jnp.asarray(problem["gains"])
    rstar = jnp.asarray(problem["rstar"])

    def rhs(t, p, w):
        if w is None:
            v = gains[:, None] * ((p[j] - p) - rstar)  # v_i = k_i ((p_j - p_i) - r_ji*)
            return v.at[leader].set(-gains[leader] * (p[leader] - reference(t)))  # v_1
        v = gains[:, None] * ((p[j] - p) - w - rstar)  # agent i reads r_ij + w_i
        return v.at[leader].set(-gains[leader] * (p[leader] + w[leader] - reference(t)))

    return lambda p0: rk4_scan(rhs, p0, n_save, per_save, dt, noise, per_interval)


def _chain_reference(t):
    import jax.numpy as jnp

    return jnp.stack([VELOCITY[0] * t, VELOCITY[1] * t])


@functools.cache
def numba_kernel():
    """The chain law and its RK4 as numba ``@njit`` loops over agents, or None without numba."""
    try:
        import numba
    except ImportError:
        return None

    @numba.njit(cache=False)
    def rhs(t, p, chain, rstar, gains, velocity, out):
        n, dim = p.shape
        for i in range(n):
            j = chain[i]
            for a in range(dim):
                if j < 0:
                    out[i, a] = -gains[i] * (p[i, a] - velocity[a] * t)
                else:
                    out[i, a] = gains[i] * ((p[j, a] - p[i, a]) - rstar[i, a])

    @numba.njit(cache=False)
    def axpy(out, y, a, k):
        n, dim = y.shape
        for i in range(n):
            for b in range(dim):
                out[i, b] = y[i, b] + a * k[i, b]

    @numba.njit(cache=False)
    def run(p0, chain, rstar, gains, velocity, n_save, per_save, dt):
        n, dim = p0.shape
        saved = np.empty((n_save + 1, n, dim))
        saved[0] = p0
        p = p0.copy()
        y, k1, k2 = np.empty_like(p), np.empty_like(p), np.empty_like(p)
        k3, k4 = np.empty_like(p), np.empty_like(p)
        for s in range(n_save):
            for m in range(per_save):
                t = (s * per_save + m) * dt
                rhs(t, p, chain, rstar, gains, velocity, k1)
                axpy(y, p, dt / 2, k1)
                rhs(t + dt / 2, y, chain, rstar, gains, velocity, k2)
                axpy(y, p, dt / 2, k2)
                rhs(t + dt / 2, y, chain, rstar, gains, velocity, k3)
                axpy(y, p, dt, k3)
                rhs(t + dt, y, chain, rstar, gains, velocity, k4)
                for i in range(n):
                    for b in range(dim):
                        p[i, b] += dt * (k1[i, b] + 2 * k2[i, b] + 2 * k3[i, b] + k4[i, b]) / 6
            saved[s + 1] = p
        return saved

    return run


def regulation_at(n: int, cfg: Config, floor: bool):
    """Section 1 at one N: simulate against the bare scan and numba; (rows, notes)."""
    import jax
    import jax.numpy as jnp

    from formationkit.sim import simulate

    section = "1 regulation"
    n_save, per_save = _grid(cfg.duration, DT, SAVE_DT)
    loop, state0, problem = chain_problem(n)
    fk, run = timed(lambda: simulate(loop, state0, cfg.duration, DT, save_dt=SAVE_DT), cfg)
    final = run["position"][-1]
    bare = jax.jit(bare_regulation(problem, _chain_reference, n_save, per_save, DT))
    p0 = jnp.asarray(problem["p0"])
    base, traj = timed(lambda: np.asarray(bare(p0)), cfg)
    rows = [compared(section, "simulate vs bare lax.scan RK4 (jnp, index gather)", n, fk,
                     "bare lax.scan", base, "simulate/bare", FACTOR)]  # fmt: skip
    diffs = [f"bare {np.abs(traj[-1] - final).max():.1e}"]
    kernel = None if cfg.quick else numba_kernel()  # numba compiles for seconds
    what = "simulate vs numba @njit RK4 (loops over agents)"
    if kernel is None:
        why = "numba skipped by --quick" if cfg.quick else "numba not installed"
        rows.append(Row(section, what, n, _s(fk), why, "-"))
    else:
        args = (problem["chain"], problem["rstar"], problem["gains"], np.asarray(VELOCITY))
        numba_t, saved = timed(lambda: kernel(problem["p0"], *args, n_save, per_save, DT), cfg)
        limit = FACTOR if n == 1000 else None
        rows.append(compared(section, what, n, fk, "numba", numba_t, "simulate/numba", limit))
        diffs.append(f"numba {np.abs(saved[-1] - final).max():.1e}")
    if n == 1000:
        rows.append(Row(section, "simulate run-only, absolute", n, _s(fk), "-", "-",
                        target=f"< {RUN_LIMIT:g} s", met=fk.best < RUN_LIMIT))  # fmt: skip
    notes = [f"- 1, N = {n}: final positions, max |p_simulate - p_baseline|: {', '.join(diffs)}; "
             f"simulate's first call {fk.first:.3g} s (compile ~ {fk.compile:.3g} s)."]  # fmt: skip
    if floor:  # the fixed cost of a call: one record interval (10 steps)
        fk1, _ = timed(lambda: simulate(loop, state0, SAVE_DT, DT, save_dt=SAVE_DT), cfg)
        bare1 = jax.jit(bare_regulation(problem, _chain_reference, 1, per_save, DT))
        base1, _ = timed(lambda: np.asarray(bare1(p0)), cfg)
        notes.append(f"- 1, N = {n}: the cost of a call, a run of one record interval "
                     f"(10 steps): simulate {fk1.best * 1e3:.3g} ms, bare {base1.best * 1e3:.3g} "
                     f"ms, of a {cfg.duration:g} s run {fk.best * 1e3:.3g} ms and "
                     f"{base.best * 1e3:.3g} ms.")  # fmt: skip
    return rows, notes


def section_regulation(cfg: Config):
    rows, notes = [], []
    for n in cfg.agents:
        r, t = regulation_at(n, cfg, floor=n == min(cfg.agents) and not cfg.quick)
        rows, notes = rows + r, notes + t
    notes.append(
        "- 1: simulate records position, control, distance_error, tracking_error and zeta at "
        "every record; the bare scan and numba record the positions only."
    )
    return rows, notes


# ---------------------------------------------------------------- 2. CFSFC on a Henneberg MPF


def cfsfc_problem(n: int, duration: float):
    """CFSFC on the formation of ``formationkit compare --agents n --seed 1``, as
    ``compare_laws`` builds it: the Henneberg MPF (median d* scaled to 1), the leader moving at
    [0.5, 0.25] from its shape position, followers perturbed by 0.05 (seed 1), at rest, the
    (3.5) gains; (spec, params, loop, state0)."""
    from formationkit.analysis.compare import perturbed_start, straight_line
    from formationkit.cli import _comparison_formation
    from formationkit.control import FormationProblem, InitialState, LeaderMotion
    from formationkit.control.cfsfc import CFSFCLaw
    from formationkit.scenarios.build import compose

    spec, _ = _comparison_formation("", n, SEED)
    start = spec.shape[spec.roles().leader - 1]
    reference = straight_line(start, VELOCITY)
    motion = LeaderMotion(reference, np.asarray(reference(duration)))
    speed = float(np.linalg.norm(VELOCITY))
    params = CFSFCLaw.Params.model_validate(CFSFCLaw.compare_params(n, speed))
    p0 = perturbed_start(spec, start, PERTURBATION, SEED)
    initial = InitialState(p0, np.zeros_like(p0))
    loop, state0 = compose(CFSFCLaw, FormationProblem(spec, motion, initial), params)
    return spec, params, loop, state0


def bare_cfsfc(spec, params, n_save: int, per_save: int, dt: float):
    """CFSFC's right-hand side in jnp over edge index arrays, integrated by :func:`rk4_scan`.

    Follower i: ``u_i = -k_f sum_{(i,j) in G_f} (v_i - v_j)
    + c sum_{(i,j) in G_sh} (d_ij*^2 - |p_i - p_j|^2)(p_i - p_j)``; the leader's u is 0.
    G_sh: the constraint edges, undirected; G_f: a link touching the leader is one-way
    towards it, other links two-way. Returns the unjitted ``(p0, v0) -> (p, v)`` records.
    """
    import jax
    import jax.numpy as jnp

    n, leader = spec.n, params.leader - 1
    kf, c = params.flocking_gain, params.shape_gain
    pairs = sorted({(min(i, j) - 1, max(i, j) - 1) for i, j in spec.edges})
    flock = set()
    for a, b in pairs:
        flock |= {(b if a == leader else a, leader)} if leader in (a, b) else {(a, b), (b, a)}
    f_src, f_dst = (np.array(x) for x in zip(*sorted(flock), strict=True))
    shape_edges = [(i, j) for a, b in pairs for i, j in ((a, b), (b, a)) if i != leader]
    s_src, s_dst = (np.array(x) for x in zip(*shape_edges, strict=True))
    dstar_sq = jnp.asarray(np.sum((spec.shape[s_src] - spec.shape[s_dst]) ** 2, axis=-1))

    def rhs(t, y, w):
        p, v = y
        align = jax.ops.segment_sum(v[f_src] - v[f_dst], f_src, num_segments=n)
        r = p[s_src] - p[s_dst]
        gap = (dstar_sq - jnp.sum(r**2, axis=-1))[:, None] * r
        push = jax.ops.segment_sum(gap, s_src, num_segments=n)
        return v, -kf * align + c * push  # p' = v, v' = u, eqs. (3.4)-(3.5)

    return lambda p0, v0: rk4_scan(rhs, (p0, v0), n_save, per_save, dt)


def cfsfc_at(n: int, cfg: Config):
    """Section 2 at one N; (rows, notes)."""
    import jax

    from formationkit.sim import simulate

    n_save, per_save = _grid(cfg.duration, DT, SAVE_DT)
    spec, params, loop, state0 = cfsfc_problem(n, cfg.duration)
    fk, run = timed(lambda: simulate(loop, state0, cfg.duration, DT, save_dt=SAVE_DT), cfg)
    bare = jax.jit(bare_cfsfc(spec, params, n_save, per_save, DT))
    x0 = state0[0]
    base, (p, v) = timed(
        lambda: tuple(np.asarray(a) for a in bare(x0["position"], x0["velocity"])), cfg
    )
    what = "simulate vs bare lax.scan RK4 (jnp, segment_sum)"
    rows = [compared("2 CFSFC", what, n, fk, "bare lax.scan", base, "simulate/bare", FACTOR,
                     note=" (as in 1)")]  # fmt: skip
    dp = np.abs(p[-1] - run["position"][-1]).max()
    dv = np.abs(v[-1] - run["velocity"][-1]).max()
    notes = [f"- 2, N = {n} ({len(spec.edges)} constraint edges): final state, max "
             f"|simulate - bare|: position {dp:.1e}, velocity {dv:.1e}; simulate's first call "
             f"{fk.first:.3g} s (compile ~ {fk.compile:.3g} s)."]  # fmt: skip
    return rows, notes


def section_cfsfc(cfg: Config):
    rows, notes = [], []
    for n in cfg.agents:
        r, t = cfsfc_at(n, cfg)
        rows, notes = rows + r, notes + t
    notes.append(
        "- 2: simulate also records control, distance_error, tracking_error and "
        "velocity_error; the bare scan records (p, v)."
    )
    return rows, notes


# ---------------------------------------------------------------- 3. compile time, fresh processes


def fig36(overrides=(), duration: float | None = None):
    """fig3.6 built as ``formationkit run`` builds it; (scenario, Built, simulate kwargs)."""
    from formationkit.scenarios import load_scenario, resolve
    from formationkit.scenarios.build import build

    source, text = resolve("fig3.6")
    sc = load_scenario(text, source, list(overrides))
    b = build(sc, source)
    kwargs = dict(b.run_kwargs)
    if duration is not None:
        kwargs["t1"] = duration
    return sc, b, kwargs


def compile_child(case: str, duration: float | None, runs: int) -> dict:
    """In a fresh process: import time, build time, the first call and ``runs`` more."""
    tic = time.perf_counter()
    import jax.numpy as jnp

    import formationkit.control.regulation  # noqa: F401
    import formationkit.scenarios.build  # noqa: F401
    from formationkit.sim import simulate

    (jnp.zeros(1) + 1).block_until_ready()  # start the XLA CPU client
    out = {"case": case, "import": time.perf_counter() - tic}
    tic = time.perf_counter()
    if case == "fig3.6":
        _, b, kwargs = fig36(duration=duration)
        loop, state0 = b.loop, b.state0
    elif case.startswith("chain"):
        loop, state0, _ = chain_problem(int(case[len("chain") :]))
        kwargs = {"t1": duration or 50.0, "dt": DT, "save_dt": SAVE_DT}
    else:
        raise SystemExit(f"--child: unknown case {case!r}")
    out["build"] = time.perf_counter() - tic
    walls = []
    for _ in range(1 + runs):
        tic = time.perf_counter()
        simulate(loop, state0, **kwargs)
        walls.append(time.perf_counter() - tic)
    return out | {"first": walls[0], "runs": walls[1:]}


def run_child(case: str, duration: float | None, runs: int) -> dict:
    """:func:`compile_child` in a fresh interpreter, with no compilation cache on disk."""
    cmd = [sys.executable, str(Path(__file__).resolve()), "--child", case, "--runs", str(runs)]
    if duration is not None:
        cmd += ["--duration", repr(duration)]
    env = dict(os.environ, JAX_ENABLE_COMPILATION_CACHE="false")
    print(f"  compile: {case} in a fresh process ...", file=sys.stderr, flush=True)
    tic = time.perf_counter()
    proc = subprocess.run(cmd, capture_output=True, text=True, check=False, env=env)
    wall = time.perf_counter() - tic
    if proc.returncode != 0:
        raise SystemExit(f"compile child {case} failed:\n{proc.stderr}")
    out = json.loads([line for line in proc.stdout.splitlines() if line.startswith("{")][-1])
    return out | {"wall": wall}


def section_compile(cfg: Config):
    rows, notes = [], []
    for case in cfg.compile_cases:
        duration = cfg.fig_duration if case == "fig3.6" else (cfg.duration if cfg.quick else None)
        children = [run_child(case, duration, cfg.min_runs) for _ in range(cfg.processes)]
        timings = [Timing(r["first"], tuple(r["runs"])) for r in children]
        compile_t = Timing(0.0, tuple(t.compile for t in timings))  # one per fresh process
        run_t = Timing(0.0, tuple(t.best for t in timings))
        import_t = Timing(0.0, tuple(r["import"] for r in children))
        n, label = (5, "fig3.6") if case == "fig3.6" else (int(case[5:]), "chain regulation")
        rows.append(Row("3 compile", f"{label}: compile = first call - run-only", n,
                        _s(compile_t), "run only", _s(run_t),
                        f"compile/run {compile_t.best / run_t.best:.3g}x",
                        f"< {COMPILE_LIMIT:g} s", compile_t.best < COMPILE_LIMIT))  # fmt: skip
        rows.append(Row("3 compile", "  import formationkit + JAX, first jnp op (same process)",
                        n, _s(import_t), "-", "-"))  # fmt: skip
        build = statistics.median(r["build"] for r in children)
        wall = statistics.median(r["wall"] for r in children)
        notes.append(f"- 3, {case}: {cfg.processes} fresh processes; median build {build:.3g} s; "
                     f"median wall of a whole process (interpreter start, imports, build, "
                     f"{1 + cfg.min_runs} calls) {wall:.3g} s.")  # fmt: skip
    notes.append(
        "- 3: each process has `JAX_ENABLE_COMPILATION_CACHE=false`, so no compiled code is "
        "shared with any other; a compile time is its first call minus its fastest later call."
    )
    return rows, notes


# ---------------------------------------------------------------- 4. noise


def noisy_chain(loop, n: int):
    """The chain loop with noise on the own positions and relative positions it reads."""
    import equinox as eqx

    from formationkit.sensing import Sensor

    noise = {"own_position": NOISE_STD, "relative_position": NOISE_STD}
    sensor = Sensor(n, loop.sensor.edges, own_position=True, relative_position=True,
                    distance=True, noise=noise)  # fmt: skip
    return eqx.tree_at(lambda lp: lp.sensor, loop, sensor)


def normal_cost(m: int, steps: int, cfg: Config, dtype: str) -> float:
    """Seconds per number of ``jax.random.normal(fold_in(key, k), (m,), dtype)``, k < steps."""
    import jax
    import jax.numpy as jnp

    @jax.jit
    def draw(key):
        def body(acc, k):
            z = jax.random.normal(jax.random.fold_in(key, k), (m,), dtype)
            return acc + jnp.sum(z.astype(jnp.float64)), None

        return jax.lax.scan(body, jnp.zeros(()), jnp.arange(steps))[0]

    key = jax.random.PRNGKey(0)
    t, _ = timed(lambda: float(draw(key)), cfg)
    return t.best / (steps * m)


def noise_note(label, clean: Timing, noisy: Timing, loop, steps: int, cfg: Config) -> str:
    """The noisy run's extra cost per step beside the cost of the normals it draws."""
    shapes = loop.sensor.noise_shapes(loop.plant.dim, loop.plan())
    m = sum(int(np.prod(s)) for s in shapes.values())  # numbers drawn per step
    c64, c32 = (normal_cost(m, steps, cfg, dtype) for dtype in ("float64", "float32"))
    step = clean.best / steps
    extra = (noisy.best - clean.best) / steps
    return (f"- 4, {label}: {m} normals per step (the rows the law reads). jax.random.normal, "
            f"with its fold_in, costs {c64 * 1e9:.3g} ns per float64 number here "
            f"({c32 * 1e9:.3g} ns per float32): {m * c64 * 1e6:.3g} us ({m * c32 * 1e6:.3g} us) "
            f"a step, {m * c64 / step:.2g}x ({m * c32 / step:.2g}x) the {step * 1e6:.3g} us of "
            f"the whole noise-free step. The noisy simulate pays {extra * 1e6:.3g} us a step "
            f"more than the noise-free one.")  # fmt: skip


def noise_at(n: int, cfg: Config):
    """Section 4 at one N: noisy against noise-free, and the bare scan drawing the same noise."""
    import jax
    import jax.numpy as jnp

    from formationkit.sim import simulate

    section = "4 noise"
    n_save, per_save = _grid(cfg.duration, DT, SAVE_DT)
    loop, state0, problem = chain_problem(n)
    noisy = noisy_chain(loop, n)
    clean_t, _ = timed(lambda: simulate(loop, state0, cfg.duration, DT, save_dt=SAVE_DT), cfg)
    noisy_t, _ = timed(
        lambda: simulate(noisy, state0, cfg.duration, DT, save_dt=SAVE_DT, seed=SEED), cfg
    )
    rows = [compared(section, "chain regulation, noise 0.01 on own + relative position", n,
                     noisy_t, "noise-free", clean_t, "noisy/noise-free", FACTOR)]  # fmt: skip
    key = jax.random.PRNGKey(SEED)

    def noise(k):
        return NOISE_STD * jax.random.normal(jax.random.fold_in(key, k), (n, 2))

    p0 = jnp.asarray(problem["p0"])
    for per_interval, how in ((False, "in each step"), (True, "per record interval")):
        bare = jax.jit(bare_regulation(problem, _chain_reference, n_save, per_save, DT, noise,
                                       per_interval))  # fmt: skip
        bare_t, _ = timed(lambda: np.asarray(bare(p0)), cfg)  # noqa: B023 (called right here)
        rows.append(compared(section, f"  diagnosis: the same noise drawn {how}, bare", n,
                             noisy_t, "bare lax.scan, noisy", bare_t, "simulate/bare"))  # fmt: skip
    steps = round(cfg.duration / DT)
    return rows, [noise_note(f"chain N = {n}", clean_t, noisy_t, noisy, steps, cfg)]


def section_noise(cfg: Config):
    from formationkit.sim import simulate

    rows, notes = [], []
    for n in cfg.agents:
        r, t = noise_at(n, cfg)
        rows, notes = rows + r, notes + t
    _, b, kwargs = fig36(duration=cfg.fig_duration)
    _, noisy, kwargs_noisy = fig36(["sensing.noise.relative_position=0.01"], cfg.fig_duration)
    clean_t, _ = timed(lambda: simulate(b.loop, b.state0, **kwargs), cfg)
    noisy_t, _ = timed(lambda: simulate(noisy.loop, noisy.state0, **kwargs_noisy), cfg)
    rows.append(compared("4 noise", "fig3.6, `--set sensing.noise.relative_position=0.01`", 5,
                         noisy_t, "noise-free", clean_t, "noisy/noise-free", FACTOR))  # fmt: skip
    steps = round(kwargs["t1"] / kwargs["dt"])
    notes.append(noise_note("fig3.6", clean_t, noisy_t, noisy.loop, steps, cfg))
    notes.append(
        "- 4, diagnosis rows: the chain law of 1 written bare with the same count of normals, "
        "one (N, 2) sample per step from fold_in(key, k) held through the step's stages, drawn "
        "either inside each RK4 step or for the 10 steps of a record interval in one vmapped "
        "call before the inner scan. Their noise stream is not the engine's: only the times "
        "compare."
    )
    return rows, notes


# ---------------------------------------------------------------- 5. batch of fig3.6 runs


def fig36_problem(sc) -> dict:
    """fig3.6's arrays for the baselines, by hand: chain i -> i - 1 (0-based), r_ji*, gains."""
    shape = np.asarray(sc.formation.shape, dtype=float)
    chain = np.arange(-1, shape.shape[0] - 1)  # Fig. 3.5: follower i's chain leader is i - 1
    rstar = np.zeros_like(shape)
    rstar[1:] = shape[chain[1:]] - shape[1:]  # r_ji* = p_j* - p_i*
    gains = np.asarray(sc.law.params()["gains"], dtype=float)
    return {"chain": chain, "rstar": rstar, "gains": gains}


def _fig36_reference(t):
    import jax.numpy as jnp

    return jnp.stack([2 + 0.1 * t, 2 * jnp.cos(t)])  # p1*(t) of fig3.6


def solve_ivp_run(
    problem, p0, t1: float, save_dt: float, method="RK45", rtol=1e-6, atol=1e-6
) -> tuple[np.ndarray, int]:
    """The same law, vectorised in NumPy, through ``solve_ivp`` (default RK45, rtol 1e-6),
    output every ``save_dt``; (final positions, right-hand side evaluations)."""
    from scipy.integrate import solve_ivp

    chain, rstar, gains = problem["chain"], problem["rstar"], problem["gains"]
    leader = int(np.flatnonzero(chain < 0)[0])
    j = np.where(chain < 0, leader, chain)

    def rhs(t, y):
        p = y.reshape(p0.shape)
        v = gains[:, None] * ((p[j] - p) - rstar)
        v[leader] = -gains[leader] * (p[leader] - np.array([2 + 0.1 * t, 2 * np.cos(t)]))
        return v.ravel()

    t_eval = np.linspace(0.0, t1, round(t1 / save_dt) + 1)
    sol = solve_ivp(rhs, (0.0, t1), p0.ravel(), method=method, rtol=rtol, atol=atol, t_eval=t_eval)
    if not sol.success:
        raise RuntimeError(f"solve_ivp failed: {sol.message}")
    return sol.y[:, -1].reshape(p0.shape), int(sol.nfev)


def section_batch(cfg: Config):
    import jax
    import jax.numpy as jnp

    from formationkit.sim import simulate_batch

    section = "5 batch"
    sc, b, kwargs = fig36(duration=cfg.fig_duration)
    t1, dt, save_dt = kwargs["t1"], kwargs["dt"], kwargs["save_dt"]
    x0 = np.asarray(b.state0[0]["position"])
    rng = np.random.default_rng(SEED)
    starts = x0 + PERTURBATION * rng.standard_normal((cfg.batch, *x0.shape))
    states0 = ({"position": jnp.asarray(starts)}, {})
    fk, out = timed(lambda: simulate_batch(b.loop, states0, t1, dt, save_dt=save_dt), cfg)
    problem = fig36_problem(sc)
    one_run = bare_regulation(problem, _fig36_reference, *_grid(t1, dt, save_dt), dt)
    bare = jax.jit(jax.vmap(one_run))
    base, traj = timed(lambda: np.asarray(bare(states0[0]["position"])), cfg)
    fk_run = fk.per(cfg.batch)
    rows = [compared(section, f"simulate_batch of {cfg.batch} perturbed fig3.6 runs, per run", 5,
                     fk_run, "bare jax.vmap of lax.scan", base.per(cfg.batch), "batch/vmap",
                     FACTOR)]  # fmt: skip
    walls, finals, nfev = [], [], []
    for k in range(cfg.ivp_runs):
        tic = time.perf_counter()
        final, evaluations = solve_ivp_run(problem, starts[k], t1, save_dt)
        walls.append(time.perf_counter() - tic)
        finals.append(final)
        nfev.append(evaluations)
    ivp = Timing(walls[0], tuple(walls))
    rows.append(compared(section, "  the same, per run, against solve_ivp RK45 rtol 1e-6", 5,
                         fk_run, f"solve_ivp loop, {cfg.ivp_runs} runs", ivp, "solve_ivp/batch",
                         IVP_FACTOR, inverse=True))  # fmt: skip
    # the same comparison at the batch's accuracy: a tolerance at which solve_ivp's error
    # against a tight reference is no larger than that of RK4 at the scenario's dt
    exact = [solve_ivp_run(problem, starts[k], t1, save_dt, "DOP853", 1e-13, 1e-13)[0]
             for k in range(cfg.ivp_runs)]  # fmt: skip
    err_rk4 = np.abs(out["position"][: cfg.ivp_runs, -1] - np.asarray(exact)).max()
    tight_walls, tight_err, tight_nfev, tight_tol = [], 0.0, [], None
    for tol in (1e-8, 1e-9, 1e-10, 1e-11, 1e-12):
        final, _ = solve_ivp_run(problem, starts[0], t1, save_dt, "DOP853", tol, tol)
        if np.abs(final - exact[0]).max() <= err_rk4:
            tight_tol = tol
            break
    if tight_tol is not None:
        for k in range(cfg.ivp_runs):
            tic = time.perf_counter()
            final, evaluations = solve_ivp_run(
                problem, starts[k], t1, save_dt, "DOP853", tight_tol, tight_tol
            )
            tight_walls.append(time.perf_counter() - tic)
            tight_err = max(tight_err, float(np.abs(final - exact[k]).max()))
            tight_nfev.append(evaluations)
        rows.append(compared(section, f"  the same, against solve_ivp DOP853 tol {tight_tol:g} "
                             "(as accurate as the batch)", 5, fk_run,
                             f"solve_ivp loop, {cfg.ivp_runs} runs",
                             Timing(tight_walls[0], tuple(tight_walls)), "solve_ivp/batch",
                             IVP_FACTOR, inverse=True))  # fmt: skip
    err_rk45 = np.abs(np.asarray(finals) - np.asarray(exact)).max()
    final = out["position"][:, -1]
    d_vmap = np.abs(traj[:, -1] - final).max()
    d_ivp = np.abs(np.asarray(finals) - final[: cfg.ivp_runs]).max()
    notes = [
        f"- 5: fig3.6 runs of {t1:g} s, RK4 dt = {dt:g}, records every {save_dt:g} s, every "
        f"agent's start perturbed by N(0, {PERTURBATION:g}^2) (seed {SEED}). The whole batch "
        f"took {_s(fk)} s (first call {fk.first:.3g} s), the vmap {_s(base)} s. Final "
        f"positions, max |batch - baseline|: vmap {d_vmap:.1e}, solve_ivp {d_ivp:.1e} (its "
        f"tolerance). simulate_batch returns position, control, distance_error, tracking_error "
        f"and zeta (38 numbers per record and run); the vmap the positions (10).",
        f"- 5: solve_ivp evaluates the right-hand side {int(np.median(nfev))} times a run "
        f"(median), RK4 {4 * round(t1 / dt)} times. Per evaluation and run, solve_ivp/batch is "
        f"{ivp.best / np.median(nfev) / (fk_run.best / (4 * round(t1 / dt))):.3g}x; per run, "
        f"solve_ivp/vmap is {ivp.best / base.per(cfg.batch).best:.3g}x.",
        f"- 5: error of the final positions against solve_ivp DOP853 at tolerance 1e-13: the "
        f"batch's RK4 {err_rk4:.1e}; RK45 rtol 1e-6 {err_rk45:.1e}"
        + (
            f"; DOP853 at tolerance {tight_tol:g} {tight_err:.1e} with "
            f"{int(np.median(tight_nfev))} evaluations a run (median)."
            if tight_tol is not None
            else "; no DOP853 tolerance down to 1e-12 matched it."
        ),
    ]
    return rows, notes


# ---------------------------------------------------------------- machine and report


def machine() -> str:
    """CPU model, cores, OS, Python and the versions of jax, jaxlib and numba."""
    cpu, os_name = "unknown CPU", platform.platform()
    try:
        cpuinfo = Path("/proc/cpuinfo").read_text().splitlines()
        cpu = next(line.split(":", 1)[1].strip() for line in cpuinfo if "model name" in line)
        release = Path("/etc/os-release").read_text().splitlines()
        pretty = next(line.split("=", 1)[1] for line in release if line.startswith("PRETTY"))
        os_name += f" ({pretty.strip(chr(34))})"
    except (OSError, StopIteration):
        pass
    import jax
    import jaxlib

    try:
        import numba

        numba_version = f"numba {numba.__version__}"
    except ImportError:
        numba_version = "numba not installed"
    nproc = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    return (
        f"{cpu}, {nproc} cores available (os.cpu_count {os.cpu_count()}); {os_name}; "
        f"Python {platform.python_version()}; jax {jax.__version__}, jaxlib {jaxlib.__version__} "
        f"({jax.default_backend()}); {numba_version}; numpy {np.__version__}"
    )


def source_state() -> str:
    """The commit and the files under src/ that differ from it (the engine that was measured)."""
    try:
        run = functools.partial(subprocess.run, capture_output=True, text=True, check=True,
                                cwd=HERE.parent)  # fmt: skip
        head = run(["git", "rev-parse", "--short", "HEAD"]).stdout.strip()
        status = run(["git", "status", "--porcelain", "--", "src"]).stdout.splitlines()
    except (OSError, subprocess.CalledProcessError):
        return "not a git checkout"
    changed = [line[3:] for line in status if line[3:].endswith(".py")]
    return f"git {head}" + (f" + uncommitted changes in {', '.join(changed)}" if changed else "")


def table(rows: list[Row]) -> str:
    head = ["section", "measurement", "N", "formationkit [s] min (median)", "baseline",
            "baseline [s] min (median)", "ratio", "target", "met"]  # fmt: skip
    lines = ["| " + " | ".join(head) + " |", "|---|---|---:|---:|---|---:|---|---|---|"]
    for r in rows:
        met = "-" if r.met is None else ("yes" if r.met else "**no**")
        cells = [r.section, r.measurement, str(r.n), r.fk, r.baseline, r.base, r.ratio,
                 r.target, met]  # fmt: skip
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def summary(rows: list[Row]) -> str:
    judged = [r for r in rows if r.met is not None]
    missed = [r for r in judged if not r.met]
    text = f"Targets met: {len(judged) - len(missed)} of {len(judged)}."
    if missed:
        what = [f"{r.section} N = {r.n}: {r.fk + ' s' if r.target.endswith(' s') else r.ratio} "
                f"(target {r.target})" for r in missed]  # fmt: skip
        text += " Not met: " + "; ".join(what) + "."
    return text


RUNNERS = {
    "regulation": section_regulation,
    "cfsfc": section_cfsfc,
    "compile": section_compile,
    "noise": section_noise,
    "batch": section_batch,
}


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--quick", action="store_true", help="N = 5, 2 s runs: a smoke test")
    parser.add_argument("--only", choices=SECTIONS, action="append", help="run this section")
    parser.add_argument("--agents", type=int, nargs="+", help="chain and CFSFC sizes")
    parser.add_argument("--out", type=Path, default=HERE / "results-engine.md")
    parser.add_argument("--child", help=argparse.SUPPRESS)  # a compile case, in a fresh process
    parser.add_argument("--duration", type=float, default=None, help=argparse.SUPPRESS)
    parser.add_argument("--runs", type=int, default=5, help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.child:
        print(json.dumps(compile_child(args.child, args.duration, args.runs)), flush=True)
        return

    import jax

    import formationkit  # noqa: F401  (turns on float64 in JAX, as for every user)
    from formationkit.atomic import write_text

    jax.config.update("jax_enable_x64", True)  # the bare baselines run in float64 too
    cfg = QUICK if args.quick else FULL
    if args.agents:
        cfg = replace(cfg, agents=tuple(args.agents))
    host = machine()
    print(f"machine: {host}", file=sys.stderr)
    rows, notes = [], []
    load = os.getloadavg()[0]
    tic = time.perf_counter()
    for name in args.only or SECTIONS:
        elapsed = time.perf_counter() - tic
        print(f"running {name} ... ({elapsed:.0f} s so far)", file=sys.stderr, flush=True)
        r, t = RUNNERS[name](cfg)
        rows, notes = rows + r, notes + t
    total = time.perf_counter() - tic
    command = "python benchmarks/engine_benchmark.py" + (" --quick" if cfg.quick else "")
    command += "".join(f" --only {s}" for s in args.only or [])
    command += f" --agents {' '.join(map(str, args.agents))}" if args.agents else ""
    title = (
        f"# formationkit engine: run-only speed against bare baselines"
        f"{' (quick)' if cfg.quick else ''}\n\n"
        f"Each ratio compares two timings made in the same process (compile: a fresh process "
        f"per case). Times are the minimum (median) of repeated run-only calls after a first "
        f"call that compiles; ratios are of the minima. Chain and CFSFC runs: {cfg.duration:g} "
        f"s, RK4 dt = {DT}, records every {SAVE_DT} s.\n\n"
        f"Machine: {host}\n\n"
        f"Source: {source_state()}\n\n"
        f"Run: `{command}` on {time.strftime('%Y-%m-%d %H:%M')} ({total:.0f} s; 1-minute load "
        f"average {load:.2f} at the start, {os.getloadavg()[0]:.2f} at the end)\n\n"
    )
    text = title + table(rows) + "\n" + summary(rows) + "\n\n" + "\n".join(notes) + "\n"
    print(text)
    write_text(args.out, text)
    print(f"written to {args.out}", file=sys.stderr)


if __name__ == "__main__":
    main()
