"""Agent models: single and double integrators (2.1)-(2.2), the unicycle (2.3)-(2.5)."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

import formationkit  # noqa: F401  (float64)
from formationkit.dynamics import DoubleIntegrator, SingleIntegrator, Unicycle
from formationkit.dynamics.plant import UNICYCLE
from formationkit.errors import FormationError
from formationkit.sensing import Sensor
from formationkit.sim import ClosedLoop, simulate
from tests.laws import BareLaw

finite = st.floats(-1e3, 1e3, allow_nan=False, allow_subnormal=False)  # XLA flushes subnormals


@settings(max_examples=25, deadline=None)
@given(p=arrays(np.float64, (3, 2), elements=finite), u=arrays(np.float64, (3, 2), elements=finite))
def test_single_integrator_rate(p, u):
    plant = SingleIntegrator(3)
    x = plant.initial_state(p)
    assert set(x) == {"position"}
    dx = plant.rate(0.0, x, jnp.asarray(u))
    assert set(dx) == {"position"}
    np.testing.assert_array_equal(dx["position"], u)  # p' = u
    np.testing.assert_array_equal(plant.position(x), p)
    assert plant.velocity(x) is None
    assert plant.input_dim == 2


@settings(max_examples=25, deadline=None)
@given(
    p=arrays(np.float64, (2, 3), elements=finite),
    v=arrays(np.float64, (2, 3), elements=finite),
    u=arrays(np.float64, (2, 3), elements=finite),
)
def test_double_integrator_rate(p, v, u):
    plant = DoubleIntegrator(2, dim=3)
    x = plant.initial_state(p, v)
    dx = plant.rate(0.0, x, jnp.asarray(u))
    np.testing.assert_array_equal(dx["position"], v)  # p' = v
    np.testing.assert_array_equal(dx["velocity"], u)  # v' = u
    np.testing.assert_array_equal(plant.velocity(x), v)
    assert plant.input_dim == 3


def test_double_integrator_default_velocity_is_zero():
    x = DoubleIntegrator(3).initial_state(np.ones((3, 2)))
    np.testing.assert_array_equal(x["velocity"], np.zeros((3, 2)))
    assert x["position"].dtype == jnp.float64


@settings(max_examples=25, deadline=None)
@given(
    theta=arrays(np.float64, (4,), elements=st.floats(-10, 10)),
    v=arrays(np.float64, (4,), elements=finite),
    w=arrays(np.float64, (4,), elements=finite),
)
def test_unicycle_rate(theta, v, w):
    plant = Unicycle(4)
    x = plant.initial_state(np.zeros((4, 2)), heading=theta)
    dx = plant.rate(0.0, x, jnp.stack([jnp.asarray(v), jnp.asarray(w)], axis=-1))
    expected = np.stack([v * np.cos(theta), v * np.sin(theta)], axis=-1)  # eqs. (2.3)-(2.4)
    np.testing.assert_allclose(dx["position"], expected, rtol=1e-14, atol=1e-12)
    np.testing.assert_array_equal(dx["heading"], w)  # eq. (2.5)
    assert plant.input_dim == 2 and plant.dim == 2


class ConstantInput(BareLaw):
    """u_i = (v_i, omega_i), constant."""

    input = UNICYCLE

    v: jax.Array
    w: jax.Array

    def __init__(self, v, w):
        self.n_agents = len(v)
        self.v, self.w = jnp.asarray(v, dtype=float), jnp.asarray(w, dtype=float)

    def command(self, t, y, z):
        return jnp.stack([self.v, self.w], axis=-1)


def test_unicycle_circles_closed_form():
    """Constant v, omega: a circle of radius v/omega about c = p0 + (v/omega)(-sin th0, cos th0)."""
    v = np.array([1.0, 2.0, 0.5, 1.5])
    w = np.array([0.5, -1.0, 2.0, 0.0])  # the last one drives straight
    th0 = np.array([0.0, 1.0, -2.0, 0.7])
    p0 = np.array([[0.0, 0.0], [1.0, 2.0], [-3.0, 1.0], [2.0, -1.0]])
    sensor = Sensor(4, (), own_position=False, relative_position=False, distance=False)
    loop = ClosedLoop(Unicycle(4), sensor, ConstantInput(v, w))
    x0 = loop.plant.initial_state(p0, heading=th0)
    tr = simulate(loop, loop.initial_state(x0), 4 * np.pi, np.pi / 200, save_dt=np.pi / 20)
    t = tr.time[:, None]
    theta = th0 + w * t
    rho = v / np.where(w != 0, w, 1.0)
    x = np.where(
        w != 0, p0[:, 0] + rho * (np.sin(theta) - np.sin(th0)), p0[:, 0] + v * t * np.cos(th0)
    )
    y = np.where(
        w != 0, p0[:, 1] - rho * (np.cos(theta) - np.cos(th0)), p0[:, 1] + v * t * np.sin(th0)
    )
    np.testing.assert_allclose(tr["heading"], theta, atol=1e-12)
    err = np.abs(tr["position"] - np.stack([x, y], axis=-1)).max()
    print("unicycle rk4 error", err)
    assert err < 1e-7
    k = w != 0
    rho = v[k] / w[k]
    centre = p0[k] + rho[:, None] * np.stack([-np.sin(th0[k]), np.cos(th0[k])], -1)
    radius = np.linalg.norm(tr["position"][:, k] - centre, axis=-1)
    np.testing.assert_allclose(radius, np.broadcast_to(np.abs(rho), radius.shape), atol=1e-7)
    np.testing.assert_allclose(tr["control"][0], np.stack([v, w], -1))


@pytest.mark.parametrize(
    ("make", "match"),
    [
        (lambda: SingleIntegrator(0), r"^n_agents: must be an integer >= 1, got 0$"),
        (lambda: SingleIntegrator(-2), r"^n_agents: "),
        (lambda: SingleIntegrator(2.5), r"^n_agents: .*2\.5"),
        (lambda: SingleIntegrator(True), r"^n_agents: "),
        (lambda: SingleIntegrator("3"), r"^n_agents: "),
        (lambda: SingleIntegrator(3, dim=4), r"^dim: must be one of \(1, 2, 3\), got 4$"),
        (lambda: DoubleIntegrator(3, dim=0), r"^dim: "),
        (lambda: DoubleIntegrator(3, dim=2.0), r"^dim: "),
        (lambda: DoubleIntegrator(0), r"^n_agents: "),
        (lambda: Unicycle(0), r"^n_agents: "),
    ],
)
def test_bad_sizes(make, match):
    with pytest.raises(FormationError, match=match):
        make()


@pytest.mark.parametrize(
    ("make", "match"),
    [
        (
            lambda: SingleIntegrator(3).initial_state(np.zeros((2, 2))),
            r"^position: expected shape \(3, 2\).*got \(2, 2\)$",
        ),
        (lambda: SingleIntegrator(3).initial_state(np.zeros(6)), r"^position: expected shape"),
        (
            lambda: SingleIntegrator(2).initial_state([[0, 0], [np.nan, 1]]),
            r"^position: every entry must be finite",
        ),
        (
            lambda: SingleIntegrator(2).initial_state([[0, 0], [np.inf, 1]]),
            r"^position: every entry must be finite",
        ),
        (
            lambda: SingleIntegrator(2).initial_state(np.zeros((2, 2)), np.zeros((2, 2))),
            r"^initial.velocities: a single integrator's state is its position only",
        ),
        (
            lambda: DoubleIntegrator(2).initial_state(np.zeros((2, 2)), np.zeros((2, 3))),
            r"^velocity: expected shape",
        ),
        (
            lambda: DoubleIntegrator(2).initial_state(np.zeros((2, 2)), [[0, 0], [0, np.nan]]),
            r"^velocity: every entry",
        ),
        (
            lambda: Unicycle(2).initial_state(np.zeros((2, 3))),
            r"^position: expected shape \(2, 2\)",
        ),
        (
            lambda: Unicycle(2).initial_state(np.zeros((2, 2)), heading=np.zeros(3)),
            r"^heading: expected shape \(2,\)",
        ),
        (
            lambda: Unicycle(2).initial_state(np.zeros((2, 2)), heading=[0.0, np.nan]),
            r"^heading: every entry",
        ),
        (
            lambda: Unicycle(2).initial_state(np.zeros((2, 2)), velocity=np.zeros((2, 2))),
            r"^initial.velocities: a unicycle's state is its position and heading",
        ),
    ],
)
def test_bad_initial_states(make, match):
    with pytest.raises(FormationError, match=match) as info:
        make()
    assert "\n" not in str(info.value)


def test_unicycle_default_heading():
    x = Unicycle(3).initial_state(np.ones((3, 2)))
    np.testing.assert_array_equal(x["heading"], np.zeros(3))
    assert Unicycle(3).velocity(x) is None
