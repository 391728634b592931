"""Combined formation shape and flocking control, thesis section 3.3.2, eqs. (3.3)-(3.5).

Choices the thesis leaves open (recorded here and in the reply): the leader of
the three-agent example (Fig. 3.4) moves at v_1 = [1, 0.5] from the origin; the
shape is the equilateral triangle of side 1 with the followers behind the
leader; the followers start at rest, displaced from the shape by
[0.2, -0.1] and [-0.15, 0.25]. The ten-agent runs use henneberg_mpf(10,
seed=3) (and seed 11) at its own scale (edges 0.3-2.5), displaced by
0.1 * N(0, 1) per coordinate (numpy seed 0), at rest.
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import networkx as nx
import numpy as np
import pydantic
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.integrate import cumulative_simpson, solve_ivp
from scipy.linalg import orthogonal_procrustes

import formationkit  # noqa: F401  (float64)
from formationkit.control import cfsfc
from formationkit.control.cfsfc import CFSFCLaw, cfsfc_potential
from formationkit.control.problems import FormationProblem
from formationkit.control.setup import FormationSpec, InitialState, LeaderMotion
from formationkit.dynamics import DoubleIntegrator
from formationkit.errors import FormationError
from formationkit.graphs import henneberg_mpf
from formationkit.references import Reference
from formationkit.scenarios.build import compose
from formationkit.sensing import Sensor
from formationkit.sim import ClosedLoop, check_locality, simulate
from tests.reference import cfsfc_ode as ref

V1 = np.array([1.0, 0.5])
MOTION = LeaderMotion(Reference.from_strings(["t", "0.5*t"]))
TRIANGLE = np.array([[0.0, 0.0], [-np.sqrt(3) / 2, 0.5], [-np.sqrt(3) / 2, -0.5]])
FIG34 = ((2, 1), (3, 1), (3, 2))
DT = 0.01


def cfsfc_loop(spec, motion, params, initial, **kwargs):
    """The CFSFC loop and state of a formation problem, as a scenario composes it."""
    return compose(CFSFCLaw, FormationProblem(spec, motion, initial), params, **kwargs)


def three_agent():
    spec = FormationSpec(FIG34, TRIANGLE)
    return spec, TRIANGLE + np.array([[0.0, 0.0], [0.2, -0.1], [-0.15, 0.25]])


def henneberg(seed: int, n: int = 10, dim: int = 2):
    mpf = henneberg_mpf(n, dim=dim, seed=seed)
    spec = FormationSpec(tuple(mpf.edges), mpf.positions)
    return spec, mpf.positions + 0.1 * np.random.default_rng(0).standard_normal(mpf.positions.shape)


def nx_grounded_laplacian(links, n, leader=1):
    """L_bar from networkx: leader links one way (towards 1), follower links both ways."""
    g = nx.DiGraph()
    g.add_nodes_from(range(1, n + 1))
    for i, j in links:
        if leader in (i, j):
            g.add_edge(j if i == leader else i, leader)
        else:
            g.add_edges_from([(i, j), (j, i)])
    lap = nx.laplacian_matrix(g, nodelist=list(range(1, n + 1))).toarray().astype(float)
    return lap[1:, 1:]  # out-degree Laplacian: row i is sum over sensed j of (v_i - v_j)


def potential(p, links, dstar, c):
    """V = (c/4) sum (d_ij^2 - d_ij*^2)^2 over distinct undirected links, in jnp."""
    total = 0.0
    for (i, j), d in zip(links, dstar, strict=True):
        total = total + c / 4 * (jnp.sum((p[i - 1] - p[j - 1]) ** 2) - d**2) ** 2
    return total


def run(spec, p0, t1, dt=DT, save_dt=DT):
    loop, state0 = cfsfc_loop(spec, MOTION, CFSFCLaw.Params(), InitialState(p0))
    return loop, state0, simulate(loop, state0, t1, dt, save_dt=save_dt).to_dataset()


@pytest.fixture(scope="module")
def tri_run():
    spec, p0 = three_agent()
    return (spec, p0, *run(spec, p0, 30.0))


@pytest.fixture(scope="module")
def h10_run():
    spec, p0 = henneberg(3)
    return (spec, p0, *run(spec, p0, 100.0, dt=DT / 2))


def settle_time(t, err, level=1e-3):
    """First time after which ``err`` stays below ``level``."""
    above = np.flatnonzero(err >= level)
    return 0.0 if above.size == 0 else float(t[min(above[-1] + 1, len(t) - 1)])


@eqx.filter_jit
def acceleration(loop, x):
    """The followers' and leader's v' under the law, one compiled call."""
    return loop.rate(0.0, (x, {}), jax.random.PRNGKey(0))[0]["velocity"]


