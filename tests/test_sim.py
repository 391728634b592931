"""The closed-loop engine: ClosedLoop, fixed-step and adaptive integration, batches, results.

Every expected value comes from an independent source: closed forms (``scipy.linalg.expm``),
numpy reimplementations of the measured quantities, or invariants of the laws written here.
"""

from __future__ import annotations

import diffrax
import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.linalg
import xarray as xr
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

import formationkit
from formationkit.dynamics import DoubleIntegrator, SingleIntegrator
from formationkit.dynamics.plant import ACCELERATION, UNICYCLE
from formationkit.errors import FormationError, SimulationError
from formationkit.sensing import Sensor
from formationkit.sim import (
    ClosedLoop,
    Trajectory,
    check_locality,
    fixed_step,
    load_dataset,
    save_dataset,
    simulate,
    simulate_batch,
)
from formationkit.sim import adaptive as adaptive_module
from formationkit.sim import scan as scan_module
from formationkit.sim.solvers import RK4, Adaptive, Euler
from formationkit.variables import Variable
from tests.laws import BareLaw

# ---------------------------------------------------------------------------------------------
# Small laws, written for the tests
# ---------------------------------------------------------------------------------------------


def ring_edges(n: int) -> list[tuple[int, int]]:
    """Undirected ring as directed sensing edges both ways (1-based)."""
    fwd = [(i, i % n + 1) for i in range(1, n + 1)]
    return fwd + [(j, i) for i, j in fwd]


def laplacian(n: int, edges) -> np.ndarray:
    """Out-degree Laplacian: (L p)_i = sum over edges (i, j) of p_i - p_j."""
    lap = np.zeros((n, n))
    for i, j in edges:
        lap[i - 1, i - 1] += 1.0
        lap[i - 1, j - 1] -= 1.0
    return lap


class LinearLaw(BareLaw):
    """u_i = -k sum_{(i,j)} r_ij + A p_i: with single integrators, p' = (-k L (x) I + I (x) A) p."""

    k: jax.Array
    a: jax.Array
    src: tuple[int, ...] = eqx.field(static=True)

    def __init__(self, sensor: Sensor, k=1.0, a=None):
        dim = 2 if a is None else np.shape(a)[0]
        self.n_agents = sensor.n_agents
        self.k = jnp.asarray(k, dtype=float)
        self.a = jnp.zeros((dim, dim)) if a is None else jnp.asarray(a, dtype=float)
        self.src = tuple(int(i) for i in sensor.source)

    def command(self, t, y, z):
        consensus = jax.ops.segment_sum(
            y.relative_position, jnp.asarray(self.src, dtype=jnp.int32), self.n_agents
        )
        return -self.k * consensus + y.own_position @ self.a.T


class ScaleOwn(BareLaw):
    """u_i = c_i * measured p_i (own position only); a law state z_i' = g_i z_i, z(0) = 1."""

    c: jax.Array
    g: jax.Array

    def __init__(self, n, c, g=0.0):
        self.n_agents = n
        self.c = jnp.broadcast_to(jnp.asarray(c, dtype=float), (n,))
        self.g = jnp.broadcast_to(jnp.asarray(g, dtype=float), (n,))

    def init(self, y0):
        return {"theta_hat": jnp.ones((self.n_agents, 1))}

    def command(self, t, y, z):
        return self.c[:, None] * y.own_position

    def rate(self, t, y, z):
        return {"theta_hat": self.g[:, None] * z["theta_hat"]}


class FilteredLaw(BareLaw):
    """A law with internal state: z' = a (y_own - z), u = -k sum r_ij - b z; reset clips z."""

    variables = {"zf": Variable(("agent", "axis"), "m", "the filter state z")}

    k: jax.Array
    a: jax.Array
    b: jax.Array
    src: tuple[int, ...] = eqx.field(static=True)

    def __init__(self, sensor, k=1.0, a=3.0, b=0.5):
        self.n_agents = sensor.n_agents
        self.k, self.a, self.b = (jnp.asarray(v, dtype=float) for v in (k, a, b))
        self.src = tuple(int(i) for i in sensor.source)

    def init(self, y0):
        return {"zf": y0.own_position}

    def command(self, t, y, z):
        s = jax.ops.segment_sum(
            y.relative_position, jnp.asarray(self.src, dtype=jnp.int32), self.n_agents
        )
        return -self.k * s - self.b * z["zf"]

    def rate(self, t, y, z):
        return {"zf": self.a * (y.own_position - z["zf"])}

    has_reset = True

    def reset(self, t, y, z):
        return {"zf": jnp.clip(z["zf"], -0.8, 0.8)}

    def record(self, t, y, z):
        return {"zf": z["zf"]}


ROT = np.array([[-0.2, 1.0], [-1.0, -0.2]])  # a decaying rotation for p_i' = A p_i


def linear_loop(n=4, k=1.0, a=ROT, noise=None):
    sensor = Sensor(n, ring_edges(n), distance=False, noise=noise)
    return ClosedLoop(SingleIntegrator(n), sensor, LinearLaw(sensor, k, a))


def exact_linear(loop, p0, times):
    """p(t) = expm(M t) p0 with M = -k L (x) I + I (x) A, agent-major rows."""
    n, dim = p0.shape
    lap = laplacian(n, loop.sensor.edges)
    m = -float(loop.law.k) * np.kron(lap, np.eye(dim)) + np.kron(np.eye(n), np.asarray(loop.law.a))
    return np.stack([(scipy.linalg.expm(m * t) @ p0.reshape(-1)).reshape(n, dim) for t in times])


def start(loop, p0, v0=None):
    return loop.initial_state(loop.plant.initial_state(p0, v0))


P0 = np.array([[0.0, 0.0], [1.0, 0.2], [2.0, 1.5], [0.3, 2.0]])


