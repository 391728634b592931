"""The speed-profile laws (3.35)-(3.39) of thesis section 3.6.2: leader and first follower."""

from __future__ import annotations

from functools import partial

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from pydantic import ValidationError
from scipy.integrate import solve_ivp

import formationkit  # noqa: F401  (float64)
from formationkit.control import speed_profile as S
from formationkit.control.problems import FormationProblem
from formationkit.control.setup import FormationSpec, InitialState, LeaderMotion
from formationkit.errors import FormationError, ScenarioError
from formationkit.graphs import henneberg_mpf
from formationkit.references import Reference
from formationkit.scenarios import load_scenario, resolve
from formationkit.scenarios.build import build as build_scenario
from formationkit.scenarios.build import compose
from formationkit.sensing import Sensor
from formationkit.sim import check_locality, simulate
from tests.reference import speed_profile_ode as ref

SHAPE = np.array([[0.0, 0.0], [-1.0, 0.0]])  # r_12* = [1, 0]: the follower 1 behind the leader
GOAL = np.array([30.0, 0.0])
STILL = Reference.from_strings(["0", "0"])
LAW = S.SpeedProfileLaw
PARAMS = LAW.Params(vbar_1=1.0, alpha_2=0.1, sigma=1.0, eps_f=0.05)
KW = dict(goal=GOAL, r12_star=SHAPE[0] - SHAPE[1], vbar_1=1.0, alpha_2=0.1, sigma=1.0, eps=0.05)


def build(p0, params=PARAMS, edges=((2, 1),), shape=SHAPE, goal=GOAL):
    spec = FormationSpec(edges, shape)
    motion = LeaderMotion(STILL, final_point=goal)
    return compose(LAW, FormationProblem(spec, motion, InitialState(np.asarray(p0))), params)


def test_backward_function_is_eq_3_35():
    r = jnp.array([0.0, 0.5, 1.0, 2.0])
    np.testing.assert_allclose(
        S.backward_function(r, 0.5), np.exp(-np.array([0, 0.5, 2, 8])), rtol=1e-15
    )


def test_directions_and_speeds_at_a_state():
    p0 = np.array([[0.0, 0.0], [-1.0, -0.5]])  # follower 0.5 below its desired point [-1, 0]
    loop, s0 = build(p0)
    y = loop.sensor.measure(0.0, s0[0], jax.random.PRNGKey(0))
    u = np.asarray(loop.law.command(0.0, y, s0[1]))
    f = np.exp(-0.25 / 2)
    # the leader heads for its goal at vbar_1 f_12; the follower straight up to p_1 - r_12*
    np.testing.assert_allclose(u[0], [f, 0.0], rtol=1e-14)
    np.testing.assert_allclose(u[1], [0.0, 1.0 + (1 - f) * 0.1], rtol=1e-14)


@pytest.fixture(scope="module")
def far_start():
    loop, s0 = build(np.array([[0.0, 0.0], [-3.0, -2.0]]))
    return loop, s0, simulate(loop, s0, 40.0, 0.005, save_dt=0.05).to_dataset()


def test_agrees_with_solve_ivp(far_start):
    _, s0, ds = far_start
    t = ds["time"].values
    y0 = np.asarray(s0[0]["position"]).ravel()
    sol = solve_ivp(
        partial(ref.rhs, **KW), (0, t[-1]), y0, t_eval=t, rtol=1e-10, atol=1e-12, method="DOP853"
    )
    # RK4 is 2nd order across the kinks of gamma (slope 1/eps_f = 20); a wrong law is off by eps_f
    assert np.abs(ds["position"].values - sol.y.T.reshape(len(t), 2, 2)).max() < 5e-5
    k = len(t) // 3
    s1, s2, f, *_ = ref.speeds(*sol.y[:, k].reshape(2, 2), **KW)
    np.testing.assert_allclose(
        [ds["s_1"].values[k], ds["s_2"].values[k], ds["f_12"].values[k]], [s1, s2, f], atol=1e-5
    )


def test_locality_and_finite_jacobian(far_start):
    loop, s0, _ = far_start
    assert check_locality(loop, s0)["dependencies"] == {1: [1, 2], 2: [1, 2]}
    # in the shape, f_12'(0) = 0 and the follower sits in its dead zone; the Jacobian stays finite
    x = {"position": jnp.asarray(SHAPE)}
    sensor = loop.sensor.noise_free()
    jac = jax.jit(
        jax.jacfwd(
            lambda xx: loop.law.command(0.0, sensor.measure(0.0, xx, jax.random.PRNGKey(0)), {})
        )
    )(x)
    assert np.all(np.isfinite(jac["position"]))
    assert check_locality(loop, (x, {}))["dependencies"] == {1: [1], 2: []}


