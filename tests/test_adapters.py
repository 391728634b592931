"""Velocity-input adapters: the near-identity unicycle and the velocity-tracking point mass.

A velocity law (2.1) drives a unicycle (2.3)-(2.5) through the point q_i = p_i + l e_i
ahead of its axle, and a point mass (2.2) through a_i = k_v (u_i - v_i). The unit tests
check the maps against hand computations and closed forms; the scenario tests check that
``ch3-unicycles`` is fig3.6 on unicycles, measure what the offset l changes, and check the
builder's choice (and refusal) of an adapter.
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays
from scipy.integrate import solve_ivp

import formationkit  # noqa: F401  (float64)
from formationkit.dynamics import (
    ACCELERATION,
    UNICYCLE,
    VELOCITY,
    DoubleIntegrator,
    NearIdentityUnicycle,
    Unicycle,
    VelocityTrackingDoubleIntegrator,
)
from formationkit.dynamics.integrators import TrackingParams
from formationkit.dynamics.unicycle import OffsetParams
from formationkit.errors import FormationError, ScenarioError
from formationkit.runner import run_scenario
from formationkit.scenarios import load_scenario, resolve
from formationkit.scenarios.build import build
from formationkit.sim import check_locality


def bounded(limit):
    return st.floats(-limit, limit, allow_nan=False, allow_subnormal=False)


offsets = st.floats(0.01, 2.0)


def along_across(theta):
    """e_i = [cos, sin] and e_i^perp = [-sin, cos] of headings ``theta`` (NumPy)."""
    c, s = np.cos(theta), np.sin(theta)
    return np.stack([c, s], axis=-1), np.stack([-s, c], axis=-1)


def point_velocity(theta, w, l):
    """The inverse map, written out here: q' = v e + l omega e^perp for (v, omega) = ``w``."""
    along, across = along_across(np.asarray(theta))
    w = np.asarray(w)
    return w[:, :1] * along + l * w[:, 1:] * across


def rk4(rate, x, t0, dt, steps):
    """Classical RK4 on a dict state; returns the states at t0, t0 + dt, ... (stacked)."""

    def shift(y, dy, h):
        return jax.tree_util.tree_map(lambda a, b: a + h * b, y, dy)

    def step(carry, k):
        t = t0 + k * dt
        k1 = rate(t, carry)
        k2 = rate(t + dt / 2, shift(carry, k1, dt / 2))
        k3 = rate(t + dt / 2, shift(carry, k2, dt / 2))
        k4 = rate(t + dt, shift(carry, k3, dt))
        nxt = jax.tree_util.tree_map(
            lambda y, a, b, c, d: y + dt / 6 * (a + 2 * b + 2 * c + d), carry, k1, k2, k3, k4
        )
        return nxt, nxt

    _, xs = jax.lax.scan(step, x, jnp.arange(steps))
    return jax.tree_util.tree_map(lambda a, b: jnp.concatenate([a[None], b]), x, xs)


def built(name, overrides=()):
    source, text = resolve(name)
    return build(load_scenario(text, source, list(overrides)), source)


def refusal(name, overrides) -> ScenarioError:
    with pytest.raises(ScenarioError) as info:
        built(name, overrides)
    assert "\n" not in str(info.value)
    return info.value


# --- the near-identity map ----------------------------------------------------------------


@settings(max_examples=50, deadline=None)
@given(
    p=arrays(np.float64, (4, 2), elements=bounded(1e3)),
    theta=arrays(np.float64, (4,), elements=bounded(10.0)),
    u=arrays(np.float64, (4, 2), elements=bounded(100.0)),
    l=offsets,
)
def test_steered_point_moves_exactly_as_commanded(p, theta, u, l):
    plant = NearIdentityUnicycle(Unicycle(4), l)
    x = {"position": jnp.asarray(p), "heading": jnp.asarray(theta)}
    u = jnp.asarray(u)
    dx = plant.rate(0.0, x, u)
    # the wrapped unicycle's rate under the mapped input, eqs. (2.3)-(2.5)
    unicycle_dx = Unicycle(4).rate(0.0, x, plant.unicycle_input(x, u))
    np.testing.assert_array_equal(dx["position"], unicycle_dx["position"])
    np.testing.assert_array_equal(dx["heading"], unicycle_dx["heading"])
    # dq/dt along that rate is u: the single integrator (2.1) for the steered point
    _, dq = jax.jvp(plant.position, (x,), (dx,))
    np.testing.assert_allclose(dq, u, rtol=0, atol=1e-12)
    # the axle moves along its heading only (no side slip)
    side = (
        -jnp.sin(x["heading"]) * dx["position"][:, 0] + jnp.cos(x["heading"]) * dx["position"][:, 1]
    )
    np.testing.assert_allclose(side, 0.0, atol=1e-12)
    # the sensors see q, with the heading
    sensed = plant.sensed(x)
    np.testing.assert_array_equal(sensed["position"], plant.position(x))
    np.testing.assert_array_equal(sensed["heading"], x["heading"])