# ---------------------------------------------------------------------------------------------
# 1, 7: order of accuracy and the adaptive method against closed forms
# ---------------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("solver", "dts", "lo", "hi"),
    [(RK4(), (0.05, 0.025, 0.0125), 14.0, 18.0), (Euler(), (0.01, 0.005, 0.0025), 1.8, 2.2)],
    ids=["rk4", "euler"],
)
def test_fixed_step_order(solver, dts, lo, hi):
    loop = linear_loop()
    s0 = start(loop, P0)
    errors = []
    for dt in dts:
        tr = simulate(loop, s0, 2.0, dt, save_dt=0.1, solver=solver)
        exact = exact_linear(loop, P0, tr.time)
        errors.append(np.abs(tr["position"] - exact).max())
    ratios = [errors[0] / errors[1], errors[1] / errors[2]]
    print(solver.name, "errors", errors, "ratios", ratios)
    assert all(lo <= r <= hi for r in ratios), (errors, ratios)


@pytest.mark.parametrize("solver", ["tsit5", "kvaerno5"])
def test_adaptive_matches_closed_form_and_rk4(solver):
    loop = linear_loop()
    s0 = start(loop, P0)
    diffrax_solver = {"tsit5": diffrax.Tsit5(), "kvaerno5": diffrax.Kvaerno5()}[solver]
    adaptive = Adaptive(rtol=1e-10, atol=1e-12, solver=diffrax_solver)
    tr = simulate(loop, s0, 2.0, 0.01, save_dt=0.1, solver=adaptive)
    exact = exact_linear(loop, P0, tr.time)
    err = np.abs(tr["position"] - exact).max()
    scale = np.abs(exact).max()
    print(solver, "adaptive error", err, "relative", err / scale)
    # explicit Tsit5 meets its tolerance; Kvaerno5's stage equations are only solved to the
    # tolerance by its chord iterations, which costs it a factor ~50 (measured 4.3e-9)
    assert err <= (10 if solver == "tsit5" else 1000) * 1e-10 * scale
    rk4 = simulate(loop, s0, 2.0, 0.0125, save_dt=0.1)
    assert np.abs(rk4["position"] - tr["position"]).max() < 2e-8  # rk4's own error at this dt
    assert tr.attrs["integrator"] == "adaptive" and tr.attrs["solver"] == solver
    np.testing.assert_allclose(tr.time, np.linspace(0, 2, 21), atol=1e-14)


def test_adaptive_refuses_noise():
    loop = linear_loop(noise={"own_position": 0.1})
    with pytest.raises(FormationError, match="noise-free"):
        simulate(loop, start(loop, P0), 1.0, 0.1, solver=Adaptive())


@pytest.mark.parametrize(
    ("make", "field"),
    [
        (lambda: Adaptive(solver="dopri9"), "solver"),
        (lambda: Adaptive(solver=diffrax.Euler()), "solver"),  # not adaptive
        (lambda: Adaptive(rtol=0.0), "rtol"),
        (lambda: Adaptive(atol=float("nan")), "atol"),
    ],
)
def test_adaptive_refuses_bad_settings(make, field):
    with pytest.raises(FormationError, match=rf"^{field}:") as info:
        make()
    assert info.value.field == field and "\n" not in str(info.value)


@pytest.mark.parametrize("solver", ["rk4", "RK4", None])
def test_simulate_refuses_a_solver_that_is_not_an_object(solver):
    loop = linear_loop()
    with pytest.raises(FormationError, match=r"^solver: must be a solver object such as RK4\(\)"):
        simulate(loop, start(loop, P0), 1.0, 0.1, solver=solver)


# ---------------------------------------------------------------------------------------------
# invariants (hypothesis): consensus keeps the centroid, is translation-equivariant and
# shrinks the disagreement
# ---------------------------------------------------------------------------------------------


@settings(max_examples=20, deadline=None)
@given(
    p0=arrays(np.float64, (4, 2), elements=st.floats(-10, 10)),
    k=st.floats(0.05, 3.0),
    shift=arrays(np.float64, (2,), elements=st.floats(-100, 100)),
)
def test_consensus_invariants(p0, k, shift):
    loop = linear_loop(k=k, a=np.zeros((2, 2)))
    tr = simulate(loop, start(loop, p0), 2.0, 0.05, save_dt=0.1)
    p = tr["position"]
    scale = 1.0 + np.abs(p0).max()
    np.testing.assert_allclose(
        p.mean(axis=1), np.broadcast_to(p0.mean(0), (len(p), 2)), atol=1e-12 * scale
    )
    disagreement = ((p - p.mean(axis=1, keepdims=True)) ** 2).sum(axis=(1, 2))
    assert np.all(np.diff(disagreement) <= 1e-12 * scale**2)
    moved = simulate(loop, start(loop, p0 + shift), 2.0, 0.05, save_dt=0.1)["position"]
    np.testing.assert_allclose(moved - shift, p, atol=1e-11 * (scale + np.abs(shift).max()))


# ---------------------------------------------------------------------------------------------
# 2: batches equal single runs
# ---------------------------------------------------------------------------------------------

NOISE = {"own_position": 0.05, "relative_position": 0.02}
GRID = (2.0, 0.05)  # t1, dt shared by several tests (with save_dt=0.1: one compile)


