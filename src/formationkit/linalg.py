"""Symmetric eigen-decompositions of the small matrices of the estimators (n = 2 closed form).

``jnp.linalg.eigh`` dispatches a LAPACK call, about 0.5 us each on the CPU; an
estimator evaluates several per step, so the 2 x 2 case (planar station keeping)
is written out. Larger matrices go to ``jnp.linalg.eigh``. Both sort eigenvalues
ascending and accept leading batch axes.
"""

from __future__ import annotations

import jax.numpy as jnp


def symmetric_eigh(P):
    """``(eigenvalues ascending (..., n), eigenvectors as columns (..., n, n))`` of symmetric P.

    Only the symmetric part of ``P`` is used. For n = 2: ``lambda = m -+ r`` with
    ``m = (a + c) / 2``, ``r = hypot((a - c) / 2, b)``; the top eigenvector is
    ``(cos theta, sin theta)`` at ``theta = atan2(2b, a - c) / 2``, found from
    ``cos 2 theta = (a - c) / 2r`` and ``sin 2 theta = b / r`` by the half-angle formulas
    (:func:`_half_angle`) rather than by ``atan2``, ``cos`` and ``sin``, which cost several
    times as much in a compiled step. Differentiable everywhere, also at ``P = c I``.
    """
    P = 0.5 * (P + jnp.swapaxes(P, -1, -2))
    if P.shape[-1] != 2:
        return jnp.linalg.eigh(P)
    a, b, c = P[..., 0, 0], P[..., 0, 1], P[..., 1, 1]
    m, r = 0.5 * (a + c), _hypot(0.5 * (a - c), b)
    flat = r == 0  # a multiple of I: any basis; theta = 0, with a finite gradient
    safe = jnp.where(flat, 1.0, r)
    cos, sin = _half_angle(
        jnp.where(flat, 1.0, 0.5 * (a - c) / safe), jnp.where(flat, 0.0, b / safe)
    )
    vecs = jnp.stack([jnp.stack([-sin, cos], -1), jnp.stack([cos, sin], -1)], -1)
    return jnp.stack([m - r, m + r], -1), vecs


def _half_angle(cos2, sin2):
    """``(cos theta, sin theta)`` for ``theta`` in ``(-pi/2, pi/2]`` of ``(cos 2 theta,
    sin 2 theta)`` on the unit circle (``theta = atan2(sin2, cos2) / 2``).

    The larger of the two comes from its square root (``cos^2 theta = (1 + cos 2 theta) / 2``,
    ``sin^2 theta = (1 - cos 2 theta) / 2``, at least 1/2 where taken), the other from
    ``sin 2 theta = 2 sin theta cos theta``: no cancellation, and no square root of 0 whose
    derivative would turn the branch not taken into NaN.
    """
    wide = cos2 < 0  # |theta| > pi/4: sin theta is the larger
    root = jnp.sqrt(0.5 * (1.0 + jnp.where(wide, -cos2, cos2)))
    sign = jnp.where(jnp.signbit(sin2), -1.0, 1.0)  # atan2's sign of a zero sin2
    big = jnp.where(wide, sign * root, root)
    other = sin2 / (2.0 * big)
    return jnp.where(wide, other, big), jnp.where(wide, big, other)


def symmetric_eigvalsh(P):
    """Eigenvalues ascending ``(..., n)`` of the symmetric part of ``P`` (closed form for n = 2)."""
    if P.shape[-1] != 2:
        return jnp.linalg.eigvalsh(0.5 * (P + jnp.swapaxes(P, -1, -2)))
    a, c = P[..., 0, 0], P[..., 1, 1]
    b = 0.5 * (P[..., 0, 1] + P[..., 1, 0])
    m, r = 0.5 * (a + c), _hypot(0.5 * (a - c), b)
    return jnp.stack([m - r, m + r], -1)


def _hypot(x, y):
    """``sqrt(x^2 + y^2)`` with a finite gradient at the origin (0 there)."""
    s = x * x + y * y
    safe = jnp.where(s > 0, s, 1.0)
    return jnp.where(s > 0, jnp.sqrt(safe), 0.0)


def small_inverse(Q):
    """``Q^-1`` for ``(..., n, n)``, closed form (adjugate over determinant) for n = 2 and 3."""
    n = Q.shape[-1]
    if n == 2:
        a, b, c, d = Q[..., 0, 0], Q[..., 0, 1], Q[..., 1, 0], Q[..., 1, 1]
        det = a * d - b * c
        adj = jnp.stack([jnp.stack([d, -b], -1), jnp.stack([-c, a], -1)], -2)
        return adj / det[..., None, None]
    if n == 3:
        cols = [Q[..., :, k] for k in range(3)]
        rows = [
            jnp.cross(cols[1], cols[2]),
            jnp.cross(cols[2], cols[0]),
            jnp.cross(cols[0], cols[1]),
        ]
        adj = jnp.stack(rows, -2)  # rows of the adjugate
        det = jnp.sum(cols[0] * rows[0], axis=-1)
        return adj / det[..., None, None]
    return jnp.linalg.inv(Q)
