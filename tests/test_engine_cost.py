"""What a step pays for: noise only where it is drawn, measurements only where they are read.

docs/architecture.md, "What a run costs": the sensor computes, and draws noise for, only the
rows a law declares in ``Law.reads``; a noise-free loop's compiled step holds no random
generator; the finiteness check runs at record times, and a blow-up is still named at its exact
step. Every expected value here comes from an independent computation (NumPy on the positions,
a Python loop of single steps), never from the code under test.
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import formationkit  # noqa: F401  (float64)
from formationkit.dynamics import SingleIntegrator
from formationkit.errors import FormationError, SimulationError
from formationkit.sensing import Sensor
from formationkit.sim import ClosedLoop, check_locality, fixed_step, simulate
from formationkit.sim import scan as scan_module
from formationkit.sim.solvers import RK4, Euler
from formationkit.variables import Variable
from tests.laws import BareLaw
from tests.test_sim import equations

RANDOM_PRIMITIVES = ("random_bits", "threefry2x32", "random_fold_in", "random_seed", "erf_inv")


def primitives(jaxpr) -> list[str]:
    """Names of every primitive of a jaxpr, nested ones included."""
    return [eqn.primitive.name for eqn in equations(jaxpr)]


def chain_edges(n: int) -> list[tuple[int, int]]:
    """Both directions of (i, i-1): agent i senses i-1 and i+1."""
    fwd = [(i, i - 1) for i in range(2, n + 1)]
    return sorted(fwd + [(j, i) for i, j in fwd])


class ChainLaw(BareLaw):
    """u_1 = -p_1; u_i = (p_{i-1} - p_i) read on edge (i, i-1) only: a partial reader."""

    edge_of: tuple[int, ...] = eqx.field(static=True)

    def __init__(self, sensor: Sensor):
        self.n_agents = sensor.n_agents
        self.edge_of = tuple(sensor.edge_index(i, i - 1) for i in range(2, self.n_agents + 1))

    def reads(self):
        return {"own_position": [0], "relative_position": list(self.edge_of)}

    def command(self, t, y, z):
        leader = -y.take("own_position", 0)
        followers = -y.take("relative_position", np.asarray(self.edge_of))
        return jnp.concatenate([leader[None], followers])


class FullChainLaw(ChainLaw):
    """The same law reading every row of every kind (the default of ``Law.reads``)."""

    def reads(self):
        return None


def chain_loop(n, law_type=ChainLaw, noise=None):
    sensor = Sensor(n, chain_edges(n), noise=noise)
    return ClosedLoop(SingleIntegrator(n), sensor, law_type(sensor))


def start(loop, p0):
    return loop.initial_state(loop.plant.initial_state(jnp.asarray(p0, dtype=float)))


# ---------------------------------------------------------------------------------------------
# noise: nothing drawn when noise-free, one draw per step, only on the rows read
# ---------------------------------------------------------------------------------------------


@pytest.mark.parametrize("zero_noise", [None, {"own_position": 0.0, "relative_position": 0.0}])
def test_noise_free_run_holds_no_random_generator(zero_noise):
    loop = chain_loop(6, noise=zero_noise)
    s0 = start(loop, np.arange(12.0).reshape(6, 2))
    assert not loop.sensor.noisy
    jaxpr = jax.make_jaxpr(
        lambda s: scan_module.scan_fixed(loop, s, None, 0.0, 0.01, 5, 4, RK4())[0][0]
    )(s0)
    found = [p for p in primitives(jaxpr.jaxpr) if p in RANDOM_PRIMITIVES]
    assert found == [], found


def test_noisy_run_draws_once_per_step_for_the_rows_read():
    n, dim = 6, 2
    loop = chain_loop(n, noise={"own_position": 0.1, "relative_position": 0.2})
    s0 = start(loop, np.zeros((n, dim)))
    key = jax.random.PRNGKey(0)

    def one_step(s):
        return fixed_step(loop, RK4(), 0.0, s, key, 0.01)

    jaxpr = jax.make_jaxpr(one_step)(s0)
    hashes = [e for e in equations(jaxpr.jaxpr) if e.primitive.name == "threefry2x32"]
    # one draw for the four stages and the reset; the leader's own position and the N - 1
    # relative positions the law reads, not the 2 (N - 1) edges nor the N own positions:
    # two samples a hashed counter
    assert len(hashes) == 1
    counters = int(np.prod(hashes[0].invars[2].aval.shape))
    assert counters == (dim * (1 + (n - 1)) + 1) // 2
    assert loop.sensor.noise_shapes(dim, loop.plan()) == {
        "own_position": (1, dim),
        "relative_position": (n - 1, dim),
    }
    full = chain_loop(n, FullChainLaw, noise={"own_position": 0.1, "relative_position": 0.2})
    assert full.sensor.noise_shapes(dim, full.plan()) == {
        "own_position": (n, dim),
        "relative_position": (2 * (n - 1), dim),
    }


def test_partial_reads_see_the_same_noise_statistics():
    """Noise on the rows read has the set deviation, independent across rows and steps."""
    n, sigma, steps = 5, 0.3, 4000
    loop = chain_loop(n, noise={"relative_position": sigma})
    s0 = start(loop, np.zeros((n, 2)))
    run = simulate(loop, s0, steps * 0.01, 0.01, solver=Euler(), seed=3)
    # positions stay at 0 up to the noise: u_i = -(r_i,i-1 + n) with r built from the state;
    # the command minus the noise-free command is minus the noise sample
    p = run["position"][:-1]
    clean = -(p[:, 1:] - p[:, :-1])
    noise = -(run["control"][:-1, 1:] - clean)
    print("measured noise std", noise.std(), "set", sigma)
    assert abs(noise.std() - sigma) < 0.03 * sigma
    lag = np.corrcoef(noise[1:].ravel(), noise[:-1].ravel())[0, 1]
    across = np.corrcoef(noise[:, 0].ravel(), noise[:, 1].ravel())[0, 1]
    assert abs(lag) < 0.05 and abs(across) < 0.05


def test_partial_and_full_reads_give_the_same_run():
    n = 7
    rng = np.random.default_rng(0)
    p0 = rng.normal(size=(n, 2))
    partial = chain_loop(n)
    full = chain_loop(n, FullChainLaw)
    a = simulate(partial, start(partial, p0), 3.0, 0.01, save_dt=0.1)
    b = simulate(full, start(full, p0), 3.0, 0.01, save_dt=0.1)
    np.testing.assert_array_equal(a["position"], b["position"])
    np.testing.assert_array_equal(a["control"], b["control"])
    # and the law really is the chain law: the closed form of u for the recorded positions
    p = a["position"]
    expected = np.concatenate([-p[:, :1], p[:, :-1] - p[:, 1:]], axis=1)
    np.testing.assert_allclose(a["control"], expected, rtol=0, atol=1e-12)


# ---------------------------------------------------------------------------------------------
# the sensor measures exactly the rows declared; take maps them back to the sensor's layout
# ---------------------------------------------------------------------------------------------


@st.composite
def plans(draw):
    n = draw(st.integers(2, 6))
    pairs = [(i, j) for i in range(1, n + 1) for j in range(1, n + 1) if i != j]
    edges = draw(st.lists(st.sampled_from(pairs), min_size=1, max_size=8, unique=True))
    e = len(edges)
    reads = {}
    for kind, rows in (
        ("own_position", n),
        ("own_velocity", n),
        ("relative_position", e),
        ("distance", e),
        ("neighbour_velocity", e),
    ):
        choice = draw(st.sampled_from(["absent", "all", "some"]))
        if choice == "all":
            reads[kind] = None
        elif choice == "some":
            reads[kind] = draw(st.lists(st.integers(0, rows - 1), min_size=1, max_size=rows))
    seed = draw(st.integers(0, 2**16))
    return n, edges, reads, seed


@settings(max_examples=40, deadline=None)
@given(plans())
def test_take_on_a_partial_plan_equals_the_full_measurement(setup):
    n, edges, reads, seed = setup
    rng = np.random.default_rng(seed)
    x = {
        "position": jnp.asarray(rng.normal(size=(n, 3))),
        "velocity": jnp.asarray(rng.normal(size=(n, 3))),
    }
    sensor = Sensor(
        n, edges, own_velocity=True, neighbour_velocity=True, own_position=True, distance=True
    )
    plan = sensor.plan(reads)
    y = sensor.observe(0.0, x, plan=plan)
    p, v = np.asarray(x["position"]), np.asarray(x["velocity"])
    src = np.array([i - 1 for i, _ in edges])
    dst = np.array([j - 1 for _, j in edges])
    truth = {
        "own_position": p,
        "own_velocity": v,
        "relative_position": p[src] - p[dst],
        "distance": np.linalg.norm(p[src] - p[dst], axis=-1),
        "neighbour_velocity": v[dst],
    }
    measured = dict(plan)
    assert set(measured) == set(reads)
    for kind, rows in reads.items():
        every = np.arange(truth[kind].shape[0])
        idx = every if rows is None else np.asarray(rows)
        np.testing.assert_allclose(y.take(kind, idx), truth[kind][idx], rtol=1e-14, atol=1e-14)
        kept = every if measured[kind] is None else np.asarray(measured[kind])
        np.testing.assert_array_equal(kept, np.unique(idx))
        # only the declared rows were computed
        assert y.values[kind].shape[0] == kept.size
    for kind in set(truth) - set(reads):
        assert getattr(y, kind) is None


def test_take_refuses_undeclared_rows_and_the_whole_array():
    sensor = Sensor(4, chain_edges(4))
    plan = sensor.plan({"relative_position": [1, 3]})
    y = sensor.observe(0.0, {"position": jnp.zeros((4, 2))}, plan=plan)
    with pytest.raises(FormationError, match="row 2 of relative_position is read but not declared"):
        y.take("relative_position", [1, 2])
    with pytest.raises(FormationError, match=r"measurements.relative_position: only the rows"):
        _ = y.relative_position
    with pytest.raises(FormationError, match="'own_position' is not measured"):
        y.take("own_position", 0)
    with pytest.raises(FormationError, match="reads.distance: the sensor does not measure"):
        Sensor(4, chain_edges(4), distance=False).plan({"distance": None})
    with pytest.raises(FormationError, match=r"reads.relative_position: row 9 is not one of 0..5"):
        sensor.plan({"relative_position": [9]})
    with pytest.raises(FormationError, match="reads.heading: unknown measurement 'heading'"):
        sensor.plan({"heading": None})
    # a plan whose rows cover a kind entirely is the whole array again
    assert sensor.plan({"own_position": [3, 2, 1, 0]}) == (("own_position", None),)


def test_take_rows_must_be_static():
    sensor = Sensor(3, chain_edges(3))
    y = sensor.observe(0.0, {"position": jnp.ones((3, 2))})
    with pytest.raises(FormationError, match="rows must be static"):
        jax.jit(lambda k: y.take("relative_position", k))(jnp.array([0]))


class PeeksUndeclared(ChainLaw):
    """Declares edge (i, i-1) but agent 2 also reads edge (2, 3)."""

    def command(self, t, y, z):
        u = super().command(t, y, z)
        return u.at[1].add(y.take("relative_position", 2))  # edge (2, 3) of chain_edges(4)


def test_an_undeclared_read_fails_at_trace_time_with_its_row():
    loop = chain_loop(4, PeeksUndeclared)
    s0 = start(loop, np.zeros((4, 2)))
    assert loop.sensor.edges[2] == (2, 3)
    with pytest.raises(FormationError, match="row 2 of relative_position is read but not declared"):
        simulate(loop, s0, 0.1, 0.01)
    with pytest.raises(FormationError, match="not declared"):
        check_locality(loop, s0)


# ---------------------------------------------------------------------------------------------
# finiteness at record times; the blow-up is still named at its exact step
# ---------------------------------------------------------------------------------------------


class Grows(BareLaw):
    """u_i = c_i p_i; a law state z_i' = g_i z_i."""

    c: jax.Array
    g: jax.Array

    def __init__(self, n, c, g):
        self.n_agents = n
        self.c = jnp.asarray(c, dtype=float)
        self.g = jnp.asarray(g, dtype=float)

    def reads(self):
        return {"own_position": None}

    def init(self, y0):
        return {"theta_hat": jnp.ones((self.n_agents, 2))}

    def command(self, t, y, z):
        return self.c[:, None] * y.own_position

    def rate(self, t, y, z):
        return {"theta_hat": self.g[:, None] * z["theta_hat"]}