def test_speeds_stay_below_their_bounds(far_start):
    _, _, ds = far_start
    assert np.all(ds["s_1"].values <= 1.0 + 1e-15)  # 0 <= s_i <= vbar_i (3.36)
    assert np.all(ds["s_2"].values <= 1.1 + 1e-15)  # vbar_2 = vbar_1 + alpha_2
    speed = np.linalg.norm(ds["control"].values, axis=-1)
    np.testing.assert_allclose(
        speed, np.stack([ds["s_1"].values, ds["s_2"].values], axis=1), atol=1e-14
    )
    # the leader waits: at the start it moves at f_12 = exp(-8 / 2) of its top speed
    assert ds["s_1"].values[0] == pytest.approx(np.exp(-4.0), rel=1e-12)


def test_bad_input():
    spec3 = np.array([[0.0, 0.0], [-1.0, 0.0], [-0.5, -1.0]])
    with pytest.raises(FormationError, match="^formation.edges: the speed-profile law") as err:
        build(spec3, edges=((2, 1), (3, 1), (3, 2)), shape=spec3)
    assert err.value.field == "formation.edges"
    mpf = henneberg_mpf(10, seed=1)
    with pytest.raises(FormationError, match="^formation.edges"):
        spec = FormationSpec(tuple(mpf.edges), mpf.positions)
        motion = LeaderMotion(STILL, final_point=GOAL)
        compose(LAW, FormationProblem(spec, motion, InitialState(mpf.positions)), PARAMS)
    pair = FormationSpec(((2, 1),), SHAPE)
    with pytest.raises(FormationError, match="^reference.waypoints") as err:
        motion = LeaderMotion(STILL, final_point=GOAL, waypoints=(GOAL,))
        compose(LAW, FormationProblem(pair, motion, InitialState(SHAPE)), PARAMS)
    assert err.value.field == "reference.waypoints"
    with pytest.raises(FormationError, match="^reference.final_point") as err:
        compose(LAW, FormationProblem(pair, LeaderMotion(STILL), InitialState(SHAPE)), PARAMS)
    assert err.value.field == "reference.final_point"
    for kw in ({"alpha_2": 0}, {"sigma": -1}, {"vbar_1": float("inf")}, {"eps_f": 0}, {"beta": 1}):
        with pytest.raises(ValidationError):
            LAW.Params(**kw)
    # the values' ranges are the parameter model's alone: a scenario names their field
    source, text = resolve("ch3-speed-profile")
    for setting, words in (
        ("law.vbar_1=0", "must be > 0, got 0"),
        ("law.alpha_2=-0.1", "must be > 0, got -0.1"),
        ("law.sigma=inf", "must be a finite number"),
        ("law.eps_f=0", "must be > 0, got 0"),
    ):
        with pytest.raises(ScenarioError, match=words) as err:
            build_scenario(load_scenario(text, source, [setting]), source)
        assert err.value.field == setting.split("=")[0]
    # N = 2 is the constructor's: three agents with one constraint edge between two of them
    lone = FormationSpec(((2, 1),), np.array([[0.0, 0.0], [-1.0, 0.0], [-2.0, 0.0]]))
    with pytest.raises(FormationError, match="^formation.edges: .* two-agent law.*N = 3") as err:
        motion = LeaderMotion(STILL, final_point=GOAL)
        compose(LAW, FormationProblem(lone, motion, InitialState(lone.shape)), PARAMS)
    assert err.value.field == "formation.edges"
    with pytest.raises(FormationError, match="^formation.edges: .* got N = 3"):
        LAW(Sensor(3, [(1, 2), (2, 1)]), 1, 2, SHAPE[0] - SHAPE[1], GOAL, PARAMS)


def test_goal_time_takes_the_reference_end_point():
    spec = FormationSpec(((2, 1),), SHAPE)
    motion = LeaderMotion(Reference.from_strings(["t", "2"]))
    problem = FormationProblem(spec, motion, InitialState(SHAPE))
    loop, _ = compose(LAW, problem, LAW.Params(goal_time=5.0))
    np.testing.assert_allclose(loop.law.goal, [5.0, 2.0])
