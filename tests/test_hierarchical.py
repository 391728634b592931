"""Hierarchical cohesive motion (3.6)-(3.7), thesis section 3.3.3, on acyclic MPFs.

Derived bounds used below (eps = eps_f, vbar_i the speeds). (a) Follower i's
distance errors are bounded by its go-to error: d_ij* = ||p_i* - p_j|| for each
leader j, so |d_ij - d_ij*| <= ||p_i - p_i*|| = ||delta_i|| (triangle
inequality). (b) Once the agents ahead of i are at rest, ||delta_i|| decreases
to eps (gamma = 0 inside eps; rate -vbar_i (r - eps)/eps in the ramp), so at the
end every ||delta_i|| -> eps and every distance error is <= eps. (c) While the
formation translates at the leader's velocity (speed vbar_1), the desired point
of every follower moves at vbar_1 and its lag settles at the root of
vbar_i gamma(r) = vbar_1: r_i = eps (1 + vbar_1 / vbar_i), approached from
below when starting in the shape; < 2 eps iff vbar_i > vbar_1.
"""

from __future__ import annotations

from functools import partial

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from pydantic import ValidationError
from scipy.integrate import solve_ivp

import formationkit  # noqa: F401  (float64)
from formationkit.control import hierarchical as H
from formationkit.control.problems import FormationProblem
from formationkit.control.setup import FormationSpec, InitialState, LeaderMotion
from formationkit.errors import FormationError, GraphError, ScenarioError
from formationkit.graphs import closest_circle_intersection, henneberg_mpf
from formationkit.references import Reference
from formationkit.scenarios import load_scenario, resolve
from formationkit.scenarios.build import build as build_scenario
from formationkit.scenarios.build import compose
from formationkit.sensing import Sensor
from formationkit.sim import Adaptive, check_locality, simulate
from tests.reference import hierarchical_ode as ref

EPS = 0.05
SPEEDS = [1.0, 1.2, 1.4, 1.6, 1.8]
GOAL = np.array([4.0, 3.0])
STILL = Reference.from_strings(["0", "0"])


def spec35() -> FormationSpec:
    return FormationSpec(tuple(ref.FIG35), ref.SHAPE35)


def run(spec, p0, params, t1, motion=None, dt=0.005, save_dt=0.05):
    motion = motion or LeaderMotion(STILL, final_point=GOAL)
    problem = FormationProblem(spec, motion, InitialState(np.asarray(p0, dtype=float)))
    loop, s0 = compose(H.HierarchicalLaw, problem, params)
    return loop, s0, simulate(loop, s0, t1, dt, save_dt=save_dt).to_dataset()


def test_gamma_is_eq_3_7():
    r = jnp.array([0.0, 0.5, 0.999999, 1.0, 1.25, 1.5, 1.999999, 2.0, 3.0, 100.0]) * EPS
    expected = [0, 0, 0, 0, 0.25, 0.5, 0.999999, 1, 1, 1]
    np.testing.assert_allclose(H.switching_gamma(r, EPS), expected, atol=1e-12)


def test_circle_target_is_the_closest_intersection():
    rng = np.random.default_rng(7)
    c1, c2 = rng.normal(size=(300, 2)) * 2, rng.normal(size=(300, 2)) * 2
    d = np.linalg.norm(c2 - c1, axis=1)
    r1 = rng.uniform(0.2, 1.0, 300) * d + 0.1
    r2 = np.clip(d - r1 + rng.uniform(0.05, 1.5, 300) * np.minimum(r1, d), 1e-3, None)
    point, meets = jax.jit(H.circle_target)(c1, r1, c2, r2)
    point, meets = np.asarray(point), np.asarray(meets)
    checked = 0
    for k in range(300):
        geometric = abs(r1[k] - r2[k]) < d[k] < r1[k] + r2[k]
        assert meets[k] == geometric
        if geometric:
            expected = closest_circle_intersection(c1[k], r1[k], c2[k], r2[k], np.zeros(2))
            np.testing.assert_allclose(point[k], expected, atol=1e-10)
            checked += 1
    assert checked > 150


def test_circle_target_falls_back_to_the_line_and_stays_differentiable():
    # leaders 3 apart, radii 1 and 1: no intersection; the radical-axis point is the midpoint
    c1, c2 = jnp.array([1.0, 1.0]), jnp.array([1.0, 4.0])
    point, meets = H.circle_target(c1, 1.0, c2, 1.0)
    assert not bool(meets)
    np.testing.assert_allclose(point, [1.0, 2.5], atol=1e-15)
    jac = jax.jit(jax.jacfwd(lambda c: H.circle_target(c, 1.0, c2, 1.0)[0]))(c1)
    assert np.all(np.isfinite(jac))
    # tangent circles and coincident leaders stay finite too
    for a, b, r in ((c1, c2, 1.5), (c1, c1, 1.0)):
        p, _ = jax.jit(H.circle_target)(a, r, b, r)
        g = jax.jit(jax.jacfwd(lambda c, b=b, r=r: H.circle_target(c, r, b, r)[0]))(a)
        assert np.all(np.isfinite(p)) and np.all(np.isfinite(g))


