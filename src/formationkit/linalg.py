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
    ``m = (a + c) / 2``, ``r = hypot((a - c) / 2, b)``, the top eigenvector at the
    angle ``atan2(2b, a - c) / 2``; differentiable everywhere, also at ``P = c I``.
    """
    P = 0.5 * (P + jnp.swapaxes(P, -1, -2))
    if P.shape[-1] != 2:
        return jnp.linalg.eigh(P)
    a, b, c = P[..., 0, 0], P[..., 0, 1], P[..., 1, 1]
    m, r = 0.5 * (a + c), _hypot(0.5 * (a - c), b)
    x, y = a - c, 2 * b
    flat = (x == 0) & (y == 0)  # a multiple of I: any basis; keep atan2 and its gradient finite
    angle = 0.5 * jnp.arctan2(jnp.where(flat, 0.0, y), jnp.where(flat, 1.0, x))
    cos, sin = jnp.cos(angle), jnp.sin(angle)
    vecs = jnp.stack([jnp.stack([-sin, cos], -1), jnp.stack([cos, sin], -1)], -1)
    return jnp.stack([m - r, m + r], -1), vecs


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