@settings(max_examples=50, deadline=None)
@given(
    theta=arrays(np.float64, (3,), elements=bounded(10.0)),
    u=arrays(np.float64, (3, 2), elements=bounded(100.0)),
    w=arrays(np.float64, (3, 2), elements=bounded(100.0)),
    l=offsets,
)
def test_map_round_trips(theta, u, w, l):
    plant = NearIdentityUnicycle(Unicycle(3), l)
    x = {"position": jnp.zeros((3, 2)), "heading": jnp.asarray(theta)}
    q_dot = point_velocity(theta, w, l)
    back = np.asarray(plant.unicycle_input(x, jnp.asarray(q_dot)))
    np.testing.assert_allclose(back[:, 0], w[:, 0], rtol=0, atol=1e-12)
    np.testing.assert_allclose(back[:, 1], w[:, 1], rtol=1e-12, atol=1e-12 / l)
    again = point_velocity(theta, plant.unicycle_input(x, jnp.asarray(u)), l)
    np.testing.assert_allclose(again, u, rtol=0, atol=1e-12)
    np.testing.assert_array_equal(
        plant.wrapped_command(x, jnp.asarray(u)), plant.unicycle_input(x, jnp.asarray(u))
    )


def test_unicycle_input_by_hand():
    plant = NearIdentityUnicycle(Unicycle(2), 0.5)
    x = {"position": jnp.zeros((2, 2)), "heading": jnp.array([0.0, math.pi / 2])}
    w = plant.unicycle_input(x, jnp.array([[1.0, 2.0], [1.0, 2.0]]))
    # heading 0: v = u_x = 1, omega = u_y / l = 4; heading pi/2: v = u_y = 2, omega = -u_x / l = -2
    np.testing.assert_allclose(w, [[1.0, 4.0], [2.0, -2.0]], atol=1e-15)


def test_initial_state_is_given_for_the_steered_point():
    l = 0.3
    plant = NearIdentityUnicycle(Unicycle(3), l)
    q0 = np.array([[1.0, 2.0], [-3.0, 0.5], [0.0, 0.0]])
    theta0 = np.array([0.0, math.pi / 2, 3 * math.pi / 4])
    x = plant.initial_state(q0, heading=theta0)
    assert set(x) == {"position", "heading"}
    axle = np.array([[0.7, 2.0], [-3.0, 0.2], [0.3 / math.sqrt(2), -0.3 / math.sqrt(2)]])
    np.testing.assert_allclose(x["position"], axle, atol=1e-15)  # the state holds p
    np.testing.assert_allclose(plant.axle_position(x), axle, atol=1e-15)
    np.testing.assert_allclose(plant.position(x), q0, atol=1e-15)  # sensors see q
    np.testing.assert_allclose(plant.sensed(x)["position"], q0, atol=1e-15)
    np.testing.assert_array_equal(x["heading"], theta0)
    assert plant.velocity(x) is None
    default = plant.initial_state(q0)  # heading 0: axle l behind along x
    np.testing.assert_allclose(default["position"], q0 - [l, 0.0], atol=1e-15)