@pytest.fixture(scope="module")
def run35():
    return run(spec35(), ref.SHAPE35, H.HierarchicalLaw.Params(speeds=SPEEDS, eps_f=EPS), 10.0)


def test_leader_enters_and_stays_in_the_band(run35):
    _, _, ds = run35
    r = ds["tracking_error"].values[:, 0]
    inside = np.flatnonzero(r <= 2 * EPS)
    assert inside.size and np.all(r[inside[0] :] <= 2 * EPS)
    assert np.all(np.diff(r) <= 1e-12)  # never moves away from its goal
    # it stops at the edge of the dead zone, ||delta_1|| -> eps_f from above
    assert EPS <= r[-1] <= EPS * (1 + 1e-9)


def test_follower_lags_are_eps_1_plus_vbar1_over_vbar_i(run35):
    _, _, ds = run35
    lag = ds["goal_error"].values[:, 1:].max(axis=0)
    expected = EPS * (1 + SPEEDS[0] / np.array(SPEEDS[1:]))
    np.testing.assert_allclose(lag, expected, rtol=1e-3)
    assert np.all(lag <= expected * (1 + 1e-6))


def test_shape_within_thresholds(run35):
    _, _, ds = run35
    err = np.abs(ds["distance_error"].values)
    goal_error = ds["goal_error"].values
    follower = np.array([int(e.split("-")[0]) for e in ds["edge"].values]) - 1
    assert np.all(err <= goal_error[:, follower] + 1e-12)  # bound (a) at every record
    assert err.max() < 2 * EPS  # 0.0765 measured
    np.testing.assert_allclose(goal_error[-1], EPS, rtol=1e-6)  # bound (b)
    assert err[-1].max() <= EPS * (1 + 1e-6)
    r21 = ds["position"].values[-1, 1] - ds["position"].values[-1, 0]
    assert np.linalg.norm(r21 - (ref.SHAPE35[1] - ref.SHAPE35[0])) <= EPS * (1 + 1e-6)


def test_agrees_with_solve_ivp(run35):
    _, _, ds = run35
    t = ds["time"].values
    kw = dict(
        leader=1,
        first=2,
        ordinary=ref.ORDINARY35,
        shape=ref.SHAPE35,
        speeds=SPEEDS,
        eps=EPS,
        goal=GOAL,
    )
    y0 = ref.initial_state(ref.SHAPE35, 1, 2)
    sol = solve_ivp(
        partial(ref.rhs, **kw), (0, t[-1]), y0, t_eval=t, rtol=1e-10, atol=1e-12, method="DOP853"
    )
    # RK4 is second order across the kinks of gamma (its slope jumps by 1/eps_f = 20 at eps_f and
    # 2 eps_f): ~ dt^2 vbar^2 / eps_f ~ 1e-5 at dt = 5e-3; a wrong law would be off by ~eps_f
    err = np.abs(ds["position"].values - sol.y.T.reshape(len(t), 5, 2)).max()
    assert err < 5e-5, err


def test_locality_on_the_five_agent_mpf(run35):
    loop, s0, _ = run35
    assert type(loop.law) is H.HierarchicalLaw and not type(loop.law).has_reset
    # in the shape every follower sits in its dead zone: only the leader's command varies
    assert check_locality(loop, s0)["dependencies"] == {1: [1], 2: [], 3: [], 4: [], 5: []}
    x = {"position": s0[0]["position"] + 0.3 * np.random.default_rng(0).normal(size=(5, 2))}
    deps = check_locality(loop, (x, s0[1]))["dependencies"]
    assert deps == {1: [1], 2: [1, 2], 3: [1, 2, 3], 4: [2, 3, 4], 5: [3, 4, 5]}


@pytest.fixture(scope="module")
def run35_ff():
    params = H.HierarchicalLaw.Params(
        speeds=SPEEDS, eps_f=EPS, first_follower_feedforward=True, feedforward_bandwidth=10.0
    )
    return run(spec35(), ref.SHAPE35, params, 8.0)


