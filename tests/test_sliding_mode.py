"""Sliding-mode leader-follower law of thesis section 3.3.4, eqs. (3.8)-(3.11)."""

from __future__ import annotations

import jax
import numpy as np
import pytest
from pydantic import ValidationError
from scipy.integrate import solve_ivp

import formationkit  # noqa: F401  (float64)
from formationkit.control import sliding_mode as sm
from formationkit.control.problems import FormationProblem
from formationkit.control.setup import FormationSpec, InitialState, LeaderMotion
from formationkit.errors import FormationError, GraphError, ScenarioError
from formationkit.graphs import henneberg_mpf, mpf_roles
from formationkit.references import Reference
from formationkit.scenarios import load_scenario, resolve
from formationkit.scenarios.build import build as build_scenario
from formationkit.scenarios.build import compose
from formationkit.sensing import Sensor
from formationkit.sim import ClosedLoop, check_locality, simulate
from formationkit.sim.solvers import RK4, Euler
from tests.reference import sliding_mode_ode as ref

EDGES = [(2, 1), (3, 1), (3, 2), (4, 2), (4, 3), (5, 3), (5, 4)]
SHAPE = np.array([[0, 0], [-1, 1], [-1, 0], [-2, 1], [-2, 0]], dtype=float)
THESIS_REF = ["2 + 0.1*t", "2*cos(t)"]
V_THESIS = np.array([0.1, 2.0])  # sup |p1*'| per component
PERTURBATION = np.array([[0.0, 0.0], [0.5, -0.3], [-0.4, 0.6], [0.3, 0.3], [-0.5, -0.2]])


def start(shape, perturbation, reference=ref.thesis_leader):
    return shape - shape[0] + reference(0.0) + perturbation


def build(spec, p0, reference=THESIS_REF, **params):
    motion = LeaderMotion(Reference.from_strings(reference))
    problem = FormationProblem(spec, motion, InitialState(p0))
    return compose(sm.SlidingModeLaw, problem, sm.SlidingModeLaw.Params(**params))


def run(spec, p0, t1, reference=THESIS_REF, dt=0.005, save_dt=0.025, solver=Euler(), **params):
    loop, state0 = build(spec, p0, reference, **params)
    return loop, state0, simulate(loop, state0, t1, dt, solver=solver, save_dt=save_dt).to_dataset()


def chattering_bands(edges, v_leader, alpha, beta, dt):
    """Bands of the Euler-stepped pure-sgn law, derived in topological order.

    e_i(k+1) = e_i(k) - dt (m_i (alpha e_i + beta sgn e_i) + sum_j v_j) for m_i leaders j:
    once e_i has crossed 0 a step moves it by at most dt (m_i beta + sum_j Vbar_j), so
    |e_i| <= B_i = dt (m_i beta + sum_j Vbar_j) per component, and |v_i| <= Vbar_i =
    beta + alpha B_i. Rigorous when m_i beta > sum_j Vbar_j (the first follower, and
    followers of the leader and the first follower); a heuristic deeper in the chain
    (the leaders' chattering averages out). Position errors relative to the leader,
    q_i = (e_i + sum_j q_j) / m_i, give |q_i| <= Q_i = (B_i + sum_j Q_j) / m_i and
    |d_ij - d_ij*| <= ||Q_i + Q_j||.
    """
    roles = mpf_roles(edges)
    band, q, vbar = {}, {roles.leader: 0.0 * v_leader}, {roles.leader: v_leader}
    for agent in roles.order[1:]:
        leaders = roles.followers[agent]
        m = len(leaders)
        band[agent] = dt * (m * beta + sum(vbar[j] for j in leaders))
        vbar[agent] = beta + alpha * band[agent]
        q[agent] = (band[agent] + sum(q[j] for j in leaders)) / m
    distance = np.array([np.linalg.norm(q[i] + q[j]) for i, j in edges])
    return band, distance


