"""The crazyflie plant's attitude update, :func:`formationkit.dynamics.rotations.rotvec_quaternion`:
jax's ``Rotation.from_rotvec`` to the bit, with forward-mode derivatives finite at a zero rotation
(where ``from_rotvec``'s are NaN), so ``jax.jvp`` and ``jacfwd`` through the plant agree with
reverse mode and with finite differences."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

pytest.importorskip("crazyflow")

import jax.scipy.spatial.transform  # noqa: E402  (the lazy loader does not load it)

from formationkit.dynamics.crazyflie import Crazyflie  # noqa: E402
from formationkit.dynamics.rotations import rotvec_quaternion, zeroed_tiny  # noqa: E402

Rotation = jax.scipy.spatial.transform.Rotation


@pytest.mark.parametrize("scale", [0.0, 1e-12, 1e-5, 9.9e-4, 1.01e-3, 0.3, 3.0])
def test_equals_from_rotvec_to_the_bit(scale):
    """Either side of the series' switch at 1e-3 rad, and far from it; both compiled."""
    rotvec = np.random.default_rng(7).normal(size=(200, 3)) * scale
    ours = np.asarray(jax.jit(rotvec_quaternion)(rotvec))
    theirs = np.asarray(jax.jit(lambda r: Rotation.from_rotvec(r).as_quat())(rotvec))
    np.testing.assert_array_equal(ours, theirs)


def test_tiny_rates_are_zeroed_with_their_derivative_kept():
    """crazyflow's zeroing of rates below the smallest normal number, as values; the
    derivative is the identity's, where ``jnp.where`` gives 0 on the zeroed entries."""
    rate = jnp.asarray([1e-310, -3e-320, 0.0, 3e-308, -0.4])
    np.testing.assert_array_equal(np.asarray(zeroed_tiny(rate)), [0.0, 0.0, 0.0, 3e-308, -0.4])
    _, tangent = jax.jvp(zeroed_tiny, (rate,), (jnp.arange(1.0, 6.0),))
    np.testing.assert_array_equal(np.asarray(tangent), np.arange(1.0, 6.0))


def test_forward_derivative_at_zero_is_the_half_rotation_vector():
    """d q / d rotvec at 0 is [I/2; 0]; ``from_rotvec``'s forward derivative there is NaN."""
    tangent = jnp.asarray([[0.3, -1.2, 2.0]])
    zero = jnp.zeros((1, 3))
    _, ours = jax.jvp(rotvec_quaternion, (zero,), (tangent,))
    np.testing.assert_array_equal(np.asarray(ours), [[0.15, -0.6, 1.0, 0.0]])
    _, theirs = jax.jvp(lambda r: Rotation.from_rotvec(r).as_quat(), (zero,), (tangent,))
    assert np.all(np.isnan(np.asarray(theirs)))  # what the plant stepped with before


def test_forward_and_reverse_mode_agree_away_from_zero():
    rotvec = jnp.asarray(np.random.default_rng(3).normal(size=3) * 0.5)
    forward, reverse = jax.jit(
        lambda r: (jax.jacfwd(rotvec_quaternion)(r), jax.jacrev(rotvec_quaternion)(r))
    )(rotvec)
    np.testing.assert_allclose(forward, reverse, atol=1e-15)
    h, eye = 1e-6, np.eye(3)
    central = (rotvec_quaternion(rotvec + h * eye) - rotvec_quaternion(rotvec - h * eye)) / (2 * h)
    np.testing.assert_allclose(forward, central.T, atol=1e-9)


def test_a_hovering_crazyflies_attitude_has_its_true_forward_derivative():
    """A quadrotor at hover (angular rate exactly 0, where ``from_rotvec`` gave NaN forward and
    crazyflow's zeroing of tiny rates gave 0): one physics step's quaternion, differentiated
    forward in the starting angular rate, equals central differences (about h/2 on the
    quaternion's vector part). Reverse mode through the plant: tests/test_crazyflie.py."""
    plant = Crazyflie(1, 3)
    x0 = plant.initial_state([[0.0, 0.0, 1.0]])
    setpoint = jnp.zeros((1, 16)).at[0, 2].set(1.0).at[0, 12].set(1.0)  # hold 1 m, level
    step = 1.0 / plant.physics_rate

    def quaternion(w):
        return plant.advance(0.0, {**x0, "angular_velocity": w}, setpoint, step)["quaternion"]

    w0, v = jnp.zeros((1, 3)), jnp.asarray([[0.3, -0.2, 0.5]])
    jvp = jax.jit(lambda w, v: jax.jvp(quaternion, (w,), (v,)))  # one compile: its primal too
    _, forward = jvp(w0, v)
    eps = 1e-4
    central = (jvp(w0 + eps * v, v)[0] - jvp(w0 - eps * v, v)[0]) / (2 * eps)
    np.testing.assert_allclose(forward, central, rtol=1e-8, atol=1e-12)
    np.testing.assert_allclose(forward[0, :3], step / 2 * v[0], rtol=1e-6)