def test_feedforward_variant(run35_ff):
    loop, s0, ds = run35_ff
    t = ds["time"].values
    cruise = np.argmin(np.abs(t - 3.5))  # the leader reaches the goal at t = 5
    v1 = ds["control"].values[cruise, 0]
    # the FF's estimate lambda / (s + lambda) v_1 has converged to v_1 ...
    np.testing.assert_allclose(ds["leader_velocity_estimate"].values[cruise], v1, atol=1e-9)
    # ... so its lag falls to eps_f while cruising, against 0.0917 = eps (1 + 1/1.2) without it
    assert EPS <= ds["goal_error"].values[cruise, 1] < EPS * (1 + 1e-6)
    kw = dict(leader=1, first=2, ordinary=ref.ORDINARY35, shape=ref.SHAPE35, speeds=SPEEDS, eps=EPS)
    kw.update(goal=GOAL, feedforward=True, lam=10.0)
    y0 = ref.initial_state(ref.SHAPE35, 1, 2, True)
    sol = solve_ivp(
        partial(ref.rhs, **kw), (0, t[-1]), y0, t_eval=t, rtol=1e-10, atol=1e-12, method="DOP853"
    )
    assert np.abs(ds["position"].values - sol.y[:10].T.reshape(len(t), 5, 2)).max() < 5e-5
    # local: the FF reads r_21 only (its filter states are its own)
    deps = check_locality(loop, s0)["dependencies"]
    assert deps == {1: [1], 2: [1, 2], 3: [], 4: [], 5: []}


def test_waypoints_are_visited_in_order():
    waypoints = (np.array([2.0, 0.0]), np.array([2.0, 2.0]))
    motion = LeaderMotion(STILL, final_point=GOAL, waypoints=waypoints)
    loop, _, ds = run(
        spec35(), ref.SHAPE35, H.HierarchicalLaw.Params(speeds=SPEEDS, eps_f=EPS), 10.0, motion
    )
    assert type(loop.law) is H.HierarchicalWaypointLaw and type(loop.law).has_reset
    p1 = ds["position"].values[:, 0]
    times = []
    for w in waypoints:
        dist = np.linalg.norm(p1 - w, axis=1)
        assert dist.min() <= 2 * EPS + 0.05  # switch at 2 eps_f; records 0.05 s apart at speed 1
        times.append(int(np.argmin(dist)))
    assert times == sorted(times)
    assert ds["waypoint"].values[-1] == 2
    assert EPS <= ds["tracking_error"].values[-1, 0] <= 2 * EPS
    with pytest.raises(FormationError, match="adaptive"):
        simulate(
            loop,
            loop.initial_state({"position": jnp.asarray(ref.SHAPE35)}),
            1.0,
            0.01,
            solver=Adaptive(),
        )


def test_runs_through_leaders_whose_circles_stop_meeting():
    # agent 3 keeps 0.6 from both leaders, which must be 1 apart; the slow FF (0.1 against
    # the leader's 1) starts 1.15 away and falls back, so the circles (sum of radii 1.2) part
    spec = FormationSpec(
        ((2, 1), (3, 1), (3, 2)), np.array([[0.0, 0.0], [-1.0, 0.0], [-0.5, -np.sqrt(0.11)]])
    )
    p0 = np.array([[0.0, 0.0], [-1.15, 0.0], [-0.575, -np.sqrt(0.36 - 0.575**2)]])
    motion = LeaderMotion(STILL, final_point=np.array([1.0, 0.0]))
    _, _, ds = run(
        spec, p0, H.HierarchicalLaw.Params(speeds=[1.0, 0.1, 2.0], eps_f=EPS), 30.0, motion
    )
    p = ds["position"].values
    apart = np.linalg.norm(p[:, 0] - p[:, 1], axis=1)
    assert apart.max() > 1.2 + 0.5  # the circles missed each other for a while
    assert np.all(np.isfinite(p))
    # meanwhile agent 3 sits near the point on the line between its leaders
    worst = np.argmax(apart)
    a, b = p[worst, 1] - p[worst, 0], p[worst, 2] - p[worst, 0]
    on_line = (a[0] * b[1] - a[1] * b[0]) / apart[worst]
    assert abs(on_line) < 2 * EPS
    assert np.abs(ds["distance_error"].values[-1]).max() <= EPS * (1 + 1e-6)