def random_state(n, dim, seed):
    rng = np.random.default_rng(seed)
    return {
        "position": jnp.asarray(rng.normal(size=(n, dim))),
        "velocity": jnp.asarray(rng.normal(size=(n, dim))),
    }


def test_default_flocking_graph_is_fig_3_4():
    assert cfsfc.flocking_graph(FIG34, 3) == [(2, 1), (2, 3), (3, 1), (3, 2)]
    np.testing.assert_array_equal(
        cfsfc.grounded_laplacian(cfsfc.flocking_graph(FIG34, 3), 3), [[2, -1], [-1, 2]]
    )


def test_shape_gain_4_is_eq_3_5_term_by_term():
    spec, _ = three_agent()
    loop, _ = cfsfc_loop(spec, MOTION, CFSFCLaw.Params(), InitialState(TRIANGLE))
    x = random_state(3, 2, 1)
    acc = np.asarray(acceleration(loop, x))
    p, v = np.asarray(x["position"]), np.asarray(x["velocity"])

    def sq(a, b):
        return np.sum((p[a] - p[b]) ** 2)

    # (3.5) with d* = 1 on every edge, agents 0-based
    a2 = (
        -(v[1] - v[0])
        - (v[1] - v[2])
        + 4 * ((1 - sq(1, 0)) * (p[1] - p[0]) + (1 - sq(1, 2)) * (p[1] - p[2]))
    )
    a3 = (
        -(v[2] - v[0])
        - (v[2] - v[1])
        + 4 * ((1 - sq(2, 0)) * (p[2] - p[0]) + (1 - sq(2, 1)) * (p[2] - p[1]))
    )
    np.testing.assert_allclose(acc, [[0, 0], a2, a3], rtol=1e-13, atol=1e-13)


@pytest.mark.parametrize(
    ("n", "dim", "seed", "kf", "c"),
    [(3, 2, 0, 1.0, 4.0), (12, 2, 5, 0.7, 2.5), (8, 3, 2, 1.3, 0.5)],
)
def test_stacked_per_agent_law_is_the_matrix_form_3_4(n, dim, seed, kf, c):
    if n == 3:
        spec = FormationSpec(FIG34, TRIANGLE)
    else:
        mpf = henneberg_mpf(n, dim, seed)
        spec = FormationSpec(tuple(mpf.edges), mpf.positions)
    pairs = sorted({(min(i, j), max(i, j)) for i, j in spec.edges})
    dstar = [float(np.linalg.norm(spec.shape[i - 1] - spec.shape[j - 1])) for i, j in pairs]
    motion = MOTION if dim == 2 else LeaderMotion(Reference.from_strings(["t", "0.5*t", "0"]))
    params = CFSFCLaw.Params(flocking_gain=kf, shape_gain=c)
    loop, _ = cfsfc_loop(spec, motion, params, InitialState(spec.shape))
    x = random_state(n, dim, seed + 100)
    acc = np.asarray(acceleration(loop, x))
    p, v = x["position"], x["velocity"]
    p_r, v_r = p[1:] - p[0], v[1:] - v[0]  # (3.3)

    def v_of_relative(pr):
        return potential(jnp.vstack([jnp.zeros((1, dim)), pr]), pairs, dstar, c)

    lbar = nx_grounded_laplacian(spec.edges, n)
    expected = (
        -kf * (np.kron(lbar, np.eye(dim)) @ np.asarray(v_r).ravel())
        - np.asarray(jax.jit(jax.grad(v_of_relative))(p_r)).ravel()
    )  # (3.4)
    np.testing.assert_allclose(acc[1:].ravel(), expected, rtol=1e-12, atol=1e-12)
    np.testing.assert_array_equal(
        acc[0], 0.0
    )  # v_1' = 0, so the left side v_r' is the followers' rates
    np.testing.assert_allclose(
        float(cfsfc_potential(p, pairs, dstar, c)), float(potential(p, pairs, dstar, c)), rtol=1e-13
    )