def test_batch_equals_single_runs_with_noise():
    b, n = 100, 4
    loop = linear_loop(n, noise=NOISE)
    rng = np.random.default_rng(1)
    p0s = rng.normal(size=(b, n, 2))
    keys = jax.vmap(jax.random.PRNGKey)(jnp.asarray(rng.integers(0, 2**31, size=b)))
    states = ({"position": jnp.asarray(p0s)}, {})
    batch = simulate_batch(loop, states, *GRID, save_dt=0.1, keys=keys)
    assert batch["position"].shape == (b, 21, n, 2)
    runs = [simulate(loop, start(loop, p0s[r]), *GRID, save_dt=0.1, key=keys[r]) for r in range(b)]
    for name in ("position", "control"):
        single = np.stack([tr[name] for tr in runs])
        diff = np.abs(batch[name] - single).max()
        print("batch vs single", name, "max diff", diff)
        assert diff <= 1e-12
    # the noise is really there: a noise-free batch differs
    clean = simulate_batch(linear_loop(n), states, *GRID, save_dt=0.1, keys=keys)
    assert np.abs(clean["position"] - batch["position"]).max() > 1e-3
    np.testing.assert_allclose(batch["time"], np.linspace(0, 2, 21), atol=1e-14)


def test_batch_over_gains_equals_single_runs():
    b, n = 100, 4
    loop = linear_loop(n, noise=NOISE)
    rng = np.random.default_rng(2)
    gains = rng.uniform(0.1, 2.0, size=b)
    p0s = rng.normal(size=(b, n, 2))
    keys = jax.vmap(jax.random.PRNGKey)(jnp.arange(b) + 1000)
    batched = eqx.tree_at(lambda lp: lp.law.k, loop, jnp.asarray(gains))
    axes = jax.tree_util.tree_map(lambda _: None, batched)
    axes = eqx.tree_at(lambda lp: lp.law.k, axes, 0, is_leaf=lambda v: v is None)
    out = simulate_batch(
        batched, ({"position": jnp.asarray(p0s)}, {}), *GRID, save_dt=0.1, keys=keys, loop_axes=axes
    )
    single = np.stack(
        [
            simulate(
                eqx.tree_at(lambda lp: lp.law.k, loop, jnp.asarray(gains[r])),
                start(loop, p0s[r]),
                *GRID,
                save_dt=0.1,
                key=keys[r],
            )["position"]
            for r in range(b)
        ]
    )
    diff = np.abs(out["position"] - single).max()
    print("batched gains vs single max diff", diff)
    assert diff <= 1e-12
    # different gains do give different runs (the gain axis is not ignored)
    same_gain = simulate_batch(
        loop, ({"position": jnp.asarray(p0s)}, {}), *GRID, save_dt=0.1, keys=keys
    )
    assert np.abs(same_gain["position"] - out["position"]).max() > 1e-2


def test_batch_rejects_adaptive():
    loop = linear_loop()
    with pytest.raises(FormationError, match=r"^solver:.*fixed steps only"):
        simulate_batch(loop, ({"position": jnp.zeros((2, 4, 2))}, {}), 1.0, 0.1, solver=Adaptive())


def test_batch_blow_up_names_run():
    loop = ClosedLoop(SingleIntegrator(2), Sensor(2), ScaleOwn(2, [-1.0, 60.0]))
    p0s = np.zeros((3, 2, 2))
    p0s[2] = 1.0  # only run 2 has a non-zero unstable agent
    with pytest.raises(SimulationError, match="run 2 .*plant.position of agent 2") as info:
        states = ({"position": jnp.asarray(p0s)}, {"theta_hat": jnp.ones((3, 2, 1))})
        simulate_batch(loop, states, 20.0, 0.01, save_dt=1.0)
    assert info.value.variable == "plant.position"
    lo, hi = blow_up_window(RK4(), 60.0, 0.01)
    assert lo - 1e-9 <= info.value.time <= hi + 1e-9


# ---------------------------------------------------------------------------------------------
# 3: blow-ups stop with a SimulationError and nothing is written
# ---------------------------------------------------------------------------------------------

GROWTH = 50.0
FMAX = np.finfo(float).max


def blow_up_window(solver, g: float, dt: float) -> tuple[float, float]:
    """When p' = g p (p0 = 1) first turns non-finite under a fixed-step method.

    One step multiplies p by the method's amplification factor R = R(g dt). p itself overflows
    after log(FMAX) / log(R) steps; the step's intermediate sums (at most ~10 g p for RK4's
    weighted stage sum) may overflow up to log(10 g) / log(R) steps earlier.
    """
    z = g * dt
    amp = 1 + z if isinstance(solver, Euler) else 1 + z + z**2 / 2 + z**3 / 6 + z**4 / 24
    last = np.ceil(np.log(FMAX) / np.log(amp)) + 1
    first = np.floor(np.log(FMAX / (10 * g)) / np.log(amp))
    return dt * first, dt * last


def unstable_loop():
    return ClosedLoop(SingleIntegrator(3), Sensor(3), ScaleOwn(3, [-1.0, GROWTH, -1.0]))


@pytest.mark.parametrize("solver", [RK4(), Euler(), Adaptive()], ids=["rk4", "euler", "adaptive"])
def test_blow_up_raises_and_writes_nothing(solver, tmp_path):
    loop = unstable_loop()
    s0 = start(loop, np.ones((3, 2)))
    target = tmp_path / "results" / "run.nc"
    with pytest.raises(SimulationError) as info:
        save_dataset(
            simulate(loop, s0, 20.0, 0.01, save_dt=0.1, solver=solver).to_dataset(), target
        )
    err = info.value
    msg = str(err)
    print(solver.name, msg)
    assert "\n" not in msg
    assert "agent 2" in msg and "plant.position" in msg and f"t = {err.time:.6g}" in msg
    assert err.variable == "plant.position"
    if isinstance(solver, Adaptive):
        # the event locates where |p| = e^(GROWTH t) passes the divergence bound, by bisection
        # on the solver's dense output (its error, not the bracket's 1e-12, sets the gap)
        t_div = np.log(adaptive_module._DIVERGED) / GROWTH
        assert err.time == pytest.approx(t_div, rel=1e-8), (err.time, t_div)
    else:
        lo, hi = blow_up_window(solver, GROWTH, 0.01)
        print(solver.name, "blow-up window", lo, hi)
        assert lo - 1e-9 <= err.time <= hi + 1e-9, (err.time, lo, hi)
    assert list(tmp_path.iterdir()) == []