@pytest.fixture(scope="module")
def thesis_sgn():
    spec = FormationSpec(EDGES, SHAPE)
    return run(spec, start(SHAPE, PERTURBATION), 15.0)


def test_locality_on_the_thesis_formation(thesis_sgn):
    loop, state0, _ = thesis_sgn
    deps = check_locality(loop, state0, t=0.3)["dependencies"]
    # the leader moves with p1*'(t) only (k_1 = 0); followers read their own edges
    assert deps == {1: [], 2: [1, 2], 3: [1, 2, 3], 4: [2, 3, 4], 5: [3, 4, 5]}
    loop, state0 = build(
        FormationSpec(EDGES, SHAPE), start(SHAPE, PERTURBATION), leader_gain=2.0, boundary_layer=0.1
    )
    deps = check_locality(loop, state0, t=0.3)["dependencies"]
    assert deps == {1: [1], 2: [1, 2], 3: [1, 2, 3], 4: [2, 3, 4], 5: [3, 4, 5]}


def test_first_follower_reaching_time_and_band_closed_form():
    """alpha = 0, p1*' = [2, 0], e_2x(0) = -0.5: e_2x = -0.5 + (beta - V) t reaches 0 at 0.5 s."""
    beta, v, dt = 3.0, 2.0, 0.005
    spec = FormationSpec(EDGES, SHAPE)
    perturbation = np.zeros((5, 2))
    perturbation[1] = [-0.5, 0.3]
    p0 = start(SHAPE, perturbation, lambda t: np.array([2 * t, 0.0]))
    _, _, ds = run(spec, p0, 3.0, reference=["2*t", "0"], alpha=0.0, beta=beta, save_dt=dt)
    t = ds["time"].values
    e2 = ds["sliding_error"].values[:, 1]
    reach_x = 0.5 / (beta - v)  # |e(0)| / (beta - sup|v_1|): attained with the adverse sign
    reach_y = 0.3 / beta  # v_1y = 0
    before = t < reach_x - dt
    # Euler is exact on the constant-rate reaching phase
    np.testing.assert_allclose(e2[before, 0], -0.5 + (beta - v) * t[before], atol=1e-12)
    band_x, band_y = (beta + v) * dt, beta * dt
    crossed_x = t[np.argmax(e2[:, 0] >= 0)]
    crossed_y = t[np.argmax(e2[:, 1] <= 0)]
    assert abs(crossed_x - reach_x) <= dt + 1e-12
    assert abs(crossed_y - reach_y) <= dt + 1e-12
    after = t >= reach_x
    assert np.abs(e2[after, 0]).max() <= band_x * (1 + 1e-9)
    assert np.abs(e2[after, 1]).max() <= band_y * (1 + 1e-9)
    assert np.abs(e2[after, 0]).max() >= (beta - v) * dt  # it does chatter: not a vacuous band


def test_thesis_formation_pure_sgn_within_the_derived_bands(thesis_sgn):
    _, _, ds = thesis_sgn
    t = ds["time"].values
    e = np.abs(ds["sliding_error"].values)
    beta, alpha, dt = 3.0, 1.0, 0.005
    band, distance = chattering_bands(EDGES, V_THESIS, alpha, beta, dt)
    # first follower: reaching within |e(0)|_inf / (beta - sup|v_1|) = 0.5 s, then its band
    reach = np.abs(PERTURBATION[1]).max() / (beta - V_THESIS.max())
    inside = np.all(e[:, 1] <= band[2], axis=1)
    entered = t[np.argmax(inside)]
    assert entered <= reach
    assert np.all(inside[t >= entered])
    np.testing.assert_allclose(e[t >= entered, 1].max(axis=0), band[2], rtol=0.05)  # 0.0155, 0.025
    late = t >= 5.0
    for agent in (3, 4, 5):
        assert np.all(e[late, agent - 1] <= band[agent])
    d_err = np.abs(ds["distance_error"].values[late]).max(axis=0)
    assert np.all(d_err <= distance)
    assert d_err.max() < 0.04  # against 0.5-0.7 at t = 0