def expected_dependencies(spec, leader=1):
    flock, shape = ref.neighbours(spec.edges, spec.n, leader)
    vel = {i: [] if i == leader else sorted({i, *flock[i]}) for i in flock}
    pos = {i: [] if i == leader else sorted({i, *shape[i]}) for i in shape}
    return vel, pos


@pytest.mark.parametrize("which", ["three", "henneberg"])
def test_law_is_local_to_flocking_and_shape_neighbours(which):
    spec, p0 = three_agent() if which == "three" else henneberg(3)
    loop, state0 = cfsfc_loop(spec, MOTION, CFSFCLaw.Params(), InitialState(p0))
    vel, pos = expected_dependencies(spec)
    report = check_locality(loop, state0, t=0.2)
    assert report["dependencies"] == {i: sorted(set(vel[i]) | set(pos[i])) for i in vel}
    # split by variable: the velocity enters through G_f, the position through G_sh
    x, z = state0
    x = {"position": x["position"], "velocity": x["velocity"] + 0.3}

    def command(xx):
        return loop.law.command(0.2, loop.sensor.measure(0.2, xx, jax.random.PRNGKey(0)), z)

    jac = jax.jit(jax.jacfwd(command))(x)
    for name, want in (("velocity", vel), ("position", pos)):
        block = np.abs(np.asarray(jac[name])).max(axis=(1, 3))
        got = {i + 1: [int(j) + 1 for j in np.flatnonzero(block[i] > 0)] for i in range(spec.n)}
        assert got == want, name
    if which == "three":
        assert vel == {1: [], 2: [1, 2, 3], 3: [1, 2, 3]}


def convergence_numbers(spec, ds):
    t = ds["time"].values
    verr = ds["velocity_error"].values.max(axis=1)
    derr = np.abs(ds["distance_error"].values).max(axis=1)
    return verr[-1], derr[-1], settle_time(t, verr), settle_time(t, derr)


def test_three_agent_flocks_and_acquires_the_triangle(tri_run):
    spec, _, loop, _, ds = tri_run
    v_final, d_final, tv, td = convergence_numbers(spec, ds)
    # measured: 3.6e-8 and 3.9e-9 at t = 30 s; below 1e-3 from t = 11.61 s and 9.57 s
    assert v_final < 1e-6 and d_final < 1e-6, (v_final, d_final)
    assert 5.0 < tv < 15.0 and 5.0 < td < 15.0, (tv, td)
    np.testing.assert_allclose(ds["velocity"].values[-1], np.tile(V1, (3, 1)), atol=1e-6)
    # the leader coasts at [1, 0.5] along p_1*(t) = [t, 0.5 t]
    assert np.abs(ds["tracking_error"].values).max() < 1e-10
    np.testing.assert_allclose(ds["control"].values[:, 0], 0.0)
    # at the start the distances are off by up to 0.26 and the followers are at rest
    assert np.abs(ds["distance_error"].values[0]).max() > 0.2
    assert ds["velocity_error"].values[0, 1:].min() == pytest.approx(np.linalg.norm(V1))


def test_henneberg_ten_agents_flock_and_acquire_the_shape(h10_run):
    spec, _, _, _, ds = h10_run
    v_final, d_final, tv, td = convergence_numbers(spec, ds)
    # measured: 7.6e-8 and 2.9e-7 at t = 100 s; below 1e-3 from t = 27.13 s and 37.61 s
    assert v_final < 1e-6 and d_final < 1e-6, (v_final, d_final, tv, td)
    assert tv < 45.0 and td < 45.0, (tv, td)
    assert np.abs(ds["distance_error"].values[0]).max() > 0.25


def slowest_mode(spec, kf=1.0, c=4.0):
    """Slowest non-zero eigenvalue of the linearisation of (3.4) at the shape, (p_r, v_r) state.

    Written from (3.4): [[0, I], [-Hess V, -kf L_bar (x) I]], with the Hessian by jax.hessian
    of this file's V and L_bar from networkx. The zero eigenvalue (rotation about the leader)
    is left out.
    """
    n, dim = spec.n, spec.dim
    pairs = sorted({(min(i, j), max(i, j)) for i, j in spec.edges})
    dstar = [float(np.linalg.norm(spec.shape[i - 1] - spec.shape[j - 1])) for i, j in pairs]

    def pot(pr):
        return potential(jnp.vstack([jnp.zeros((1, dim)), pr.reshape(n - 1, dim)]), pairs, dstar, c)

    hess = np.asarray(
        jax.jit(jax.hessian(pot))(jnp.asarray((spec.shape[1:] - spec.shape[0]).ravel()))
    )
    damp = kf * np.kron(nx_grounded_laplacian(spec.edges, n), np.eye(dim))
    m = (n - 1) * dim
    a = np.block([[np.zeros((m, m)), np.eye(m)], [-hess, -damp]])
    ev = np.linalg.eigvals(a)
    ev = ev[np.abs(ev) > 1e-9]
    assert np.all(ev.real < 0)
    return float(ev.real.max())


