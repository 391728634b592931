"""Brunovsky plant (4.22) and Assumption 4.2.1: closed-form polynomials, the r = 2 special case
(the double integrator (2.2)), the thesis's own beta matrices, and every construction error.
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import formationkit  # noqa: F401  (float64)
from formationkit.dynamics import DoubleIntegrator
from formationkit.dynamics.brunovsky import BetaBounds, Brunovsky, check_assumption_4_2_1
from formationkit.dynamics.plant import ANY_DERIVATIVE
from formationkit.errors import FormationError
from formationkit.sensing import Sensor
from formationkit.sim import ClosedLoop, simulate
from formationkit.sim.solvers import RK4
from tests.laws import BareLaw

BETA_FIG42 = [[0.8, 0.1, 0.3], [0.03, 2, 0.5], [0.08, 0.2, 1]]
BETA_FIG45 = [[0.8, 0.5], [0.5, 1.5]]
BETA_HAT0_FIG45 = [[0.75, 0.45], [0.02, 1.2]]
BETA_HAT0_FIG42 = [[0.9, 0.15, 0.25], [0.02, 2.2, 0.5], [0.1, 0.17, 1.1]]


class ConstantInput(BareLaw):
    """u_i = constant, agent by agent."""

    input = ANY_DERIVATIVE

    u: jax.Array

    def __init__(self, u):
        self.u = jnp.asarray(u, dtype=float)
        self.n_agents = self.u.shape[0]

    def command(self, t, y, z):
        return self.u


class Damping(BareLaw):
    """u_i = -k p_i - g v_i from own measurements (a stable loop for a double integrator)."""

    input = ANY_DERIVATIVE

    k: jax.Array
    g: jax.Array

    def __init__(self, n, k=2.0, g=1.5):
        self.n_agents = n
        self.k, self.g = jnp.asarray(k), jnp.asarray(g)

    def command(self, t, y, z):
        return -self.k * y.own_position - self.g * y.own_velocity


def _run(plant, law, x0, t1=2.0, dt=0.01, sensor=None):
    sensor = Sensor(plant.n_agents) if sensor is None else sensor
    loop = ClosedLoop(plant, sensor, law)
    return simulate(loop, loop.initial_state(x0), t1, dt, solver=RK4())


@pytest.mark.parametrize("order", [2, 3])
def test_constant_input_gives_the_polynomial(order):
    """p(t) = sum_k x_k(0) t^(k-1)/(k-1)! + (alpha + beta u) t^r / r! (rk4 is exact here)."""
    rng = np.random.default_rng(order)
    n, m = 3, 3
    beta = np.stack(
        [np.diag([1.5, -2.0, 1.0]) + 0.1 * rng.uniform(-1, 1, (m, m)) for _ in range(n)]
    )
    alpha = [[0.3, -0.2, 0.1], [0.0, 0.5, -1.0], [1.0, 1.0, 1.0]]
    u = rng.normal(size=(n, m))
    x0 = {f"k{k}": rng.normal(size=(n, m)) for k in range(1, order + 1)}
    plant = Brunovsky(n, order, m, alpha, beta)
    extra = {f"x{k}": x0[f"k{k}"] for k in range(3, order + 1)}
    state0 = plant.initial_state(x0["k1"], x0["k2"], **extra)
    traj = _run(plant, ConstantInput(u), state0, t1=2.0, dt=0.01)
    t = traj.time[:, None, None]
    top = np.asarray(alpha) + np.einsum("nij,nj->ni", beta, u)
    expected = sum(x0[f"k{k}"] * t ** (k - 1) / math.factorial(k - 1) for k in range(1, order + 1))
    expected = expected + top * t**order / math.factorial(order)
    np.testing.assert_allclose(traj["position"], expected, rtol=1e-10, atol=1e-10)
    if order == 3:
        np.testing.assert_allclose(traj["x3"][-1], x0["k3"] + top * 2.0, rtol=1e-10, atol=1e-10)
        assert traj.dims["position"] == ("agent", "axis")


def test_time_varying_alpha_from_an_expression():
    """alpha = cos(t), beta = 1, u = 0, r = 2: v = v0 + sin t, p = p0 + v0 t + 1 - cos t."""
    plant = Brunovsky(1, 2, 1, ["cos(t)"])
    traj = _run(plant, ConstantInput([[0.0]]), plant.initial_state([[1.0]], [[0.5]]), 3.0, 0.001)
    t = traj.time
    np.testing.assert_allclose(traj["velocity"][:, 0, 0], 0.5 + np.sin(t), atol=1e-10)
    np.testing.assert_allclose(traj["position"][:, 0, 0], 1 + 0.5 * t + 1 - np.cos(t), atol=1e-10)


def test_per_agent_alpha_and_beta():
    plant = Brunovsky(2, 2, 2, [["1", "2*t"], [0.5, "-t"]], [np.eye(2), [[2.0, 1.0], [0.0, -3.0]]])
    x = plant.initial_state(np.zeros((2, 2)))
    d = plant.rate(2.0, x, jnp.ones((2, 2)))
    np.testing.assert_allclose(d["velocity"], [[2.0, 5.0], [3.5, -5.0]])
    assert len(plant.expressions) == 4


def test_order_two_identity_is_the_double_integrator():
    """Brunovsky(r = 2, alpha = 0, beta = I) and DoubleIntegrator give the same closed loop."""
    rng = np.random.default_rng(7)
    p0, v0 = rng.normal(size=(4, 2)), rng.normal(size=(4, 2))
    sensor = Sensor(4, own_velocity=True)
    runs = []
    for plant in (Brunovsky(4, 2, 2), DoubleIntegrator(4, 2)):
        runs.append(_run(plant, Damping(4), plant.initial_state(p0, v0), 3.0, 0.01, sensor))
    np.testing.assert_allclose(runs[0]["position"], runs[1]["position"], rtol=0, atol=1e-14)
    np.testing.assert_allclose(runs[0]["velocity"], runs[1]["velocity"], rtol=0, atol=1e-14)
    assert set(runs[0].data) == set(runs[1].data)
    # and the loop really moved: the damped oscillator decays from |p0| ~ 1
    assert np.abs(runs[0]["position"][-1]).max() < 0.5 * np.abs(p0).max()


def test_the_thesis_betas_satisfy_assumption_i():
    """Facts: each row of the section 4.5 matrices is strictly diagonally dominant."""
    for beta in (BETA_FIG42, BETA_FIG45, BETA_HAT0_FIG45, BETA_HAT0_FIG42):
        b = np.asarray(beta)
        margin = np.abs(np.diag(b)) - (np.abs(b).sum(axis=1) - np.abs(np.diag(b)))
        assert np.all(margin > 0)
        check_assumption_4_2_1(beta)
    b = np.asarray(BETA_FIG42)
    np.testing.assert_allclose(np.abs(b).sum(1) - np.diag(b), [0.4, 0.53, 0.28])
    # (ii) with M_1 = the diagonal: M_2 = M_1 / 2 - eps = [0.4, 1, 0.5] - eps bounds the rest
    check_assumption_4_2_1(BETA_FIG42, BetaBounds(m1=[0.8, 2.0, 1.0]), diag_signs=[1, 1, 1])
    Brunovsky(3, 2, 3, beta=BETA_FIG42, bounds={"m1": [0.8, 2.0, 1.0]})
    Brunovsky(
        3,
        2,
        3,
        ["0.1*cos(0.1*t)", "0.2*cos(0.05*t)", "0.2*cos(0.05*t)"],
        BETA_FIG42,
        alpha_bounds=(0.31, 0.02),
    )


ERRORS = [
    (
        dict(beta=[[0.8, 0.1, 0.9], [0, 1, 0], [0, 0, 1]]),
        "beta: row 1 is not diagonally dominant: |beta_11| = 0.8 <= 0.1 + 0.9 "
        "(Assumption 4.2.1 (i))",
    ),
    (
        dict(beta=[np.eye(3), [[1, 0, 0], [0.3, 0.5, 0.2], [0, 0, 1]], np.eye(3)]),
        "beta[2]: row 2 is not diagonally dominant: |beta_22| = 0.5 <= 0.3 + 0.2 "
        "(Assumption 4.2.1 (i))",
    ),
    (
        dict(beta=[[1, 0, 0], [0, 0, 0], [0, 0, 1]]),
        "beta: beta_22 = 0, the diagonal must be nonzero",
    ),
    (dict(beta=np.eye(2)), "beta: expected (3, 3) matrices for dim = 3"),
    (dict(beta=np.ones((2, 3, 3))), "beta: expected one matrix per agent (3), got 2"),
    (dict(beta=[[1, 0, 0], [0, np.nan, 0], [0, 0, 1]]), "beta: entry (2, 2) is not finite"),
    (
        dict(beta=[[1, 0, 0], [0, -2, 0], [0, 0, 1]], diag_signs=[1, 1, 1]),
        "beta: beta_22 = -2 has not the known sign +1",
    ),
    (
        dict(beta=BETA_FIG42, bounds=BetaBounds(m1=[0.9, 2.0, 1.0])),
        "beta: |beta_11| = 0.8 < M_1,1 = 0.9 (Assumption 4.2.1 (ii))",
    ),
    (
        dict(beta=BETA_FIG42, bounds=BetaBounds(m1=[0.8, 0.9, 1.0])),
        "beta: |beta_23| = 0.5 > M_2,2 = 0.449999 (Assumption 4.2.1 (ii))",
    ),
    (
        dict(beta=BETA_FIG42, bounds=BetaBounds(m1=0.5, m2=0.25)),
        "beta: |beta_13| = 0.3 > M_1,2 = 0.25",
    ),
    (dict(alpha=["__import__('os')", 0, 0]), "alpha[1]: invalid expression"),
    (dict(alpha=["t.real", 0, 0]), "alpha[1]: invalid expression"),
    (dict(alpha=[0, 0]), "alpha: expected 3 entries (one per axis), got 2"),
    (dict(alpha=[[0, 0, 0]] * 2), "alpha: expected one list per agent (3), got 2"),
    (dict(alpha=["2*cos(t)", 0, 0], alpha_bounds=(1.0, 5.0)), "alpha: ||alpha(t)|| = 2 > c1 = 1"),
    (
        dict(alpha=[[0, 0, 0], [0, 0, 0], ["sin(3*t)", 0, 0]], alpha_bounds=(1.5, 1.0)),
        "alpha[3]: ||alpha'(t)|| = 3 > c2 = 1 at t = ",
    ),
    (dict(order=1), "order: must be an integer >= 2"),
    (dict(dim=4), "dim: must be one of (1, 2, 3)"),
]


@pytest.mark.parametrize(("kwargs", "message"), ERRORS)
def test_assumption_breaches_are_one_line_errors(kwargs, message):
    args = {"n_agents": 3, "order": 2, "dim": 3} | kwargs
    with pytest.raises(FormationError) as info:
        Brunovsky(**args)
    text = str(info.value)
    assert message in text
    assert "\n" not in text


def test_initial_state_errors():
    plant = Brunovsky(2, 3, 2)
    x = plant.initial_state(np.zeros((2, 2)), x3=np.ones((2, 2)))
    assert set(x) == {"position", "velocity", "x3"}
    np.testing.assert_array_equal(x["velocity"], 0.0)
    with pytest.raises(FormationError, match=r"^x4: not a state of a chain of order 3"):
        plant.initial_state(np.zeros((2, 2)), x4=np.ones((2, 2)))
    with pytest.raises(FormationError, match=r"^x3: expected shape \(2, 2\)"):
        plant.initial_state(np.zeros((2, 2)), x3=np.ones(3))
    with pytest.raises(FormationError, match=r"^bounds.m1: must be > 0"):
        check_assumption_4_2_1(np.eye(2), {"m1": [1.0, -1.0]})


def test_higher_chain_states_are_labelled_by_agent_and_axis():
    plant = Brunovsky(2, order=4, dim=2, alpha=["1", "0"])
    x0 = plant.initial_state(jnp.zeros((2, 2)))
    ds = _run(plant, ConstantInput(jnp.zeros((2, 2))), x0, t1=1.0, dt=0.1).to_dataset()
    for name in ("x3", "x4"):
        assert ds[name].dims == ("time", "agent", "axis")
    # x4' = alpha = [1, 0]: x4(1) = [1, 0] and x3(1) = [1/2, 0] for every agent
    np.testing.assert_allclose(ds["x4"].values[-1], [[1.0, 0.0]] * 2, atol=1e-12)
    np.testing.assert_allclose(ds["x3"].values[-1], [[0.5, 0.0]] * 2, atol=1e-12)