def test_blow_up_of_law_state_names_variable_and_agent():
    loop = ClosedLoop(SingleIntegrator(3), Sensor(3), ScaleOwn(3, -1.0, [0.0, -1.0, GROWTH]))
    with pytest.raises(SimulationError) as info:
        simulate(loop, start(loop, np.zeros((3, 2))), 20.0, 0.01, save_dt=0.1)
    assert info.value.variable == "law.theta_hat"
    assert "agent 3" in str(info.value)
    lo, hi = blow_up_window("rk4", GROWTH, 0.01)
    assert lo - 1e-9 <= info.value.time <= hi + 1e-9


def test_no_blow_up_for_stable_run():
    loop = ClosedLoop(SingleIntegrator(3), Sensor(3), ScaleOwn(3, [-1.0, -GROWTH, -1.0]))
    tr = simulate(loop, start(loop, np.ones((3, 2))), 20.0, 0.01, save_dt=0.1)
    np.testing.assert_allclose(tr["position"][-1, 0], np.exp(-20.0) * np.ones(2), rtol=1e-6)


# ---------------------------------------------------------------------------------------------
# 4: one trace per shape; no Python loop over steps or agents
# ---------------------------------------------------------------------------------------------

_COMPILES: list[str] = []
jax.monitoring.register_event_duration_secs_listener(
    lambda name, *a, **kw: (
        _COMPILES.append(name) if name.endswith("backend_compile_duration") else None
    )
)


def test_one_trace_and_compile_per_shape():
    traces = [0]

    class Counting(LinearLaw):
        def command(self, t, y, z):
            traces[0] += 1  # runs only while JAX traces
            return super().command(t, y, z)

    def loop_for(n, k):
        sensor = Sensor(n, ring_edges(n), distance=False)
        return ClosedLoop(SingleIntegrator(n), sensor, Counting(sensor, k, ROT))

    rng = np.random.default_rng(3)
    loop_a, loop_b = loop_for(5, 1.0), loop_for(5, 2.5)
    s_a, s_b = start(loop_a, rng.normal(size=(5, 2))), start(loop_b, rng.normal(size=(5, 2)))
    ra = simulate(loop_a, s_a, 1.0, 0.01, save_dt=0.1, solver=Euler())
    first = traces[0]
    assert first > 0
    compiles = len(_COMPILES)
    rb = simulate(loop_b, s_b, 1.0, 0.01, save_dt=0.1, solver=Euler())
    assert traces[0] == first, "a new gain or initial state re-traced the run"
    assert len(_COMPILES) == compiles, "a new gain or initial state recompiled the run"
    assert np.abs(ra["position"] - rb["position"]).max() > 1e-2  # really a different run
    exact_b = exact_linear(loop_b, np.asarray(s_b[0]["position"]), rb.time)
    np.testing.assert_allclose(
        rb["position"], exact_b, atol=2e-2
    )  # gain 2.5 was used (Euler error)
    assert (
        np.abs(rb["position"] - exact_linear(loop_a, np.asarray(s_b[0]["position"]), rb.time)).max()
        > 0.1
    )
    loop_c = loop_for(6, 1.0)
    simulate(loop_c, start(loop_c, rng.normal(size=(6, 2))), 1.0, 0.01, save_dt=0.1, solver=Euler())
    assert traces[0] > first, "a different N must trace again"


def equations(jaxpr) -> list:
    """Every equation of a jaxpr, those inside scans, jits and conds included."""
    out = []
    for eqn in jaxpr.eqns:
        out.append(eqn)
        for param in eqn.params.values():
            for sub in param if isinstance(param, (tuple, list)) else (param,):
                inner = getattr(sub, "jaxpr", sub)
                if hasattr(inner, "eqns"):
                    out += equations(inner)
    return out


def count_eqns(jaxpr) -> int:
    """Equations of a jaxpr, counting those inside scans, jits and conds."""
    return len(equations(jaxpr))


def scan_lengths(jaxpr) -> list[int]:
    return [e.params["length"] for e in equations(jaxpr) if e.primitive.name == "scan"]


def test_step_jaxpr_does_not_grow_with_agents():
    sizes = {}
    for n in (5, 50):
        loop = linear_loop(n, noise=NOISE)
        s0 = start(loop, np.zeros((n, 2)))
        for solver in (Euler(), RK4()):
            jaxpr = jax.make_jaxpr(
                lambda s, k, lp=loop, m=solver: fixed_step(lp, m, 0.0, s, k, 0.01)
            )(s0, jax.random.PRNGKey(0))
            sizes[n, solver.name] = count_eqns(jaxpr.jaxpr)
    print("fixed_step equations", sizes)
    assert sizes[5, "rk4"] == sizes[50, "rk4"]
    assert sizes[5, "euler"] == sizes[50, "euler"]
    assert sizes[5, "rk4"] > sizes[5, "euler"]  # the counter sees the four stages


def test_run_jaxpr_scans_over_steps():
    sizes = {}
    for n, n_save, per_save in ((5, 10, 10), (50, 10, 10), (5, 300, 7)):
        loop = linear_loop(n)
        s0 = start(loop, np.zeros((n, 2)))
        jaxpr = jax.make_jaxpr(
            lambda s, k, lp=loop, a=n_save, b=per_save: scan_module.scan_fixed(
                lp, s, k, 0.0, 0.01, a, b, RK4()
            )[0][0]  # the packed records (the layout beside them is static)
        )(s0, jax.random.PRNGKey(0))
        sizes[n, n_save, per_save] = count_eqns(jaxpr.jaxpr)
        assert sorted(scan_lengths(jaxpr.jaxpr)) == sorted([n_save, per_save])
    print("whole-run equations", sizes)
    assert len(set(sizes.values())) == 1