def tail_rate(ds, window):
    t = ds["time"].values
    derr = np.abs(ds["distance_error"].values).max(axis=1)
    k0, k1 = np.searchsorted(t, window)
    k1 = min(k1, len(t) - 1)
    return np.log(derr[k0] / derr[k1]) / (t[k1] - t[k0])


def aligned(p, shape, on):
    """``p`` under the rotation/reflection and shift that best fit agents ``on`` to ``shape``."""
    idx = [a - 1 for a in on]
    cp, cs = p[idx].mean(axis=0), shape[idx].mean(axis=0)
    rot, _ = orthogonal_procrustes(p[idx] - cp, shape[idx] - cs)
    return (p - cp) @ rot + cs


def test_tail_decays_at_the_slowest_linear_mode(h10_run):
    """Exponential convergence to the shape at the rate of the linearisation's softest mode."""
    spec, _, _, _, ds = h10_run
    measured = tail_rate(ds, (50.0, 100.0))
    # measured 0.130766 /s against 0.130779 /s predicted
    assert measured == pytest.approx(-slowest_mode(spec), rel=1e-3), measured
    final = ds["position"].values[-1]
    agents = range(1, spec.n + 1)
    assert np.abs(aligned(final, spec.shape, agents) - spec.shape).max() < 1e-6


@pytest.mark.slow
def test_henneberg_seed_11_settles_on_a_flipped_realisation():
    """Finding: every distance reaches d_ij*, but agent 7 ends mirrored across the line
    through agents 3 and 5 (its two leaders in the MPF), and 9 and 10 follow: a minimally
    rigid G_sh is not globally rigid, and V has a zero at each flip. Slow too: the
    realisation reached decays at 0.032 /s."""
    spec, p0 = henneberg(11)
    ds = run(spec, p0, 200.0, save_dt=0.5)[2]
    v_final, d_final, tv, td = convergence_numbers(spec, ds)
    # measured: 1.6e-6, 4.3e-5 at t = 200 s; below 1e-3 from t = 36.5 s and 98.0 s
    assert v_final < 1e-5 and d_final < 1e-4, (v_final, d_final)
    assert 30.0 < tv < 45.0 and 85.0 < td < 110.0, (tv, td)
    final = ds["position"].values[-1]
    whole = aligned(final, spec.shape, range(1, 11))
    assert np.abs(whole - spec.shape).max() > 0.1  # not congruent to the shape (0.21)
    upstream = [1, 2, 3, 4, 5, 6, 8]
    local = aligned(final, spec.shape, upstream)
    np.testing.assert_allclose(
        local[[a - 1 for a in upstream]], spec.shape[[a - 1 for a in upstream]], atol=1e-4
    )
    p3, p5, p7 = spec.shape[2], spec.shape[4], spec.shape[6]
    u = (p5 - p3) / np.linalg.norm(p5 - p3)
    mirror = p3 + 2 * np.dot(p7 - p3, u) * u - (p7 - p3)
    np.testing.assert_allclose(local[6], mirror, atol=1e-4)
    assert np.linalg.norm(local[6] - p7) > 0.2
    # the tail rate is the slowest mode of the realisation reached, not of the desired one
    reached = -slowest_mode(FormationSpec(spec.edges, final))  # 0.0319 (shape: 0.0267)
    assert tail_rate(ds, (120.0, 200.0)) == pytest.approx(reached, rel=0.05)
    assert -slowest_mode(spec) < 0.9 * reached