def first_bad_step_by_hand(loop, s0, dt, solver, max_steps):
    """Step ``fixed_step`` in Python, checking every leaf of every agent after every step."""
    state = s0
    key = jax.random.PRNGKey(0)
    names = ["plant.position", "law.theta_hat"]
    for k in range(max_steps):
        state = fixed_step(loop, solver, k * dt, state, key, dt)  # noise-free: key unused
        leaves = [state[0]["position"], state[1]["theta_hat"]]
        for name, leaf in zip(names, leaves, strict=True):
            bad = ~np.all(np.isfinite(np.asarray(leaf)), axis=1)
            if bad.any():
                return (k + 1) * dt, name, int(np.argmax(bad)) + 1
    return None


@pytest.mark.parametrize(
    ("c", "g", "solver"),
    [
        ([-1.0, -1.0, 80.0], [0.0, 0.0, 0.0], RK4()),  # agent 3's position
        ([-1.0, -1.0, -1.0], [0.0, 120.0, 0.0], Euler()),  # agent 2's law state
    ],
    ids=["rk4", "euler"],
)
def test_blow_up_named_at_the_step_a_per_step_check_finds(c, g, solver):
    n, dt = 3, 0.01
    loop = ClosedLoop(SingleIntegrator(n), Sensor(n), Grows(n, c, g))
    s0 = start(loop, np.ones((n, 2)))
    expected = first_bad_step_by_hand(loop, s0, dt, solver, 2000)
    assert expected is not None
    with pytest.raises(SimulationError) as info:
        # records every 2 s: the blow-up falls far inside a record interval
        simulate(loop, s0, 20.0, dt, save_dt=2.0, solver=solver)
    t_bad, name, agent = expected
    print("blow-up", expected, "->", info.value)
    assert info.value.time == pytest.approx(t_bad, abs=1e-9)
    assert info.value.variable == name
    assert f"{name} of agent {agent} is not finite" in str(info.value)