def test_bad_input():
    spec = spec35()
    motion = LeaderMotion(STILL, final_point=GOAL)
    params = H.HierarchicalLaw.Params(speeds=SPEEDS, eps_f=EPS)
    bad = ref.SHAPE35.copy()
    bad[2] = [-1.0, 0.6]  # agent 4's leaders 2 and 3 only 0.4 apart: |d42* - d43*| = 0.414
    law = H.HierarchicalLaw

    def build(spec, motion, params, positions):
        return compose(law, FormationProblem(spec, motion, InitialState(positions)), params)

    with pytest.raises(
        FormationError, match=r"^initial.positions: agent 4's leaders' circles do not meet"
    ) as err:
        build(spec, motion, params, bad)
    assert err.value.field == "initial.positions"
    with pytest.raises(FormationError, match="^law.speeds: need 5 speeds") as err:
        build(spec, motion, law.Params(speeds=[1, 2]), ref.SHAPE35)
    assert err.value.field == "law.speeds"
    with pytest.raises(FormationError, match="^reference.final_point") as err:
        build(spec, LeaderMotion(STILL), params, ref.SHAPE35)
    assert err.value.field == "reference.final_point"
    spec3 = FormationSpec(((2, 1), (3, 1), (3, 2)), np.eye(3))
    with pytest.raises(FormationError, match="^formation.dim") as err:
        build(spec3, LeaderMotion(STILL, final_point=np.ones(3)), law.Params(), np.eye(3))
    assert err.value.field == "formation.dim"
    cyclic = FormationSpec(((1, 2), (2, 3), (3, 1)), ref.SHAPE35[:3])
    with pytest.raises(GraphError):
        build(cyclic, motion, law.Params(), ref.SHAPE35[:3])
    for kw in (
        {"speeds": [1, -1, 1, 1, 1]},
        {"eps_f": 0},
        {"speeds": float("nan")},
        {"feedforward_bandwidth": -1},
        {"gain": 1},
    ):
        with pytest.raises(ValidationError):
            law.Params(**kw)
    # the values' ranges are the parameter model's alone: a scenario names their field
    source, text = resolve("ch3-hierarchical")
    for setting, words in (
        ("law.speeds=[1,-1,1,1,1]", "must be > 0, got -1"),
        ("law.eps_f=0", "must be > 0, got 0"),
        ("law.feedforward_bandwidth=inf", "must be a finite number"),
    ):
        with pytest.raises(ScenarioError, match=words) as err:
            build_scenario(load_scenario(text, source, [setting]), source)
        assert err.value.field.startswith(setting.split("=")[0])
    # the count of speeds and the dimension are the constructor's
    sensor = Sensor(5, spec.bidirectional_edges())
    with pytest.raises(FormationError, match="^law.speeds: need 5 speeds") as err:
        law(sensor, spec.roles(), spec.shape, law.Params(speeds=[1, 2]), GOAL)
    assert err.value.field == "law.speeds"
    with pytest.raises(FormationError, match="^formation.dim: .* 2D only, got 3D") as err:
        law(Sensor(3, spec3.bidirectional_edges()), spec3.roles(), spec3.shape, law.Params(), GOAL)
    assert err.value.field == "formation.dim"


@pytest.mark.parametrize("n,seed", [(10, 3), pytest.param(20, 11, marks=pytest.mark.slow)])
def test_henneberg_mpf(n, seed):
    mpf = henneberg_mpf(n, seed=seed)
    lengths = [np.linalg.norm(mpf.positions[i - 1] - mpf.positions[j - 1]) for i, j in mpf.edges]
    shape = mpf.positions / min(lengths)  # shortest edge 1 = 20 eps_f
    spec = FormationSpec(tuple(mpf.edges), shape)
    rank = {a: k for k, a in enumerate(mpf.roles.order)}
    speeds = [1.0 + 0.25 * rank[a] for a in range(1, n + 1)]
    motion = LeaderMotion(STILL, final_point=shape[0] + np.array([3.0, -2.0]))
    loop, s0, ds = run(spec, shape, H.HierarchicalLaw.Params(speeds=speeds, eps_f=EPS), 8.0, motion)
    x = {"position": s0[0]["position"] + 0.3 * np.random.default_rng(seed).normal(size=(n, 2))}
    deps = check_locality(loop, (x, s0[1]))["dependencies"]  # raises on a non-local read
    # an agent out of its dead zone (||delta_i|| > eps_f) reads exactly itself and its leaders
    y = loop.sensor.measure(0.0, x, jax.random.PRNGKey(0))
    moving = np.flatnonzero(np.linalg.norm(loop.law.deltas(y, s0[1]), axis=1) > EPS) + 1
    assert len(moving) >= 0.8 * n
    for a in moving:
        assert deps[a] == sorted({a, *mpf.roles.followers.get(a, ())})
    r = ds["tracking_error"].values[:, 0]
    assert EPS <= r[-1] <= EPS * (1 + 1e-9)
    err = np.abs(ds["distance_error"].values)
    follower = np.array([i for i, _ in mpf.edges]) - 1
    assert np.all(err <= ds["goal_error"].values[:, follower] + 1e-12)
    assert err[-1].max() <= EPS * (1 + 1e-6)
    assert err.max() < 2 * EPS