def test_adapters_declare_a_velocity_input():
    uni = NearIdentityUnicycle(Unicycle(2), 1.0)
    pm = VelocityTrackingDoubleIntegrator(DoubleIntegrator(2, dim=3), 1.0)
    assert uni.input == VELOCITY and uni.plant.input == UNICYCLE
    assert pm.input == VELOCITY and pm.plant.input == ACCELERATION
    assert (uni.input_dim, uni.n_agents, uni.dim) == (2, 2, 2)
    assert (pm.input_dim, pm.n_agents, pm.dim) == (3, 2, 3)
    assert Unicycle(2).adapters() == (NearIdentityUnicycle,)
    assert DoubleIntegrator(2).adapters() == (VelocityTrackingDoubleIntegrator,)
    # the recorded variables: the wrapped plant's and the input it was given
    assert set(uni.variables()) == {"heading", "vehicle_input"}
    assert uni.variables()["vehicle_input"].dims == ("agent", "input")
    assert uni.variables()["vehicle_input"].units == "m/s, rad/s"
    assert uni.coords() == {"input": ["v", "omega"]}
    assert set(pm.variables()) == {"velocity", "vehicle_input"}
    assert pm.variables()["vehicle_input"].dims == ("agent", "axis")
    assert pm.variables()["vehicle_input"].units == "m/s^2"
    assert pm.coords() == {}
    # [plant.adapter] parameters: the defaults of the constructors
    assert NearIdentityUnicycle.wrap(OffsetParams(), Unicycle(2)).offset == 0.1
    assert NearIdentityUnicycle.wrap(OffsetParams(offset=0.3), Unicycle(2)).offset == 0.3
    assert VelocityTrackingDoubleIntegrator.wrap(TrackingParams(), DoubleIntegrator(2)).gain == 5.0
    assert NearIdentityUnicycle(Unicycle(2)).offset == 0.1
    assert VelocityTrackingDoubleIntegrator(DoubleIntegrator(2)).gain == 5.0


def test_records_give_the_vehicle_input():
    plant = NearIdentityUnicycle(Unicycle(2), 0.5)
    x = {"position": jnp.zeros((2, 2)), "heading": jnp.array([0.0, math.pi / 2])}
    u = jnp.array([[1.0, 2.0], [1.0, 2.0]])
    np.testing.assert_allclose(plant.records(x, u)["vehicle_input"], [[1.0, 4.0], [2.0, -2.0]])
    pm = VelocityTrackingDoubleIntegrator(DoubleIntegrator(1), 2.0)
    xv = {"position": jnp.zeros((1, 2)), "velocity": jnp.array([[1.0, -1.0]])}
    np.testing.assert_array_equal(
        pm.records(xv, jnp.array([[3.0, 0.0]]))["vehicle_input"], [[4.0, 2.0]]
    )


# --- closed loop: the steered point tracks a moving target --------------------------------


def test_steered_point_tracks_a_circle_exponentially():
    k, l, dt, t1 = 1.5, 0.4, 1e-3, 5.0
    plant = NearIdentityUnicycle(Unicycle(3), l)
    phase = jnp.array([0.0, 2.0, -1.0])

    def target(t):
        return jnp.stack([jnp.cos(t + phase), jnp.sin(t + phase)], axis=-1)

    def target_rate(t):
        return jnp.stack([-jnp.sin(t + phase), jnp.cos(t + phase)], axis=-1)

    def rate(t, x):
        u = target_rate(t) + k * (target(t) - plant.position(x))
        return plant.rate(t, x, u)

    q0 = np.array([[3.0, -1.0], [0.0, 0.0], [-2.0, 2.5]])
    x0 = plant.initial_state(q0, heading=np.array([0.3, -2.0, 3.0]))
    steps = round(t1 / dt)
    xs = rk4(rate, x0, 0.0, dt, steps)
    ts = dt * np.arange(steps + 1)
    q = jax.vmap(plant.position)(xs)
    p = jax.vmap(plant.axle_position)(xs)
    error = np.asarray(jax.vmap(target)(jnp.asarray(ts)) - q)
    expected = (np.asarray(target(0.0)) - q0)[None] * np.exp(-k * ts)[:, None, None]
    np.testing.assert_allclose(error, expected, rtol=0, atol=1e-6)  # e(t) = e(0) exp(-k t)
    assert np.abs(error[-1]).max() > 1e-3  # not trivially small: the comparison means something
    np.testing.assert_allclose(error[-1], expected[-1], rtol=1e-6)
    np.testing.assert_allclose(np.linalg.norm(q - p, axis=-1), l, rtol=1e-12)
    assert not np.allclose(p, q, atol=0.1)  # the axle is not the steered point


# --- velocity-tracking double integrator --------------------------------------------------


