"""Range-only target capture, thesis section 6.2: sigma (6.8), the range dynamics (6.3)-(6.4)
on the unicycle (6.1), the closed-loop angle dynamics (6.12) and Proposition 6.2.1 (i)."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.integrate import solve_ivp

from formationkit.control.range_capture import (
    angle_rate,
    claim_6_11,
    equilibria,
    range_coordinates,
    range_rates,
    sigma,
    steering,
    theta_epsilon,
)
from formationkit.dynamics.unicycle import Unicycle
from formationkit.errors import FormationError

GAMMA, EPS_THETA = 3.0, 0.1  # the thesis's section 6.5


def reference_angle_rate(theta, v_over_d, gamma=GAMMA, eps_theta=EPS_THETA):
    """(6.12) written out by hand in plain Python, case by case as the proof lists them."""
    c = np.cos(theta)
    s = 1 - np.exp(gamma * (c + eps_theta - 1)) if c < 1 - eps_theta else 0.0
    first = 0.0 if c > 0 else (s if c == 0 else 2 * s)  # (1 - sgn(cos)) sigma
    return first + v_over_d * (2 * s + np.sin(theta))


def test_sigma_closed_forms():
    """sigma(x) = 1 - exp(gamma (x + eps_theta - 1)) below 1 - eps_theta, 0 from there (6.8)."""
    assert float(sigma(1 - EPS_THETA, GAMMA, EPS_THETA)) == 0.0  # continuous at the switch
    assert float(sigma(1.0, GAMMA, EPS_THETA)) == 0.0
    assert float(sigma(-1.0, GAMMA, EPS_THETA)) == pytest.approx(1 - np.exp(3 * (0.1 - 2)))
    assert float(sigma(0.0, GAMMA, EPS_THETA)) == pytest.approx(1 - np.exp(-2.7))
    x = np.linspace(-1, 1, 2001)
    s = np.asarray(sigma(x, GAMMA, EPS_THETA))
    assert np.all(np.diff(s) <= 0) and s.min() == 0.0 and s.max() < 1  # decreasing, in [0, 1)


def test_theta_epsilon_of_the_thesis_setting():
    """(6.10) sin(theta_eps) = 2 sigma(cos theta_eps), solved: 0.68766 rad (39.40 deg)."""
    t = theta_epsilon(GAMMA, EPS_THETA)
    assert 0 < t < np.pi / 2
    assert np.sin(t) == pytest.approx(2 * float(sigma(np.cos(t), GAMMA, EPS_THETA)), abs=1e-13)
    # an independent check: the sign of 2 sigma(cos) - sin changes once, at t, on a fine grid
    grid = np.linspace(1e-9, np.pi / 2, 200_001)
    f = 2 * np.asarray(sigma(np.cos(grid), GAMMA, EPS_THETA)) - np.sin(grid)
    changes = np.flatnonzero(np.sign(f[:-1]) != np.sign(f[1:]))
    assert len(changes) == 1 and grid[changes[0]] <= t <= grid[changes[0] + 1]
    assert t == pytest.approx(0.68766, abs=1e-5)


def test_claim_6_11_as_printed_fails_and_the_eps_theta_reading_holds():
    """(6.11) prints cos(theta_eps) < 1 - theta_eps: 0.7727 < 0.3123 is false. Read with
    eps_theta (the equilibrium lies where sigma > 0), 0.7727 < 0.9 holds."""
    c = claim_6_11(GAMMA, EPS_THETA)
    assert c["cos_theta_eps"] == pytest.approx(0.77274, abs=1e-5)
    assert not c["as_printed"]
    assert c["with_eps_theta"]


@settings(max_examples=60, deadline=None)
@given(
    gamma=st.floats(0.5, 30.0),
    eps_theta=st.floats(0.01, 0.6),
)
def test_theta_epsilon_solves_6_10_or_says_why_not(gamma, eps_theta):
    try:
        t = theta_epsilon(gamma, eps_theta)
    except FormationError as err:
        assert "law.gamma" in str(err) and "roots" in str(err)
        # a unique root needs 2 sigma(0) > 1 at pi/2 at least; the others have several roots
        return
    assert 0 < t < np.pi / 2
    assert np.sin(t) == pytest.approx(2 * float(sigma(np.cos(t), gamma, eps_theta)), abs=1e-12)
    assert np.cos(t) < 1 - eps_theta  # sigma > 0 there


def test_no_root_when_2_sigma_0_is_below_1():
    """gamma (1 - eps_theta) = 0.45 < ln 2: 2 sigma(cos) < sin on all of (0, pi/2]."""
    with pytest.raises(FormationError, match=r"law.gamma: .* 0 roots"):
        theta_epsilon(0.5, 0.1)


@pytest.mark.parametrize(
    "gamma, eps_theta, field",
    [(0.0, 0.1, "law.gamma"), (-1, 0.1, "law.gamma"), (3, 0.0, "law.eps_theta"),
     (3, 1.0, "law.eps_theta"), (3, float("nan"), "law.eps_theta")],
)  # fmt: skip
def test_bad_gains_are_refused_with_the_field(gamma, eps_theta, field):
    with pytest.raises(FormationError, match=field):
        theta_epsilon(gamma, eps_theta)


@pytest.mark.parametrize("v_over_d", [0.01, 0.2, 1.0, 10.0])
def test_the_stable_equilibrium_is_at_2pi_minus_theta_eps(v_over_d):
    """Proposition 6.2.1 (i) states the stable equilibrium at theta_eps in (0, pi/2); (6.12)
    is positive on all of (0, pi/2), and its zero is at 2 pi - theta_eps (the proof's 6.b),
    whatever v / d_AT. theta_T = 0 is the other equilibrium, unstable."""
    eq = equilibria(GAMMA, EPS_THETA, v_over_d)
    t = theta_epsilon(GAMMA, EPS_THETA)
    assert eq["unstable"] == [0.0]
    assert len(eq["stable"]) == 1 and eq["stable"][0] == pytest.approx(2 * np.pi - t, abs=1e-12)
    inside = np.linspace(1e-6, np.pi / 2, 1000)
    assert np.all(np.asarray(angle_rate(inside, v_over_d, GAMMA, EPS_THETA)) > 0)


def test_angle_rate_matches_the_hand_written_reference():
    theta = np.linspace(0, 2 * np.pi, 997)
    got = np.asarray(angle_rate(theta, 0.3, GAMMA, EPS_THETA))
    expected = np.array([reference_angle_rate(t, 0.3) for t in theta])
    np.testing.assert_allclose(got, expected, rtol=1e-12, atol=1e-14)


@pytest.mark.parametrize("theta0", [0.05, 1.0, 2.5, 4.0, 5.0, 6.2])
def test_every_start_but_zero_settles_at_2pi_minus_theta_eps(theta0):
    """(6.12) by scipy (v / d_AT = 0.2 held): theta_T(0) != 0 ends at 2 pi - theta_eps."""
    sol = solve_ivp(
        lambda t, th: [reference_angle_rate(th[0], 0.2)],
        (0, 200),
        [theta0],
        rtol=1e-10,
        atol=1e-12,
        max_step=0.05,
    )
    end = sol.y[0, -1] % (2 * np.pi)
    assert end == pytest.approx(2 * np.pi - theta_epsilon(GAMMA, EPS_THETA), abs=1e-6)


def test_range_dynamics_hold_on_the_unicycle():
    """(6.3)-(6.4) against the unicycle (6.1): the derivative of (d_AT, theta_T) along the
    plant's rate (forward-mode autodiff of the geometry) equals range_rates, at random states."""
    plant = Unicycle(1)
    target = jnp.array([20.0, 30.0])
    rng = np.random.default_rng(3)
    for _ in range(50):
        x = {
            "position": jnp.asarray(rng.uniform(-40, 40, (1, 2))),
            "heading": jnp.asarray(rng.uniform(0, 2 * np.pi, 1)),
        }
        u = jnp.asarray([[rng.uniform(0.1, 3), rng.uniform(-2, 2)]])
        dx = plant.rate(0.0, x, u)
        (d, th), (dd, dth) = jax.jvp(
            lambda pos, head: range_coordinates(pos, head, target),
            (x["position"], x["heading"]),
            (dx["position"], dx["heading"]),
        )
        expected = range_rates(d, th, u[:, 0], u[:, 1])
        np.testing.assert_allclose(np.asarray(dd), np.asarray(expected[0]), rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(np.asarray(dth), np.asarray(expected[1]), rtol=1e-12, atol=1e-12)


@settings(max_examples=100, deadline=None)
@given(theta=st.floats(0.0, 2 * np.pi), d=st.floats(0.5, 100.0), v=st.floats(0.1, 5.0))
def test_the_steering_law_in_the_range_dynamics_gives_6_12(theta, d, v):
    """(6.7) with the true range rate d_AT' = -v cos(theta_T) (6.3), put in (6.4), is (6.12)."""
    d_rate = -v * np.cos(theta)
    omega = steering(d, d_rate, v, GAMMA, EPS_THETA)
    _, theta_rate = range_rates(d, theta, v, omega)
    expected = angle_rate(theta, v / d, GAMMA, EPS_THETA)
    assert float(theta_rate) == pytest.approx(float(expected), rel=1e-9, abs=1e-12)