# ---------------------------------------------------------------------------------------------
# records are packed into one row per record time; names, shapes and dtypes come back
# ---------------------------------------------------------------------------------------------


class RecordsKinds(ChainLaw):
    variables = {
        "count": Variable(("agent",), "1", "a count"),
        "flag": Variable(("agent",), "1", "a flag"),
        "pair": Variable(("agent", "axis"), "s", "t and -t"),
    }

    def record(self, t, y, z):
        n = self.n_agents
        return {
            "count": jnp.arange(n, dtype=jnp.int32) + jnp.int32(7),
            "flag": jnp.arange(n) % 2 == 0,
            "pair": jnp.stack([jnp.full(n, t), -jnp.full(n, t)], axis=-1),
        }


def test_packed_records_keep_names_shapes_and_dtypes():
    n = 4
    loop = chain_loop(n, RecordsKinds)
    run = simulate(loop, start(loop, np.ones((n, 2))), 1.0, 0.01, save_dt=0.25)
    times = np.array([0.0, 0.25, 0.5, 0.75, 1.0])
    np.testing.assert_allclose(run.time, times, atol=1e-12)
    assert run["count"].dtype == np.int32 and run["flag"].dtype == np.bool_
    np.testing.assert_array_equal(run["count"], np.tile(np.arange(n) + 7, (5, 1)))
    np.testing.assert_array_equal(run["flag"], np.tile(np.arange(n) % 2 == 0, (5, 1)))
    np.testing.assert_allclose(run["pair"][:, 0, 0], times, atol=1e-12)
    np.testing.assert_allclose(run["pair"][:, 2, 1], -times, atol=1e-12)
    # position is the exact solution of p' = -p (leader) sampled at the record times, RK4-accurate
    np.testing.assert_allclose(run["position"][:, 0, 0], np.exp(-times), rtol=1e-9)
    ds = run.to_dataset()
    assert ds["count"].dims == ("time", "agent")


