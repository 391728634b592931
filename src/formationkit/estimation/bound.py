"""The bound of (5.15) as a mode: where it holds ``P' = 0`` and where it switches.

Written once for a matrix M whose smallest eigenvalue must stay at or above a floor:
``M = Q = P^-1``, ``floor = 1 / rho_max`` (the information form) or ``M = -P``,
``floor = -rho_max`` (the covariance form). :class:`formationkit.estimation.least_squares.
LeastSquares` calls these with its update ``dM`` off the bound.
"""

from __future__ import annotations

import jax.numpy as jnp

from formationkit.linalg import symmetric_eigh, symmetric_eigvalsh

BOUND_TOL = 1e-9
"""Relative tolerance of the bound (5.15): eigenvalues within it of the bound are at it."""


def terms(M, dM, floor):
    """``(gap, growth)`` of the bound ``lambda_min(M) >= floor``, both relative to |floor|.

    ``gap = (lambda_min(M) - floor) / |floor|``; ``growth`` is the smallest
    eigenvalue of ``dM`` restricted to the eigenspace of M at the floor
    (eigenvalues within ``BOUND_TOL |floor|`` of it), over ``|floor|``:
    the rate of ``lambda_min(M)`` there; ``+inf`` off the floor.
    """
    scale = jnp.abs(floor)
    lam, vecs = symmetric_eigh(M)
    G = jnp.einsum("...ak,...ab,...bl->...kl", vecs, dM, vecs)
    at = lam <= floor + BOUND_TOL * scale  # (..., n): directions at the floor
    big = 1.0 + 2.0 * jnp.max(jnp.abs(G), axis=(-2, -1))
    eye = jnp.eye(M.shape[-1], dtype=M.dtype)
    inside = at[..., :, None] & at[..., None, :]
    restricted = jnp.where(inside, G, 0.0) + jnp.where(at, 0.0, big[..., None])[..., None] * eye
    growth = jnp.where(jnp.any(at, -1), symmetric_eigvalsh(restricted)[..., 0], jnp.inf)
    return (lam[..., 0] - floor) / scale, growth / scale


def hold(M, dM, floor):
    """Where the bound holds ``M' = 0``: at the floor, with the update lowering ``lambda_min``."""
    gap, growth = terms(M, dM, floor)
    return (gap <= BOUND_TOL) & (growth < 0)


def margin(M, dM, floor, held):
    """The event function of the mode ``held``: zero where it switches (see
    :meth:`LeastSquares.bound_margin`)."""
    gap, growth = terms(M, dM, floor)
    # entered a hair past the bound, so that the clip at the switch leaves a margin > 0
    return jnp.where(held, -growth, gap + BOUND_TOL)
