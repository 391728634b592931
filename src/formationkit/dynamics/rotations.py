"""Rotations for plants that turn: the quaternion of a rotation vector, with derivatives that
stay true at a zero rotation."""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp


@functools.partial(jnp.vectorize, signature="(n)->(m)")
def rotvec_quaternion(rotvec):
    """The unit quaternion ``(x, y, z, w)`` of rotation vectors ``rotvec`` ``(..., 3)``:
    ``Rotation.from_rotvec``'s, with its operations (so the same values), and derivatives of
    either mode true at a zero rotation.

    ``from_rotvec`` takes the angle ``sqrt(rotvec . rotvec)``, whose derivative at 0 is 0/0,
    and divides by it in the branch it does not select below 1e-3 rad: forward mode
    (``jax.jvp``, ``jacfwd``) gave NaN at a zero rotation. Here the square root and the
    division see 1 where the angle is exactly 0 (the angle is then 0, and its derivative 0), so
    the derivative there is ``[I/2; 0]``, and elsewhere the same as ``from_rotvec``'s.
    """
    angle2 = jnp.dot(rotvec, rotvec)
    turns = angle2 > 0
    angle = jnp.where(turns, jnp.sqrt(jnp.where(turns, angle2, 1.0)), 0.0)
    square = angle * angle
    small = 0.5 - square / 48 + square * square / 3840
    large = jnp.sin(angle / 2) / jnp.where(turns, angle, 1.0)
    scale = jnp.where(angle <= 1e-3, small, large)
    return jnp.hstack([scale * rotvec, jnp.cos(angle / 2)])


def zeroed_tiny(value):
    """``value`` with entries below the smallest normal number set to 0, as crazyflow does to
    its angular rates, with the derivative of ``value`` itself (a zeroed entry's derivative is
    not cut to 0, as ``jnp.where`` would cut it)."""
    tiny = jnp.abs(value) < jnp.finfo(value.dtype).smallest_normal
    return value + jax.lax.stop_gradient(jnp.where(tiny, 0.0, value) - value)