# ---------------------------------------------------------------------------------------------
# step k's noise is a function of the key and k alone: every way of drawing it agrees
# ---------------------------------------------------------------------------------------------


def test_every_draw_mode_and_record_interval_gives_the_same_noisy_run(monkeypatch):
    n = 6
    loop = chain_loop(n, noise={"own_position": 0.1, "relative_position": 0.2})
    s0 = start(loop, np.random.default_rng(1).normal(size=(n, 2)))
    runs = {}
    for mode, limits in (
        ("run", {}),
        ("block", {"RUN_DRAW_LIMIT": 0}),
        ("block of one interval", {"RUN_DRAW_LIMIT": 0, "BLOCK_STEPS": 1}),
        ("step", {"RUN_DRAW_LIMIT": 0, "BLOCK_DRAW_LIMIT": 0}),
    ):
        with monkeypatch.context() as m:
            for name, value in limits.items():
                m.setattr(scan_module, name, value)
            kind, per = scan_module.noise_draws(loop, 30, 10, whole_run=True)
            assert kind == mode.split()[0]
            runs[mode] = simulate(loop, s0, 3.0, 0.01, save_dt=0.1, seed=4)
    for run in runs.values():
        np.testing.assert_allclose(run["position"], runs["run"]["position"], rtol=0, atol=1e-13)
        np.testing.assert_allclose(run["control"], runs["run"]["control"], rtol=0, atol=1e-13)
    # recording more often changes nothing at the common record times
    fine = simulate(loop, s0, 3.0, 0.01, save_dt=0.02, seed=4)
    np.testing.assert_allclose(fine["position"][::5], runs["run"]["position"], rtol=0, atol=1e-13)
    # and a batch of the same run with the same seed agrees too
    from formationkit.sim import simulate_batch

    states = jax.tree_util.tree_map(lambda a: jnp.stack([a, a]), s0)
    keys = jnp.stack([jax.random.PRNGKey(4), jax.random.PRNGKey(5)])
    batch = simulate_batch(loop, states, 3.0, 0.01, save_dt=0.1, keys=keys)
    np.testing.assert_allclose(batch["position"][0], runs["run"]["position"], rtol=0, atol=1e-13)
    assert np.abs(batch["position"][1] - batch["position"][0]).max() > 1e-3


def test_standard_normals_are_standard_normal_and_independent():
    from scipy import stats

    from formationkit.noise import standard_normals

    key = jax.random.PRNGKey(7)
    z = np.asarray(standard_normals(key, jnp.arange(20000), 7), dtype=float)
    assert z.shape == (20000, 7)
    ks = stats.kstest(z.ravel(), "norm")
    print("KS p-value", ks.pvalue, "mean", z.mean(), "std", z.std())
    assert ks.pvalue > 1e-3
    corr = np.corrcoef(np.concatenate([z[1:], z[:-1]], axis=1).T)
    off = corr[~np.eye(14, dtype=bool)]
    assert np.abs(off).max() < 0.05  # across entries of a step and across steps
    other = np.asarray(standard_normals(jax.random.PRNGKey(8), jnp.arange(20000), 7))
    assert abs(np.corrcoef(z.ravel(), other.ravel())[0, 1]) < 0.02  # keys give other streams
    # one step at a time gives the same samples as many at once
    np.testing.assert_array_equal(
        np.asarray(standard_normals(key, jnp.array([123]), 7))[0], z[123].astype(np.float32)
    )