def reference_solution(spec, p0, t, kf=1.0, c=4.0):
    flock, shape = ref.neighbours(spec.edges, spec.n)
    dstar = ref.desired(spec.edges, spec.shape)
    v0 = np.zeros_like(p0)
    v0[0] = V1
    sol = solve_ivp(
        ref.rhs,
        (t[0], t[-1]),
        np.concatenate([p0.ravel(), v0.ravel()]),
        t_eval=t,
        args=(spec.n, spec.dim, flock, shape, dstar, kf, c),
        method="DOP853",
        rtol=1e-11,
        atol=1e-12,
    )
    assert sol.success
    y = sol.y.T.reshape(len(t), 2, spec.n, spec.dim)
    return y[:, 0], y[:, 1]


@pytest.mark.parametrize("which", ["three", "henneberg"])
def test_agrees_with_solve_ivp_reference(which, tri_run, h10_run):
    spec, p0, _, _, ds = tri_run if which == "three" else h10_run
    keep = ds["time"].values <= 20.0
    t = ds["time"].values[keep]
    p, v = reference_solution(spec, p0, t)
    err = max(
        np.abs(ds["position"].values[keep] - p).max(), np.abs(ds["velocity"].values[keep] - v).max()
    )
    # measured: 2.0e-8 (three agents, RK4 dt = 0.01), 1.1e-7 (ten agents, dt = 0.005)
    assert err < 1e-6, err


def lyapunov(ds, spec, c=4.0):
    """E = 1/2 sum ||v_i - v_1||^2 + V, its dissipation v_r^T (L_bar x I) v_r, and V, per record."""
    p, v = ds["position"].values, ds["velocity"].values
    vr = v[:, 1:] - v[:, :1]
    pairs = sorted({(min(i, j), max(i, j)) for i, j in spec.edges})
    pot = np.zeros(len(p))
    for i, j in pairs:
        d = np.linalg.norm(spec.shape[i - 1] - spec.shape[j - 1])
        pot += c / 4 * (np.sum((p[:, i - 1] - p[:, j - 1]) ** 2, axis=-1) - d**2) ** 2
    lbar = nx_grounded_laplacian(spec.edges, spec.n)
    dissipation = np.einsum("tia,ij,tja->t", vr, lbar, vr)
    return 0.5 * np.sum(vr**2, axis=(1, 2)) + pot, dissipation, pot


@pytest.mark.parametrize("which", ["three", "henneberg"])
def test_lyapunov_energy_never_increases(which, tri_run, h10_run):
    spec, _, _, _, ds = tri_run if which == "three" else h10_run
    energy, dissipation, pot = lyapunov(ds, spec)
    steps = np.diff(energy)
    # E' = -v_r^T (L_bar x I) v_r <= 0; RK4's error per step is far below the 1e-10 allowed
    assert steps.max() <= 1e-10 * energy[0], steps.max()
    assert energy[-1] < 1e-10 * energy[0], energy[-1] / energy[0]
    if which == "three":
        # energy balance E(t) - E(0) = -int_0^t dissipation (Simpson on the records): 1.5e-7
        lost = cumulative_simpson(dissipation, x=ds["time"].values, initial=0)
        balance = energy - energy[0] + lost
        assert np.abs(balance).max() < 1e-6 * energy[0], np.abs(balance).max()
    # V alone is not monotone: kinetic energy flows back into the potential
    assert np.diff(pot).max() > 1e-3


@pytest.mark.parametrize("seed", [0, 1])
def test_energy_rate_identity_at_random_states(seed):
    spec, _ = henneberg(seed + 20)
    loop, _ = cfsfc_loop(
        spec, MOTION, CFSFCLaw.Params(flocking_gain=0.8, shape_gain=3.0), InitialState(spec.shape)
    )
    x = random_state(spec.n, 2, seed)
    acc = acceleration(loop, x)
    pairs = sorted({(min(i, j), max(i, j)) for i, j in spec.edges})
    dstar = [float(np.linalg.norm(spec.shape[i - 1] - spec.shape[j - 1])) for i, j in pairs]
    grad = jax.jit(jax.grad(lambda p: potential(p, pairs, dstar, 3.0)))(x["position"])
    v = np.asarray(x["velocity"])
    vr, ar = v[1:] - v[0], np.asarray(acc)[1:]
    e_dot = np.sum(vr * ar) + np.sum(np.asarray(grad) * v)
    lbar = nx_grounded_laplacian(spec.edges, spec.n)
    np.testing.assert_allclose(e_dot, -0.8 * np.einsum("ia,ij,ja->", vr, lbar, vr), rtol=1e-10)
    assert np.allclose(lbar, lbar.T) and np.linalg.eigvalsh(lbar).min() > 0