# ---------------------------------------------------------------------------------------------
# 5: noise
# ---------------------------------------------------------------------------------------------


def own_noise_loop(n, c, sigma):
    sensor = Sensor(n, (), relative_position=False, distance=False, noise={"own_position": sigma})
    return ClosedLoop(SingleIntegrator(n), sensor, ScaleOwn(n, c))


@pytest.mark.parametrize("solver", [RK4(), Euler()], ids=["rk4", "euler"])
def test_noise_held_within_a_step(solver):
    """u = y = p + n, n held over a step: RK4 gives p+ = p + (p + n)(h + h^2/2 + h^3/6 + h^4/24).

    The recorded control at t_k is p_k + n_k, so the recursion checks that the record and all
    four stages of step k see the same noise sample (a fresh draw per stage would break it).
    """
    dt = 0.01
    loop = own_noise_loop(50, 1.0, 0.3)
    tr = simulate(loop, start(loop, np.ones((50, 2))), 1.0, dt, save_dt=dt, solver=solver, seed=7)
    p, u = tr["position"], tr["control"]
    gain = dt + dt**2 / 2 + dt**3 / 6 + dt**4 / 24 if isinstance(solver, RK4) else dt
    np.testing.assert_allclose(p[1:], p[:-1] + gain * u[:-1], rtol=0, atol=1e-14)
    noise = u - p
    assert noise.std() > 0.2  # the noise is there
    # one fresh draw per step: consecutive samples are uncorrelated
    lag = np.corrcoef(noise[1:].ravel(), noise[:-1].ravel())[0, 1]
    assert abs(lag) < 0.05


def test_noise_statistics_and_seeds():
    sigma, n = 0.2, 50
    loop = own_noise_loop(n, -1.0, sigma)
    s0 = start(loop, np.zeros((n, 2)))
    a = simulate(loop, s0, 1.0, 0.01, save_dt=0.01, seed=11)
    again = simulate(loop, s0, 1.0, 0.01, save_dt=0.01, seed=11)
    other = simulate(loop, s0, 1.0, 0.01, save_dt=0.01, seed=12)
    np.testing.assert_array_equal(a["position"], again["position"])
    np.testing.assert_array_equal(a["control"], again["control"])
    assert np.abs(a["position"] - other["position"]).max() > 1e-3
    assert a.attrs["seed"] == 11 and other.attrs["seed"] == 12
    # u = -(p + n): the measured noise is -(u + p)
    noise = -(a["control"] + a["position"])
    measured = noise.std()
    print("noise std set", sigma, "measured", measured, "samples", noise.size)
    assert abs(measured - sigma) < 0.03 * sigma
    assert abs(noise.mean()) < 4 * sigma / np.sqrt(noise.size)
    # key= overrides seed
    keyed = simulate(loop, s0, 1.0, 0.01, save_dt=0.01, key=jax.random.PRNGKey(11))
    np.testing.assert_array_equal(keyed["position"], a["position"])


def test_rate_same_key_same_measurement():
    loop = linear_loop(noise=NOISE)
    s0 = start(loop, P0)
    k1, k2 = jax.random.PRNGKey(5), jax.random.PRNGKey(6)
    r1 = loop.rate(0.0, s0, k1)[0]["position"]
    np.testing.assert_array_equal(r1, loop.rate(0.0, s0, k1)[0]["position"])
    assert np.abs(r1 - loop.rate(0.0, s0, k2)[0]["position"]).max() > 1e-4


def test_initial_state_uses_noise_free_measurements():
    sensor = Sensor(4, ring_edges(4), noise={"own_position": 1.0, "relative_position": 1.0})
    loop = ClosedLoop(SingleIntegrator(4), sensor, FilteredLaw(sensor))
    _, z0 = loop.initial_state(loop.plant.initial_state(P0), key=jax.random.PRNGKey(3))
    np.testing.assert_array_equal(z0["zf"], P0)


# ---------------------------------------------------------------------------------------------
# 6: Law.step is the simulator's Euler step
# ---------------------------------------------------------------------------------------------


def test_law_step_equals_euler_step():
    n, dt, steps = 4, 0.05, 20
    sensor = Sensor(n, ring_edges(n), noise={"own_position": 0.1, "relative_position": 0.05})
    loop = ClosedLoop(SingleIntegrator(n), sensor, FilteredLaw(sensor))
    key = jax.random.PRNGKey(42)
    s0 = start(loop, P0)
    tr = simulate(loop, s0, steps * dt, dt, solver=Euler(), key=key)
    x, z = s0
    for k in range(steps):
        t = k * dt
        noise = jax.tree_util.tree_map(lambda a: a[0], loop.noise_of_steps(key, [k]))
        y = sensor.observe(t, x, noise)  # step k's documented noise sample
        u, z = loop.law.step(t, y, z, dt)
        np.testing.assert_allclose(u, tr["control"][k], rtol=0, atol=1e-14)
        x = {"position": x["position"] + dt * u}
        np.testing.assert_allclose(x["position"], tr["position"][k + 1], rtol=0, atol=1e-13)
        np.testing.assert_allclose(z["zf"], tr["zf"][k + 1], rtol=0, atol=1e-13)
    assert np.any(np.abs(tr["zf"]) == 0.8)  # the reset (clip) was active at some point


def test_fixed_step_applies_reset():
    sensor = Sensor(4, ring_edges(4))
    loop = ClosedLoop(SingleIntegrator(4), sensor, FilteredLaw(sensor))
    x, z = start(loop, P0 * 10)
    _, z1 = fixed_step(loop, RK4(), 0.0, (x, z), jax.random.PRNGKey(0), 0.01)
    assert float(jnp.abs(z1["zf"]).max()) == 0.8


# ---------------------------------------------------------------------------------------------
# 8: check_locality
# ---------------------------------------------------------------------------------------------