def test_velocity_tracking_matches_the_closed_form():
    gain, n, dim = 2.5, 2, 3
    plant = VelocityTrackingDoubleIntegrator(DoubleIntegrator(n, dim=dim), gain)
    u = jnp.array([[1.0, -2.0, 0.5], [0.0, 3.0, -1.0]])
    p0 = np.array([[0.0, 1.0, 2.0], [-1.0, 0.0, 4.0]])
    v0 = np.array([[-1.0, 0.0, 2.0], [4.0, -3.0, 0.0]])
    x0 = plant.initial_state(p0, v0)
    shape = (n, dim)

    @jax.jit
    def flat_rate(t, y):
        x = {"position": y[: n * dim].reshape(shape), "velocity": y[n * dim :].reshape(shape)}
        dx = plant.rate(t, x, u)
        return jnp.concatenate([dx["position"].ravel(), dx["velocity"].ravel()])

    ts = np.linspace(0.0, 4.0, 41)
    y0 = np.concatenate([np.asarray(x0["position"]).ravel(), np.asarray(x0["velocity"]).ravel()])
    sol = solve_ivp(
        lambda t, y: np.asarray(flat_rate(t, y)),
        (0.0, 4.0),
        y0,
        method="DOP853",
        t_eval=ts,
        rtol=1e-13,
        atol=1e-13,
    )
    assert sol.success
    pos = sol.y[: n * dim].T.reshape(-1, n, dim)
    vel = sol.y[n * dim :].T.reshape(-1, n, dim)
    decay = np.exp(-gain * ts)[:, None, None]
    u = np.asarray(u)
    np.testing.assert_allclose(vel, u + (v0 - u) * decay, rtol=0, atol=1e-8)
    # p(t) = p0 + u t + (v0 - u)(1 - exp(-k t)) / k
    integral = p0 + u * ts[:, None, None] + (v0 - u) * (1 - decay) / gain
    np.testing.assert_allclose(pos, integral, rtol=0, atol=1e-8)


def test_velocity_tracking_state_and_outputs():
    plant = VelocityTrackingDoubleIntegrator(DoubleIntegrator(2), 4.0)
    x = plant.initial_state(np.array([[1.0, 2.0], [3.0, 4.0]]))
    np.testing.assert_array_equal(x["velocity"], np.zeros((2, 2)))  # default v0 = 0
    x = {"position": x["position"], "velocity": jnp.array([[1.0, 0.0], [0.0, -1.0]])}
    np.testing.assert_array_equal(plant.position(x), [[1.0, 2.0], [3.0, 4.0]])
    np.testing.assert_array_equal(plant.velocity(x), [[1.0, 0.0], [0.0, -1.0]])
    dx = plant.rate(0.0, x, jnp.array([[2.0, 1.0], [0.0, 0.0]]))
    np.testing.assert_array_equal(dx["position"], x["velocity"])
    np.testing.assert_array_equal(dx["velocity"], [[4.0, 4.0], [0.0, 4.0]])  # 4 (u - v)


# --- bad input ----------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("value", "shown"),
    [
        (0.0, "0.0"),
        (0, "0.0"),
        (-1.0, "-1.0"),
        (math.nan, "nan"),
        (math.inf, "inf"),
        (-math.inf, "-inf"),
    ],
)
def test_bad_offset_refused(value, shown):
    with pytest.raises(FormationError) as info:
        NearIdentityUnicycle(Unicycle(2), value)
    assert str(info.value) == f"plant.adapter.offset: must be > 0, got {shown}"
    assert info.value.field == "plant.adapter.offset"
    assert info.value.detail == f"must be > 0, got {shown}"


@pytest.mark.parametrize(
    ("value", "shown"), [(0.0, "0.0"), (-2.0, "-2.0"), (math.nan, "nan"), (math.inf, "inf")]
)
def test_bad_gain_refused(value, shown):
    with pytest.raises(FormationError) as info:
        VelocityTrackingDoubleIntegrator(DoubleIntegrator(2), value)
    assert str(info.value) == f"plant.adapter.gain: must be > 0, got {shown}"
    assert info.value.field == "plant.adapter.gain"