def test_one_way_follower_links_break_the_energy_argument():
    """A follower star on one-way links: L_bar positive stable, yet E grows at the start."""
    n = 7
    mpf = henneberg_mpf(n, seed=4)
    flock = [(2, 1)] + [(k, 2) for k in range(3, n + 1)]
    pairs = sorted({(min(i, j), max(i, j)) for i, j in mpf.edges})
    dstar = [float(np.linalg.norm(mpf.positions[i - 1] - mpf.positions[j - 1])) for i, j in pairs]
    sensor = Sensor(
        n,
        sorted(set(flock) | set(pairs) | {(j, i) for i, j in pairs}),
        own_position=False,
        own_velocity=True,
        neighbour_velocity=True,
        distance=False,
    )
    law = CFSFCLaw(sensor, flock, pairs, dstar, CFSFCLaw.Params())
    loop = ClosedLoop(DoubleIntegrator(n), sensor, law)
    lbar = cfsfc.grounded_laplacian(flock, n)
    assert np.linalg.eigvals(lbar).real.min() > 0
    sym_eig, sym_vec = np.linalg.eigh((lbar + lbar.T) / 2)
    assert sym_eig[0] < -0.1  # 1 - sqrt(5)/2
    v0 = np.zeros((n, 2))
    v0[1:, 0] = sym_vec[:, 0]
    state0 = loop.initial_state(
        {"position": jnp.asarray(mpf.positions), "velocity": jnp.asarray(v0)}
    )
    ds = simulate(loop, state0, 0.2, DT, save_dt=0.1).to_dataset()
    vr = ds["velocity"].values[:, 1:] - ds["velocity"].values[:, :1]
    pot = np.array(
        [float(potential(jnp.asarray(p), pairs, dstar, 4.0)) for p in ds["position"].values]
    )
    energy = 0.5 * np.sum(vr**2, axis=(1, 2)) + pot
    assert energy[1] > energy[0] * (1 + 0.01), energy


orthogonal = st.integers(0, 2**31 - 1).map(
    lambda s: np.linalg.qr(np.random.default_rng(s).normal(size=(2, 2)))[0]
)


@settings(max_examples=40, deadline=None)
@given(
    n=st.sampled_from([3, 6, 10]),
    seed=st.integers(0, 10_000),
    q=orthogonal,
    reflect=st.booleans(),
    shift=st.tuples(st.floats(-50, 50), st.floats(-50, 50)),
)
def test_potential_is_invariant_to_translation_rotation_reflection(n, seed, q, reflect, shift):
    mpf = henneberg_mpf(n, seed=seed)
    pairs = sorted({(min(i, j), max(i, j)) for i, j in mpf.edges})
    dstar = np.array(
        [np.linalg.norm(mpf.positions[i - 1] - mpf.positions[j - 1]) for i, j in pairs]
    )
    p = np.random.default_rng(seed + 1).normal(size=(n, 2)) * 2
    q = q @ np.diag([1.0, -1.0]) if reflect else q
    moved = p @ q.T + np.asarray(shift)
    v_p = float(cfsfc_potential(p, pairs, dstar))
    assert v_p > 0
    assert float(cfsfc_potential(moved, pairs, dstar)) == pytest.approx(v_p, rel=1e-9)
    # zero exactly on the shape and on any rigid motion / reflection of it
    assert float(cfsfc_potential(mpf.positions @ q.T + np.asarray(shift), pairs, dstar)) < 1e-18


def test_explicit_flocking_edges():
    spec, p0 = three_agent()
    same = CFSFCLaw.Params(flocking_edges=[(1, 2), (3, 1), (2, 3)])
    loop_a, s_a = cfsfc_loop(spec, MOTION, CFSFCLaw.Params(), InitialState(p0))
    loop_b, s_b = cfsfc_loop(spec, MOTION, same, InitialState(p0))
    assert loop_a.sensor.edges == loop_b.sensor.edges
    assert loop_a.law.flock_idx == loop_b.law.flock_idx
    # only agent 2 senses the leader's velocity; agent 3 reaches it through 2
    loop, _ = cfsfc_loop(
        spec, MOTION, CFSFCLaw.Params(flocking_edges=[(2, 1), (2, 3)]), InitialState(p0)
    )
    assert (3, 1) in loop.sensor.edges  # still a shape edge (relative position)
    assert loop.law.flock_idx == tuple(
        loop.sensor.edge_index(i, j) for i, j in [(2, 1), (2, 3), (3, 2)]
    )