def test_sliding_condition_violated_loses_the_band():
    """beta = 1.5 < sup|v_1y| = 2: no sliding; the error is bounded only by (V - beta) / alpha."""
    spec = FormationSpec(EDGES, SHAPE)
    _, _, ds = run(spec, start(SHAPE, PERTURBATION), 12.0, beta=1.5)
    t = ds["time"].values
    e2y = np.abs(ds["sliding_error"].values[t > 4, 1, 1])
    assert e2y.max() > 4 * (1.5 + 2.0) * 0.005
    assert e2y.max() <= (2.0 - 1.5) / 1.0


def _linearised(loop, state0, t=0.3):
    x, z = state0

    def rate(p):
        return loop.rate(t, ({"position": p}, z), jax.random.PRNGKey(0))[0]["position"].reshape(-1)

    p = x["position"]
    return np.asarray(jax.jit(jax.jacfwd(rate))(p).reshape(p.size, p.size))


def test_literal_thesis_sign_of_3_10_diverges_ours_converges():
    spec = FormationSpec(EDGES, SHAPE)
    alpha, beta, phi = 1.0, 3.0, 0.5
    g = alpha + beta / phi
    loop, state0 = build(
        spec, start(SHAPE, np.zeros((5, 2))), alpha=alpha, beta=beta, boundary_layer=phi
    )
    roles = mpf_roles(EDGES)
    edges = [(i, j) for i, js in sorted(roles.followers.items()) for j in js]
    desired = np.array([SHAPE[i - 1] - SHAPE[j - 1] for i, j in edges])
    literal_law = sm.SlidingModeLaw(
        loop.sensor,
        edges,
        desired,
        1,
        loop.law.reference,
        sm.SlidingModeLaw.Params(alpha=alpha, beta=beta, boundary_layer=phi),
        literal_thesis_sign=True,
    )
    literal = ClosedLoop(loop.plant, loop.sensor, literal_law)
    # linearised about the formation (inside the layer): lower triangular in p, so the
    # eigenvalues are the diagonal: leader 0, first follower -g, ordinary followers -+2g
    ours = np.sort(np.linalg.eigvals(_linearised(loop, state0)).real)
    np.testing.assert_allclose(ours, np.sort([0, 0, -g, -g] + [-2 * g] * 6), atol=1e-12)
    theirs = np.sort(np.linalg.eigvals(_linearised(literal, state0)).real)
    np.testing.assert_allclose(theirs, np.sort([0, 0, -g, -g] + [2 * g] * 6), atol=1e-12)
    # short pure-sgn runs from a small perturbation
    small = 0.01 * PERTURBATION
    p0 = start(SHAPE, small)
    literal_sgn = sm.SlidingModeLaw(
        loop.sensor,
        edges,
        desired,
        1,
        loop.law.reference,
        sm.SlidingModeLaw.Params(),
        literal_thesis_sign=True,
    )
    mine, s0 = build(spec, p0)
    lit = ClosedLoop(mine.plant, mine.sensor, literal_sgn)
    e_ours = (
        simulate(mine, s0, 1.5, 0.005, solver=Euler(), save_dt=0.5)
        .to_dataset()["sliding_error"]
        .values
    )
    e_lit = (
        simulate(lit, s0, 1.5, 0.005, solver=Euler(), save_dt=0.5)
        .to_dataset()["sliding_error"]
        .values
    )
    e0 = np.abs(e_lit[0]).max()
    assert np.abs(e_lit[-1, 2:]).max() > 100 * e0  # grows like (beta/alpha)(e^{2 alpha t} - 1)
    assert np.abs(e_ours[-1]).max() < 0.06  # within the chattering bands
    # the literal (3.8)-(3.9) (r_12 = p_1 - p_2) is the stabilising law: agent 2 converges
    assert np.abs(e_lit[-1, 1]).max() <= (3.0 + 2.0) * 0.005