def test_other_bad_input_refused():
    field = "plant.adapter.offset"
    with pytest.raises(FormationError, match=rf"^{field}: must be a scalar, got shape \(2,\)$"):
        NearIdentityUnicycle(Unicycle(2), [1.0, 2.0])
    with pytest.raises(FormationError, match=rf"^{field}: must be a number > 0, got 'far'$"):
        NearIdentityUnicycle(Unicycle(2), "far")
    with pytest.raises(FormationError, match=rf"^{field}: must be a number > 0, got None$"):
        NearIdentityUnicycle(Unicycle(2), None)
    plant = NearIdentityUnicycle(Unicycle(2), 1.0)
    with pytest.raises(
        FormationError,
        match=r"^position: expected shape \(2, 2\) for 2 agents in 2D, got \(3, 2\)$",
    ):
        plant.initial_state(np.zeros((3, 2)))
    with pytest.raises(
        FormationError, match=r"^heading: every entry must be finite, got \[0.0, nan\]$"
    ):
        plant.initial_state(np.zeros((2, 2)), heading=[0.0, math.nan])
    with pytest.raises(
        FormationError,
        match=r"^initial.velocities: a unicycle's state is its position and heading, "
        r"it has no velocity$",
    ):
        plant.initial_state(np.zeros((2, 2)), np.zeros((2, 2)))
    pm = VelocityTrackingDoubleIntegrator(DoubleIntegrator(2), 1.0)
    with pytest.raises(
        FormationError,
        match=r"^initial.headings: a double integrator's state is its position and velocity, "
        r"it has no heading$",
    ):
        pm.initial_state(np.zeros((2, 2)), heading=[0.0, 0.0])


# --- transformations ----------------------------------------------------------------------


def test_vmap_over_the_offset():
    uni = Unicycle(2)
    x = {"position": jnp.zeros((2, 2)), "heading": jnp.array([0.0, 1.0])}
    u = jnp.array([[1.0, 2.0], [-1.0, 0.5]])
    ls = jnp.array([0.25, 0.5, 2.0])
    rates = jax.vmap(lambda l: NearIdentityUnicycle(uni, l).rate(0.0, x, u))(ls)
    assert rates["heading"].shape == (3, 2)
    across = -jnp.sin(x["heading"]) * u[:, 0] + jnp.cos(x["heading"]) * u[:, 1]
    np.testing.assert_allclose(rates["heading"], across[None] / ls[:, None], rtol=1e-14)
    assert len({tuple(np.asarray(r).tolist()) for r in rates["heading"]}) == 3
    # the axle speed does not depend on l
    np.testing.assert_allclose(rates["position"], jnp.broadcast_to(rates["position"][0], (3, 2, 2)))
    # a batched module built under vmap carries the three offsets
    batched = jax.vmap(lambda l: NearIdentityUnicycle(uni, l))(ls)
    np.testing.assert_array_equal(batched.offset, ls)
    # and the steered points of one state move with l
    q = jax.vmap(lambda l: NearIdentityUnicycle(uni, l).position(x))(ls)
    e = jnp.stack([jnp.cos(x["heading"]), jnp.sin(x["heading"])], axis=-1)
    np.testing.assert_allclose(q, ls[:, None, None] * e[None], atol=1e-15)


def test_gradient_through_offset_and_gain():
    x = {"position": jnp.zeros((1, 2)), "heading": jnp.array([0.0])}
    u = jnp.array([[0.0, 3.0]])

    def omega(l):
        return NearIdentityUnicycle(Unicycle(1), l).rate(0.0, x, u)["heading"][0]

    np.testing.assert_allclose(jax.grad(omega)(0.5), -3.0 / 0.5**2, rtol=1e-14)  # d(u_y/l)/dl

    def q_x(l):
        return NearIdentityUnicycle(Unicycle(1), l).position(x)[0, 0]

    np.testing.assert_allclose(jax.grad(q_x)(0.5), 1.0, rtol=1e-14)  # dq/dl = e
    xv = {"position": jnp.zeros((1, 2)), "velocity": jnp.array([[1.0, 0.0]])}

    def accel(k):
        plant = VelocityTrackingDoubleIntegrator(DoubleIntegrator(1), k)
        return plant.rate(0.0, xv, jnp.array([[4.0, 0.0]]))["velocity"][0, 0]

    np.testing.assert_allclose(jax.grad(accel)(2.0), 3.0, rtol=1e-14)  # d(k (u - v))/dk


# --- scenarios: ch3-unicycles is fig3.6 on unicycles --------------------------------------