def test_the_sensing_graph_must_hold_every_edge_the_law_reads():
    spec, p0 = three_agent()
    params = CFSFCLaw.Params()
    with pytest.raises(FormationError, match=r"agent 2 must sense its flocking neighbour 3") as err:
        cfsfc_loop(spec, MOTION, params, InitialState(p0), sensing_edges=[(2, 1), (3, 1), (3, 2)])
    assert err.value.field == "sensing.edges"
    # the leader reads nothing: a sensing graph without its edges gives the same law
    followers_only = [(2, 1), (2, 3), (3, 1), (3, 2)]
    loop, _ = cfsfc_loop(spec, MOTION, params, InitialState(p0), sensing_edges=followers_only)
    default, _ = cfsfc_loop(spec, MOTION, params, InitialState(p0))
    assert loop.sensor.edges != default.sensor.edges
    x = random_state(3, 2, 7)
    np.testing.assert_array_equal(acceleration(loop, x), acceleration(default, x))


def test_the_leader_starts_at_the_reference_velocity_and_is_tracked():
    spec, p0 = three_agent()
    v0 = np.array([[-5.0, 2.0], [0.1, 0.2], [0.3, -0.4]])
    loop, (x0, _) = cfsfc_loop(spec, MOTION, CFSFCLaw.Params(), InitialState(p0, v0))
    np.testing.assert_array_equal(x0["velocity"], [V1, v0[1], v0[2]])  # v_1(0) = p_1*'(0)
    np.testing.assert_array_equal(x0["position"], p0)
    assert loop.tracked_agents == (1,) and loop.law.leader == 1 and loop.law.leader_index == 0
    np.testing.assert_array_equal(loop.reference(2.0)[0], [2.0, 1.0])


def test_a_scenario_with_an_accelerating_leader_is_refused():
    from formationkit.errors import ScenarioError
    from formationkit.scenarios import resolve
    from formationkit.scenarios.build import build
    from formationkit.scenarios.schema import load_scenario

    source, text = resolve("ch3-cfsfc")
    sc = load_scenario(text, source, ['reference.leader=["0.1*t*t", "0.5*t"]'])
    with pytest.raises(ScenarioError, match="constant_velocity") as err:
        build(sc, source)
    assert err.value.field == "reference.leader"