class PeekOwn(LinearLaw):
    """Non-local: agent i also reads agent i+2's own position row."""

    def command(self, t, y, z):
        return super().command(t, y, z) + 0.1 * jnp.roll(y.own_position, -2, axis=0)


class PeekEdge(LinearLaw):
    """Non-local: agent 1 uses the measurement of edge (2, 3), which agent 2 makes."""

    def command(self, t, y, z):
        return super().command(t, y, z).at[0].add(y.relative_position[1])  # edge 1 = (2, 3)


class DoubleConsensus(BareLaw):
    """Double integrators: u_i = -sum r_ij - b sum (v_i - v_j) - c v_i."""

    input = ACCELERATION

    src: tuple[int, ...] = eqx.field(static=True)
    offset: int = eqx.field(static=True, default=0)

    def __init__(self, sensor, offset=0):
        self.n_agents = sensor.n_agents
        self.src = tuple(int(i) for i in sensor.source)
        self.offset = offset

    def command(self, t, y, z):
        src = jnp.asarray(self.src, dtype=jnp.int32)
        own_v = jnp.roll(y.own_velocity, -self.offset, axis=0)  # offset != 0: non-local
        rel_v = own_v[src] - y.neighbour_velocity
        return (
            -jax.ops.segment_sum(y.relative_position, src, self.n_agents)
            - 0.5 * jax.ops.segment_sum(rel_v, src, self.n_agents)
            - 0.1 * own_v
        )


def test_check_locality_local_law():
    n = 5
    loop = linear_loop(n, noise=NOISE)  # noise must not matter
    rng = np.random.default_rng(4)
    report = check_locality(loop, start(loop, rng.normal(size=(n, 2))))
    assert report["max_violation"] == 0.0
    for i in range(1, n + 1):
        expected = sorted({i, i % n + 1, (i - 2) % n + 1})
        assert report["dependencies"][i] == expected


def test_check_locality_rejects_reading_another_row():
    n = 6
    sensor = Sensor(n, ring_edges(n), distance=False)
    loop = ClosedLoop(SingleIntegrator(n), sensor, PeekOwn(sensor, 1.0, ROT))
    message = r"agent 1's command reads own_position measured by agent 3 \(\|derivative\|"
    with pytest.raises(FormationError, match=message) as info:
        check_locality(loop, start(loop, np.random.default_rng(5).normal(size=(n, 2))))
    assert "\n" not in str(info.value)


def test_check_locality_rejects_foreign_edge():
    # agent 1 senses 2 only; edge (2, 3) couples it to agent 3
    sensor = Sensor(3, [(1, 2), (2, 3), (3, 1)], distance=False)
    loop = ClosedLoop(SingleIntegrator(3), sensor, PeekEdge(sensor, 1.0, np.zeros((2, 2))))
    message = (
        r"agent 1's command reads relative_position on sensing edge \(2, 3\) measured by agent 2"
    )
    with pytest.raises(FormationError, match=message):
        check_locality(loop, start(loop, P0[:3]))


def test_check_locality_double_integrator():
    n = 5
    sensor = Sensor(n, ring_edges(n), own_velocity=True, neighbour_velocity=True, distance=False)
    rng = np.random.default_rng(6)
    local = ClosedLoop(DoubleIntegrator(n), sensor, DoubleConsensus(sensor))
    s0 = start(local, rng.normal(size=(n, 2)), rng.normal(size=(n, 2)))
    report = check_locality(local, s0)
    assert report["dependencies"][1] == [1, 2, 5]
    # velocity-only dependence on a non-neighbour is caught (positions stay local here)
    peek = ClosedLoop(DoubleIntegrator(n), sensor, DoubleConsensus(sensor, offset=2))
    with pytest.raises(
        FormationError, match=r"agent 1's command reads own_velocity measured by agent 3"
    ):
        check_locality(peek, s0)
    # without the edge (1, 2), agent 1 depends on neither p_2 nor v_2
    sparse = Sensor(
        n,
        [(i, j) for i, j in ring_edges(n) if (i, j) != (1, 2)],
        own_velocity=True,
        neighbour_velocity=True,
        distance=False,
    )
    ok = ClosedLoop(DoubleIntegrator(n), sparse, DoubleConsensus(sparse))
    assert check_locality(ok, s0)["dependencies"][1] == [1, 5]


# ---------------------------------------------------------------------------------------------
# 9: the result contract and NetCDF
# ---------------------------------------------------------------------------------------------

EDGES3 = ((1, 2), (2, 3), (1, 3))
D_STAR = np.array([1.0, 1.2, 1.5])


def reference(t):
    return jnp.stack([jnp.array([jnp.cos(t), jnp.sin(t)]) + i for i in range(3)])


def reference_np(t):
    return np.stack([np.array([np.cos(t), np.sin(t)]) + i for i in range(3)])


def double_loop(tracked=(1, 3)):
    sensor = Sensor(3, ring_edges(3), own_velocity=True, neighbour_velocity=True)
    return ClosedLoop(
        DoubleIntegrator(3),
        sensor,
        DoubleConsensus(sensor),
        constraint_edges=EDGES3,
        desired_distance=jnp.asarray(D_STAR),
        reference=reference,
        tracked_agents=tracked,
    )


@pytest.fixture(scope="module")
def double_run():
    loop = double_loop()
    v0 = np.array([[0.5, 0.0], [0.0, -0.3], [0.1, 0.1]])
    tr = simulate(
        loop, start(loop, P0[:3], v0), 1.0, 0.01, save_dt=0.1, seed=3, attrs={"scenario": "x = 1"}
    )
    return loop, tr