def test_boundary_layer_agrees_with_solve_ivp_and_the_linear_steady_state():
    spec = FormationSpec(EDGES, SHAPE)
    alpha, beta, phi = 1.0, 3.0, 0.5
    p0 = start(SHAPE, PERTURBATION)
    # RK4 is second order across the kinks |e| = phi of the saturation: max deviation from
    # DOP853 3.3e-5 at dt = 0.005, 5.0e-6 at 0.0025, 2.8e-7 at 0.001
    _, _, ds = run(
        spec,
        p0,
        20.0,
        solver=RK4(),
        dt=0.001,
        save_dt=0.025,
        alpha=alpha,
        beta=beta,
        boundary_layer=phi,
    )
    t = ds["time"].values
    sol = solve_ivp(
        ref.rhs,
        (0, 20),
        p0.ravel(),
        t_eval=t,
        rtol=1e-11,
        atol=1e-13,
        method="DOP853",
        args=(EDGES, SHAPE, 1, alpha, beta, phi),
    )
    assert np.abs(ds["position"].values - sol.y.T.reshape(len(t), 5, 2)).max() < 1e-6
    # inside the layer the law is linear, v_i = -g e_i, g = alpha + beta / phi:
    # e' = A e + b v_1 for e = (e_2..e_5), v_1 = [0.1, -2 sin t]
    g = alpha + beta / phi
    a = np.array([[-g, 0, 0, 0], [g, -2 * g, 0, 0], [g, g, -2 * g, 0], [0, g, g, -2 * g]])
    b = np.array([-1.0, -1.0, 0.0, 0.0])
    x_steady = -np.linalg.solve(a, b * 0.1)
    y_amp = np.abs(np.linalg.solve(1j * np.eye(4) - a, b * 2.0))
    e = ds["sliding_error"].values[:, 1:]
    last = t >= t[-1] - 2 * np.pi
    np.testing.assert_allclose(e[last, :, 0].mean(axis=0), x_steady, rtol=1e-3, atol=1e-6)
    np.testing.assert_allclose(np.abs(e[last, :, 1]).max(axis=0), y_amp, rtol=2e-3)
    assert np.abs(e[last]).max() < phi  # the assumption of the closed form holds
    assert y_amp[0] == pytest.approx(2 / np.sqrt(g**2 + 1))  # 0.283 for the first follower


@pytest.mark.parametrize("seed", [4, 9])
def test_random_henneberg_mpf_of_10(seed):
    mpf = henneberg_mpf(10, seed=seed)
    shape = 1.5 * mpf.positions
    spec = FormationSpec(mpf.edges, shape)
    rng = np.random.default_rng(seed)
    perturbation = rng.normal(0.0, 0.3, (10, 2))
    perturbation[0] = 0.0
    p0 = start(shape, perturbation)
    loop, state0, ds = run(spec, p0, 12.0)
    roles = mpf_roles(mpf.edges)
    deps = check_locality(loop, state0, t=0.2)["dependencies"]
    assert deps == {1: [], **{i: sorted({i, *roles.followers[i]}) for i in range(2, 11)}}
    t = ds["time"].values
    late = t >= 6.0
    band, distance = chattering_bands(mpf.edges, V_THESIS, 1.0, 3.0, 0.005)
    e = np.abs(ds["sliding_error"].values)
    for agent, b in band.items():
        assert np.all(e[late, agent - 1] <= b), agent
    d_err = np.abs(ds["distance_error"].values)
    assert np.all(d_err[late].max(axis=0) <= distance)
    assert d_err[late].max() < 0.05 < d_err[0].max()


