"""Rotations for plants that turn: the quaternion of a rotation vector, with derivatives that
stay true at a zero rotation."""

from __future__ import annotations

import jax.numpy as jnp


def rotvec_quaternion(rotvec):
    """The unit quaternion ``(x, y, z, w)`` of rotation vectors ``rotvec`` ``(..., 3)``: what
    ``Rotation.from_rotvec`` gives, with derivatives of every mode finite at a zero rotation.

    ``from_rotvec`` takes ``|rotvec|`` by a square root whose derivative at 0 is 0/0. crazyflow
    zeroes angular rates below the smallest normal number before it, which keeps reverse mode
    finite but gives a derivative of 0 in the rate at a rate of exactly 0 (a vehicle at hover),
    where the true one is ``h/2``, and forward mode (``jax.jvp``, ``jacfwd``) still NaN. Here
    the square root only sees angles above 1e-3 rad; below, ``sin(a/2)/a`` and ``cos(a/2)`` are
    their series in ``a^2`` (``from_rotvec``'s own for the first), exact to rounding there, so
    no rate is zeroed and both modes give the true derivative.
    """
    angle2 = jnp.sum(rotvec * rotvec, axis=-1, keepdims=True)
    small = angle2 <= 1e-6  # angle <= 1e-3, from_rotvec's switch
    angle = jnp.sqrt(jnp.where(small, 1.0, angle2))
    scale = jnp.where(small, 0.5 - angle2 / 48 + angle2 * angle2 / 3840, jnp.sin(angle / 2) / angle)
    real = jnp.where(small, 1 - angle2 / 8 + angle2 * angle2 / 384, jnp.cos(angle / 2))
    return jnp.concatenate([scale * rotvec, real], axis=-1)