def test_bad_input():
    spec, p0 = three_agent()
    with pytest.raises(
        FormationError, match=r"^law\.flocking_edges: agent 3 has no path to the leader 1"
    ):
        cfsfc_loop(spec, MOTION, CFSFCLaw.Params(flocking_edges=[(2, 1)]), InitialState(p0))
    with pytest.raises(FormationError, match=r"^law\.flocking_edges\[1\]: \(3, 4\) is not a link"):
        cfsfc_loop(spec, MOTION, CFSFCLaw.Params(flocking_edges=[(2, 1), (3, 4)]), InitialState(p0))
    for field in ("flocking_gain", "shape_gain"):
        with pytest.raises(pydantic.ValidationError, match=field):
            CFSFCLaw.Params(**{field: -1.0})
        with pytest.raises(pydantic.ValidationError, match=field):
            CFSFCLaw.Params(**{field: float("inf")})
    with pytest.raises(pydantic.ValidationError):
        CFSFCLaw.Params(gains=[1, 2])  # extra fields are refused
    # a link that is a loop, or names agent 0, is the parameter model's to refuse
    with pytest.raises(pydantic.ValidationError, match=r"flocking_edges\.1\n.*\(3, 3\) is a loop"):
        CFSFCLaw.Params(flocking_edges=[(2, 1), (3, 3)])
    with pytest.raises(pydantic.ValidationError, match=r"flocking_edges\.0\.0\n"):
        CFSFCLaw.Params(flocking_edges=[(0, 1)])
    square = FormationSpec(
        ((2, 1), (3, 2), (4, 3), (1, 4)), np.array([[0, 0], [1, 0], [1, 1], [0, 1.0]])
    )
    with pytest.raises(
        FormationError, match=r"^formation\.edges: the shape graph G_sh .* not rigid in 2D.*flock"
    ):
        cfsfc_loop(square, MOTION, CFSFCLaw.Params(), InitialState(square.shape))
    with pytest.raises(FormationError, match=r"^initial\.velocities: expected finite \(3, 2\)"):
        cfsfc_loop(spec, MOTION, CFSFCLaw.Params(), InitialState(p0, np.zeros((2, 2))))
    with pytest.raises(FormationError, match=r"^initial\.positions"):
        cfsfc_loop(spec, MOTION, CFSFCLaw.Params(), InitialState(p0[:2]))
    with pytest.raises(FormationError, match=r"^law\.leader: must be one of agents 1\.\.3, got 4"):
        cfsfc_loop(spec, MOTION, CFSFCLaw.Params(leader=4), InitialState(p0))
    pinched = FormationSpec(FIG34, np.array([[0.0, 0.0], [-1.0, 0.5], [-1.0, 0.5]]))
    with pytest.raises(
        FormationError, match=r"^formation\.shape: agents 2 and 3 coincide, so d_23\* = 0"
    ):
        cfsfc_loop(pinched, MOTION, CFSFCLaw.Params(), InitialState(p0))
    sensor = Sensor(
        3,
        [(2, 1), (1, 2), (3, 1), (1, 3), (2, 3), (3, 2)],
        own_velocity=True,
        neighbour_velocity=True,
    )
    pairs, dstar = [(1, 2), (1, 3), (2, 3)], [1.0, 1.0, 1.0]
    params = CFSFCLaw.Params()
    with pytest.raises(FormationError, match=r"^law\.leader: must be one of agents 1\.\.3, got 4"):
        CFSFCLaw(sensor, [(2, 1), (3, 1)], pairs, dstar, CFSFCLaw.Params(leader=4))
    with pytest.raises(FormationError, match=r"^law\.flocking_edges: agent 3 has no path"):
        CFSFCLaw(sensor, [(2, 1)], pairs, dstar, params)
    with pytest.raises(FormationError, match=r"^law\.flocking_edges: \(1, 2\) leaves the leader"):
        CFSFCLaw(sensor, [(1, 2), (2, 1), (3, 1)], pairs, dstar, params)
    with pytest.raises(FormationError, match=r"^formation\.shape: d_13\* must be > 0, got -1"):
        CFSFCLaw(sensor, [(2, 1), (3, 1)], pairs, [1.0, -1.0, 1.0], params)
    with pytest.raises(FormationError, match=r"^desired_distance: need one d_ij\* per shape edge"):
        CFSFCLaw(sensor, [(2, 1), (3, 1)], pairs, dstar[:2], params)
    with pytest.raises(FormationError, match=r"^sensor: CFSFC needs"):
        CFSFCLaw(Sensor(3, sensor.edges), [(2, 1), (3, 1)], pairs, dstar, params)
    with pytest.raises(
        FormationError, match=r"^sensing\.edges: agent 2 must sense its shape neighbour 3"
    ):
        CFSFCLaw(
            Sensor(3, [(2, 1), (3, 1)], own_velocity=True, neighbour_velocity=True),
            [(2, 1), (3, 1)],
            pairs,
            dstar,
            params,
        )


@pytest.mark.parametrize(
    "setting,field,words",
    [
        ("law.shape_gain=-4", "law.shape_gain", "must be > 0, got -4"),
        ("law.flocking_gain=inf", "law.flocking_gain", "must be a finite number"),
        ("law.flocking_edges=[[2,1],[3,3]]", "law.flocking_edges[1]", "(3, 3) is a loop"),
        ("law.flocking_edges=[[2,1],[0,1]]", "law.flocking_edges[1][0]", "must be >= 1, got 0"),
        ("law.flocking_edges=[[2,1],[3,4]]", "law.flocking_edges[1]", "not a link"),
        ("law.flocking_edges=[[2,1]]", "law.flocking_edges", "agent 3 has no path"),
        ("law.leader=0", "law.leader", "must be >= 1, got 0"),
        ("law.leader=4", "law.leader", "must be one of agents 1..3, got 4"),
    ],
)
def test_a_scenario_refuses_a_bad_law_field_by_name(setting, field, words):
    from formationkit.errors import ScenarioError
    from formationkit.scenarios import resolve
    from formationkit.scenarios.build import build
    from formationkit.scenarios.schema import load_scenario

    source, text = resolve("ch3-cfsfc")
    with pytest.raises(ScenarioError) as err:
        build(load_scenario(text, source, [setting]), source)
    assert err.value.field == field
    assert words in str(err.value)