def test_boundary_layer_on_a_random_henneberg_mpf_agrees_with_solve_ivp():
    mpf = henneberg_mpf(10, seed=4)
    shape = 1.5 * mpf.positions
    rng = np.random.default_rng(4)
    perturbation = rng.normal(0.0, 0.3, (10, 2))
    perturbation[0] = 0.0
    p0 = start(shape, perturbation)
    _, _, ds = run(
        FormationSpec(mpf.edges, shape),
        p0,
        4.0,
        solver=RK4(),
        dt=0.001,
        save_dt=0.05,
        boundary_layer=0.3,
    )
    t = ds["time"].values
    sol = solve_ivp(
        ref.rhs,
        (0, 4),
        p0.ravel(),
        t_eval=t,
        rtol=1e-11,
        atol=1e-13,
        method="DOP853",
        args=(mpf.edges, shape, 1, 1.0, 3.0, 0.3),
    )
    # gains up to 2 (alpha + beta / phi) = 22 and the kinks of the saturation: 2.7e-6 at dt = 0.001
    assert np.abs(ds["position"].values - sol.y.T.reshape(len(t), 10, 2)).max() < 1e-5
    assert (
        np.abs(ds["distance_error"].values[-1]).max()
        < 0.3 * np.abs(ds["distance_error"].values[0]).max()
    )


def test_bad_input():
    spec = FormationSpec(EDGES, SHAPE)
    p0 = start(SHAPE, PERTURBATION)
    for bad in (
        {"beta": -1.0},
        {"beta": 0.0},
        {"alpha": -0.1},
        {"boundary_layer": -1.0},
        {"gamma": 1.0},
        {"beta": float("inf")},
    ):
        with pytest.raises(ValidationError):
            sm.SlidingModeLaw.Params(**bad)
    with pytest.raises(GraphError):
        cyclic = FormationProblem(
            FormationSpec([(1, 2), (2, 3), (3, 1)], SHAPE[:3]),
            LeaderMotion(Reference.from_strings(THESIS_REF)),
            InitialState(SHAPE[:3]),
        )
        compose(sm.SlidingModeLaw, cyclic, sm.SlidingModeLaw.Params())
    # the gains' ranges are the parameter model's alone, named by a scenario as its fields
    for bad, field in (({"beta": -1.0}, "beta"), ({"alpha": float("nan")}, "alpha")):
        with pytest.raises(ValidationError, match=field):
            sm.SlidingModeLaw.Params(**bad)
    source, text = resolve("ch3-sliding-mode")
    for setting, message in (
        ("law.beta=-1", r"law\.beta: must be > 0, got -1"),
        ("law.alpha=nan", r"law\.alpha: must be a finite number"),
        ("law.boundary_layer=-1", r"law\.boundary_layer: must be >= 0, got -1"),
        ("law.leader_gain=-0.5", r"law\.leader_gain: must be >= 0, got -0.5"),
    ):
        with pytest.raises(ScenarioError, match=message) as err:
            build_scenario(load_scenario(text, source, [setting]), source)
        assert err.value.field == setting.split("=")[0]
    sensor = Sensor(5, spec.bidirectional_edges())
    r = Reference.from_strings(THESIS_REF)
    desired = np.zeros((7, 2))
    params = sm.SlidingModeLaw.Params()
    with pytest.raises(
        FormationError, match=r"^sensing\.edges: agent 3 must sense its leader 1, but \(3, 1\)"
    ) as err:
        sm.SlidingModeLaw(Sensor(5, [(2, 1)]), EDGES, desired, 1, r, params)
    assert err.value.field == "sensing.edges"
    with pytest.raises(FormationError, match=r"^desired_relative: expected shape \(7, dim\)"):
        sm.SlidingModeLaw(sensor, EDGES, desired[:3], 1, r, params)
    with pytest.raises(
        FormationError, match="^sensor: the sliding-mode law needs relative_position"
    ):
        sm.SlidingModeLaw(
            Sensor(5, spec.bidirectional_edges(), relative_position=False),
            EDGES,
            desired,
            1,
            r,
            params,
        )
    with pytest.raises(FormationError, match=r"^position: expected shape"):
        build(spec, p0[:3])