def check_unicycle_records(ds, l):
    """The records of a ch3-unicycles run: q, the axle l behind it, (v, omega) from the map."""
    vi = ds["vehicle_input"]
    assert vi.dims == ("time", "agent", "input")
    assert list(ds["input"].values) == ["v", "omega"]
    assert vi.attrs["units"] == "m/s, rad/s"
    assert ds["axle_position"].dims == ("time", "agent", "axis")
    assert ds["axle_position"].attrs["units"] == "m"
    q, p = ds["position"].values, ds["axle_position"].values
    np.testing.assert_allclose(np.linalg.norm(q - p, axis=-1), l, rtol=0, atol=1e-12)
    along, across = along_across(ds["heading"].values)
    control = ds["control"].values
    np.testing.assert_allclose(vi.values[..., 0], np.sum(along * control, -1), rtol=0, atol=1e-12)
    np.testing.assert_allclose(
        l * vi.values[..., 1], np.sum(across * control, -1), rtol=0, atol=1e-12
    )


@pytest.mark.slow
def test_ch3_unicycles_follows_fig3_6():
    uni = run_scenario("ch3-unicycles").dataset
    point = run_scenario("fig3.6").dataset
    assert uni.sizes["time"] == point.sizes["time"] == 1001
    np.testing.assert_array_equal(uni["time"], point["time"])
    # the steered points obey fig3.6's single integrators from the same start; only RK4's
    # error on the unicycle state (p, theta) differs from its error on p
    gap = float(np.abs(uni["position"] - point["position"]).max())
    errors = float(np.abs(uni["distance_error"] - point["distance_error"]).max())
    print(
        f"ch3-unicycles vs fig3.6: max |q - p_fig3.6| = {gap:.3g} m, distance errors {errors:.3g}"
    )
    assert gap < 1e-7
    assert errors < 1e-7
    assert float(np.abs(point["distance_error"]).max()) > 1e-2  # the errors are not all zero
    check_unicycle_records(uni, 0.1)
    assert float(np.abs(uni["heading"]).max()) > 1.0  # the unicycles turn: the map is exercised


@pytest.fixture(scope="module")
def offset_runs():
    return {
        l: run_scenario(
            "ch3-unicycles", overrides=["simulation.duration=5", f"plant.adapter.offset={l}"]
        ).dataset
        for l in (0.05, 0.1, 0.2)
    }


def test_offset_changes_the_turning_not_the_steered_points(offset_runs):
    """What l changes: omega = e^perp . u / l, where e^perp turns with the heading.

    The steered points (and so the commands) are the same for every l. At the same heading
    omega would scale as 1/l, and it does while the headings have barely turned (the first
    record); but theta' = e^perp . u / l also turns the heading toward the command at a rate
    of order 1/l, which shrinks e^perp . u: over the run max |omega| grows far less than 1/l.
    """
    runs = offset_runs
    for l, ds in runs.items():
        check_unicycle_records(ds, l)
    for l in (0.05, 0.2):
        gap = float(np.abs(runs[l]["position"] - runs[0.1]["position"]).max())
        print(f"l = {l}: max |q_l - q_0.1| = {gap:.3g} m")
        assert gap < 1e-7
    omega = {l: np.abs(ds["vehicle_input"].values[..., 1]) for l, ds in runs.items()}
    peak = {l: float(w.max()) for l, w in omega.items()}
    transverse = {l: l * peak[l] for l in runs}  # max |e^perp . u|, m/s
    first = {l: float(w[1].max()) for l, w in omega.items()}  # t = 0.05 s
    ratios = (peak[0.05] / peak[0.1], peak[0.1] / peak[0.2])
    early = (first[0.05] / first[0.1], first[0.1] / first[0.2])
    for l in runs:
        print(
            f"l = {l}: max |omega| = {peak[l]:.4g} rad/s, max |e^perp . u| = "
            f"{transverse[l]:.4g} m/s, max |omega(0.05 s)| = {first[l]:.4g} rad/s"
        )
    print(f"max |omega| ratios (0.05/0.1, 0.1/0.2): {ratios[0]:.4f}, {ratios[1]:.4f}")
    print(f"max |omega(0.05 s)| ratios: {early[0]:.4f}, {early[1]:.4f}")
    assert float(np.abs(runs[0.1]["heading"].values[1]).max()) < 0.05  # barely turned yet
    for r in early:
        assert abs(r - 2.0) < 0.2  # 1/l at (almost) the same heading
    for r in ratios:
        assert 1.1 < r < 1.6  # a smaller l turns harder, but far less than 1/l over the run
    assert transverse[0.05] < transverse[0.1] < transverse[0.2]  # heading aligns faster