def test_dataset_contract(double_run):
    _, tr = double_run
    ds = tr.to_dataset()
    assert ds["position"].dims == ("time", "agent", "axis")
    assert ds["velocity"].dims == ("time", "agent", "axis")
    assert ds["control"].dims == ("time", "agent", "axis")
    assert ds["distance_error"].dims == ("time", "edge")
    assert ds["tracking_error"].dims == ("time", "tracked_agent")
    assert ds["agent"].values.tolist() == [1, 2, 3]
    assert ds["axis"].values.tolist() == ["x", "y"]
    assert ds["edge"].values.tolist() == ["1-2", "2-3", "1-3"]
    assert ds["tracked_agent"].values.tolist() == [1, 3]
    np.testing.assert_allclose(ds["time"].values, np.linspace(0, 1, 11), atol=1e-14)
    p = ds["position"].values
    for e, (i, j) in enumerate(EDGES3):
        expected = np.linalg.norm(p[:, i - 1] - p[:, j - 1], axis=-1) - D_STAR[e]
        np.testing.assert_allclose(
            ds["distance_error"].sel(edge=f"{i}-{j}").values, expected, atol=1e-13
        )
    ref = np.stack([reference_np(t) for t in ds["time"].values])
    for a in (1, 3):
        expected = np.linalg.norm(p[:, a - 1] - ref[:, a - 1], axis=-1)
        np.testing.assert_allclose(
            ds["tracking_error"].sel(tracked_agent=a).values, expected, atol=1e-13
        )
    # control is the law evaluated on the recorded state (numpy Laplacian form)
    v = ds["velocity"].values
    lap = laplacian(3, ring_edges(3))
    expected_u = (
        -np.einsum("ij,tjd->tid", lap, p) - 0.5 * np.einsum("ij,tjd->tid", lap, v) - 0.1 * v
    )
    np.testing.assert_allclose(ds["control"].values, expected_u, atol=1e-13)
    assert ds.attrs["formationkit_version"] == formationkit.__version__
    assert ds.attrs["integrator"] == "rk4"
    assert ds.attrs["dt"] == 0.01
    assert ds.attrs["seed"] == 3
    assert ds.attrs["scenario"] == "x = 1"


def test_single_integrator_dataset_3d_has_no_velocity():
    sensor = Sensor(3, ring_edges(3), distance=False)
    loop = ClosedLoop(SingleIntegrator(3, dim=3), sensor, LinearLaw(sensor, 1.0, np.zeros((3, 3))))
    p0 = np.random.default_rng(7).normal(size=(3, 3))
    ds = simulate(loop, start(loop, p0), 0.5, 0.05, save_dt=0.1).to_dataset()
    assert ds["axis"].values.tolist() == ["x", "y", "z"]
    assert "velocity" not in ds and "distance_error" not in ds and "tracking_error" not in ds
    assert ds["position"].shape == (6, 3, 3)


def test_tracking_defaults_to_all_agents():
    loop = double_loop(tracked=())
    x0 = loop.plant.initial_state(P0[:3])
    rec = loop.record(0.3, (x0, {}), jax.random.PRNGKey(0))
    np.testing.assert_allclose(
        rec["tracking_error"], np.linalg.norm(P0[:3] - reference_np(0.3), axis=-1), atol=1e-14
    )
    coords = Trajectory.from_records(
        loop, np.zeros(1), jax.tree_util.tree_map(lambda a: a[None], rec), {}
    ).coords
    assert coords["tracked_agent"] == [1, 2, 3]


def test_closed_loop_validation():
    sensor = Sensor(3, ring_edges(3))
    with pytest.raises(FormationError, match="n_agents"):
        ClosedLoop(SingleIntegrator(4), sensor, LinearLaw(sensor))
    with pytest.raises(FormationError, match="desired_distance"):
        ClosedLoop(SingleIntegrator(3), sensor, LinearLaw(sensor), constraint_edges=EDGES3)
    with pytest.raises(FormationError, match="desired_distance"):
        ClosedLoop(
            SingleIntegrator(3),
            sensor,
            LinearLaw(sensor),
            constraint_edges=EDGES3,
            desired_distance=jnp.ones(2),
        )
    with pytest.raises(FormationError, match="tracked_agents"):
        ClosedLoop(
            SingleIntegrator(3), sensor, LinearLaw(sensor), reference=reference, tracked_agents=(4,)
        )


def test_netcdf_round_trip(double_run, tmp_path):
    _, tr = double_run
    ds = tr.to_dataset()
    path = save_dataset(ds, tmp_path / "deep" / "run.nc")
    assert path.exists()
    assert sorted(p.name for p in path.parent.iterdir()) == ["run.nc"]  # no temp file left
    back = load_dataset(path)
    assert set(back.data_vars) == set(ds.data_vars)
    for name in ds.data_vars:
        assert back[name].dims == ds[name].dims
        np.testing.assert_array_equal(back[name].values, ds[name].values)
    for name in ds.coords:
        assert back[name].values.tolist() == ds[name].values.tolist()
    assert back.attrs == ds.attrs


class _Interrupted(BaseException):
    pass


@pytest.mark.parametrize("exc", [OSError("disk full"), _Interrupted()])
@pytest.mark.parametrize("existing", [False, True])
def test_save_is_atomic(double_run, tmp_path, monkeypatch, exc, existing):
    _, tr = double_run
    ds = tr.to_dataset()
    target = tmp_path / "run.nc"
    if existing:
        target.write_bytes(b"OLD RESULT")
    calls = []

    def torn_write(self, path, *args, **kwargs):
        calls.append(path)
        with open(path, "wb") as fh:
            fh.write(b"half a file")
        raise exc

    monkeypatch.setattr(xr.Dataset, "to_netcdf", torn_write)
    with pytest.raises(type(exc)):
        save_dataset(ds, target)
    assert calls and str(calls[0]) != str(target)  # it wrote to a temporary name
    assert sorted(p.name for p in tmp_path.iterdir()) == (["run.nc"] if existing else [])
    if existing:
        assert target.read_bytes() == b"OLD RESULT"