# --- scenarios: the builder picks (or refuses) the adapter -------------------------------


def test_ch3_unicycles_builds_the_near_identity_unicycle():
    b = built("ch3-unicycles")
    plant = b.loop.plant
    assert isinstance(plant, NearIdentityUnicycle)
    assert plant.input == VELOCITY and plant.plant.input == UNICYCLE
    assert float(plant.offset) == 0.1
    q0 = plant.position(b.state0[0])
    np.testing.assert_allclose(q0, built("fig3.6").state0[0]["position"], atol=1e-15)
    assert float(built("ch3-unicycles", ["plant.adapter.offset=0.25"]).loop.plant.offset) == 0.25


def test_adapter_table_refused_where_none_is_needed():
    err = refusal("fig3.6", ["plant.adapter.offset=0.1"])
    assert str(err) == (
        "fig3.6: plant.adapter: plant 'single_integrator' takes the velocity law 'regulation' "
        "commands: it needs no adapter"
    )
    assert err.field == "plant.adapter"


def test_unknown_adapter_field_refused():
    err = refusal("ch3-unicycles", ["plant.adapter.offsett=0.1"])
    assert (
        str(err) == "ch3-unicycles: plant.adapter.offsett: unknown field (did you mean 'offset'?)"
    )
    assert err.field == "plant.adapter.offsett"
    err = refusal("fig3.6", ["plant.model=double_integrator", "plant.adapter.offset=0.1"])
    assert err.field == "plant.adapter.offset"  # the point mass's adapter takes a gain


@pytest.mark.parametrize(("value", "shown"), [("0", "0"), ("-1", "-1")])
def test_bad_scenario_offset_refused(value, shown):
    err = refusal("ch3-unicycles", [f"plant.adapter.offset={value}"])
    assert err.field == "plant.adapter.offset"
    assert str(err).startswith("ch3-unicycles: plant.adapter.offset: ")


def test_velocity_law_on_double_integrators():
    b = built("fig3.6", ["plant.model=double_integrator"])
    plant = b.loop.plant
    assert isinstance(plant, VelocityTrackingDoubleIntegrator)
    assert plant.input == VELOCITY and plant.plant.input == ACCELERATION
    assert float(plant.gain) == 5.0
    assert (
        float(
            built(
                "fig3.6", ["plant.model=double_integrator", "plant.adapter.gain=2"]
            ).loop.plant.gain
        )
        == 2.0
    )
    ds = run_scenario(
        "fig3.6", overrides=["plant.model=double_integrator", "simulation.duration=10"]
    ).dataset
    assert ds["vehicle_input"].dims == ("time", "agent", "axis")
    assert ds["vehicle_input"].attrs["units"] == "m/s^2"
    np.testing.assert_allclose(
        ds["vehicle_input"], 5.0 * (ds["control"] - ds["velocity"]), rtol=0, atol=1e-12
    )
    worst = float(np.abs(ds["distance_error"]).max())
    print(f"fig3.6 on double integrators (gain 5), 10 s: max |distance error| = {worst:.4g} m")
    assert np.isfinite(worst) and worst < 0.5


def test_acceleration_law_on_unicycles_refused():
    err = refusal("ch3-cfsfc", ["plant.model=unicycle"])
    assert err.field == "plant.model"
    assert str(err) == (
        "ch3-cfsfc: plant.model: law 'cfsfc' commands acceleration; plant 'unicycle' takes "
        "unicycle (v, omega), and has no adapter from it"
    )


def test_ch3_unicycles_loop_is_local():
    b = built("ch3-unicycles")
    result = check_locality(b.loop, b.state0)
    assert result["max_violation"] == 0.0
    # away from the start, with turned headings and a moving reference
    x0, z0 = b.state0
    x = {
        "position": x0["position"]
        + jnp.array([[0.1, -0.2], [0.3, 0.0], [0.0, 0.2], [-0.1, 0.1], [0.2, 0.2]]),
        "heading": jnp.array([0.3, -1.0, 2.0, 0.5, -2.5]),
    }
    assert check_locality(b.loop, (x, z0), t=1.3)["max_violation"] <= 1e-12