# ---------------------------------------------------------------------------------------------
# 12: argument validation
# ---------------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"solver": "midpoint"}, "solver"),
        ({"dt": 0.0}, "dt"),
        ({"dt": -0.1}, "dt"),
        ({"dt": float("nan")}, "dt"),
        ({"save_dt": 0.15}, "save_dt"),
        ({"save_dt": 0.0}, "save_dt"),
        ({"save_dt": float("nan")}, "save_dt"),
        ({"save_dt": float("inf")}, "save_dt"),
        ({"t1": 0.0}, "t1"),
        ({"t1": -1.0}, "t1"),
        ({"t1": 1.05, "save_dt": 0.1}, "t1"),
        ({"t1": float("inf")}, "t1"),
    ],
)
def test_simulate_argument_validation(kwargs, field):
    loop = linear_loop()
    args = {"t1": 1.0, "dt": 0.1, **kwargs}
    t1, dt = args.pop("t1"), args.pop("dt")
    with pytest.raises(FormationError, match=rf"^{field}:") as info:
        simulate(loop, start(loop, P0), t1, dt, **args)
    assert "\n" not in str(info.value)


def test_simulate_batch_argument_validation():
    loop = linear_loop()
    states = ({"position": jnp.zeros((2, 4, 2))}, {})
    with pytest.raises(FormationError, match=r"^dt:"):
        simulate_batch(loop, states, 1.0, 0.0)
    with pytest.raises(FormationError, match=r"^save_dt:"):
        simulate_batch(loop, states, 1.0, 0.1, save_dt=0.25)


def test_adaptive_refuses_a_law_with_resets():
    sensor = Sensor(3, ring_edges(3))
    loop = ClosedLoop(SingleIntegrator(3), sensor, FilteredLaw(sensor))
    state0 = loop.initial_state({"position": jnp.ones((3, 2))})
    with pytest.raises(FormationError, match="^method: .*jumps after each step.*adaptive solver"):
        simulate(loop, state0, 1.0, 0.1, solver=Adaptive())


def test_unicycle_result_labels_inputs_and_heading():
    from formationkit.dynamics import Unicycle

    class Circle(BareLaw):
        input = UNICYCLE

        def __init__(self, n):
            self.n_agents = n

        def command(self, t, y, z):
            return jnp.tile(jnp.array([1.0, 0.5]), (self.n_agents, 1))

    circle = Circle(2)
    plant = Unicycle(2)
    loop = ClosedLoop(plant, Sensor(2, [(1, 2)]), circle)
    ds = simulate(
        loop, loop.initial_state(plant.initial_state(jnp.zeros((2, 2)))), 1.0, 0.1
    ).to_dataset()
    assert ds["control"].dims == ("time", "agent", "input")
    assert list(ds["input"].values) == ["v", "omega"]
    assert ds["heading"].dims == ("time", "agent")
    np.testing.assert_allclose(ds["heading"].values[-1], [0.5, 0.5], atol=1e-12)


def test_check_locality_refuses_a_non_finite_jacobian():
    class NormAtZero(BareLaw):
        def __init__(self, n):
            self.n_agents = n

        def command(self, t, y, z):
            # agent 1 reads agent 2's own position through a norm that is 0 at p = 0:
            # the Jacobian is NaN there, which must not pass as "no dependence"
            far = jnp.linalg.norm(y.own_position[1])
            return jnp.zeros_like(y.own_position).at[0, 0].set(far)

    sensor = Sensor(3, [(1, 3)])
    loop = ClosedLoop(SingleIntegrator(3), sensor, NormAtZero(3))
    with pytest.raises(FormationError, match="non-finite derivative"):
        check_locality(loop, loop.initial_state({"position": jnp.zeros((3, 2))}))


def test_check_locality_sees_through_the_law_state():
    class GossipFilter(BareLaw):
        """u_i = -z_i, but z_1' reads agent 3's own position: non-local only through the state."""

        def __init__(self, n):
            self.n_agents = n

        def init(self, y0):
            return {"zf": jnp.zeros_like(y0.own_position)}

        def command(self, t, y, z):
            return -z["zf"]

        def rate(self, t, y, z):
            leak = jnp.zeros_like(z["zf"]).at[0].set(y.own_position[2])
            return {"zf": y.own_position - z["zf"] + leak}

    sensor = Sensor(3, [(1, 2), (2, 1)])
    loop = ClosedLoop(SingleIntegrator(3), sensor, GossipFilter(3))
    state = loop.initial_state({"position": jnp.ones((3, 2))})
    with pytest.raises(
        FormationError, match="agent 1's internal state reads own_position measured by agent 3"
    ):
        check_locality(loop, state)


def test_check_locality_sees_a_dependence_through_another_agents_state():
    """Reading only its own rows, agent 1 still may not use agent 3's internal state."""

    class BorrowsState(BareLaw):
        """z_i' = -z_i + p_i (own rows only); u_1 = -z_3: agent 3's state, never sensed."""

        def __init__(self, n):
            self.n_agents = n

        def init(self, y0):
            return {"zf": jnp.zeros_like(y0.own_position)}

        def command(self, t, y, z):
            return (-z["zf"]).at[0].set(-z["zf"][2])

        def rate(self, t, y, z):
            return {"zf": -z["zf"] + y.own_position}

    sensor = Sensor(3, [(1, 2), (2, 3), (3, 1)], distance=False)
    loop = ClosedLoop(SingleIntegrator(3), sensor, BorrowsState(3))
    state = loop.initial_state({"position": jnp.ones((3, 2))})
    state = (state[0], {"zf": jnp.arange(6.0).reshape(3, 2)})
    with pytest.raises(FormationError, match="agent 1's command depends on agent 3"):
        check_locality(loop, state)
