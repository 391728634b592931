"""Station keeping with known stations: the radical-axis cost, thesis section 5.2, (5.1)-(5.9).

A vehicle at ``p_A`` in R^n (n = 2, 3) must reach the point ``p_A*`` whose distances to N > n
stations ``p_1..p_N`` are ``d_i*``. Pair station i with a reference station N: the points of
equal power with respect to the circles (spheres) ``C(p_i, d_i*)`` and ``C(p_N, d_N*)`` form
their radical axis (plane), ``(p - xi_i)^T e_i = 0`` with (5.3)

    e_i = p_i - p_N,   xi_i = p_N + a_i e_i,   a_i = (||e_i||^2 + d_N*^2 - d_i*^2) / (2 ||e_i||^2),

and the N - 1 axes meet at ``p_A*`` (5.5). The cost (5.2)
``J(p) = 1/2 sum_i [(p - xi_i)^T e_i]^2`` is a convex quadratic whose gradient law (5.6) is
``p' = -A p + b`` with ``A = E E^T``, ``b = E Z`` (5.7), and ``p_A* = A^-1 b`` (5.8).
Remark 5.2.1's pairing of consecutive stations, ``e_i = p_{i+1} - p_i``, works the same way.
The non-convex cost (5.1) ``1/4 sum_i lambda_i (d_i^2 - d_i*^2)^2`` and its gradient law (5.9)
are here for comparison: they have false minima when ``p_A*`` lies outside a region around the
stations (section 5.2.2).

Functions take arrays and are traceable (jit, vmap, grad) except the checking helpers
(:func:`check_stations`, :func:`target_point`), which refuse degenerate input eagerly.
"""

from __future__ import annotations

from collections.abc import Sequence

import jax.numpy as jnp
import numpy as np

from formationkit.errors import FormationError

PAIRINGS = ("reference", "chain")
"""How stations are paired into radical axes: each with a reference station (5.3), or
consecutive stations (Remark 5.2.1)."""


def _namespace(*arrays):
    """NumPy for NumPy arrays, jax.numpy for anything else: a build's checks run on NumPy, op
    by op in microseconds; a law's rate traces the same functions in JAX."""
    return np if all(isinstance(a, np.ndarray) for a in arrays) else jnp


def radical_pairs(stations, distances, pairing: str = "reference", reference: int = -1):
    """``(e, xi)`` of the radical axes (planes), eq. (5.3), each ``(N - 1, n)``.

    ``pairing="reference"``: ``e_i = p_i - p_ref``, ``xi_i = p_ref + a_i e_i``,
    ``a_i = (||e_i||^2 + d_ref*^2 - d_i*^2) / (2 ||e_i||^2)`` over the stations
    other than ``reference`` (0-based; default the last, the thesis's p_N).
    ``pairing="chain"``: ``e_i = p_{i+1} - p_i``, ``xi_i = p_i + a_i e_i``,
    ``a_i = (||e_i||^2 + d_i*^2 - d_{i+1}*^2) / (2 ||e_i||^2)`` (Remark 5.2.1).
    NumPy arrays for NumPy ``stations`` and ``distances``, JAX arrays otherwise.
    """
    xp = _namespace(stations, distances)
    p = xp.asarray(stations)
    d2 = xp.asarray(distances) ** 2
    if pairing == "chain":
        e = p[1:] - p[:-1]
        base, d_base, d_other = p[:-1], d2[:-1], d2[1:]
    elif pairing == "reference":
        n = p.shape[0]
        ref = reference % n
        others = np.array([i for i in range(n) if i != ref])
        e = p[others] - p[ref]
        base, d_base, d_other = p[ref][None], d2[ref], d2[others]
    else:
        raise FormationError(f"pairing: must be one of {PAIRINGS}, got {pairing!r}")
    e2 = xp.sum(e**2, axis=-1)
    a = (e2 + d_base - d_other) / (2.0 * e2)  # eq. (5.3)
    return e, base + a[:, None] * e


def radical_matrices(stations, distances, pairing: str = "reference", reference: int = -1):
    """``(A, b)`` of eq. (5.7): ``A = sum_i e_i e_i^T = E E^T``, ``b = E Z``, Z_i = e_i^T xi_i."""
    e, xi = radical_pairs(stations, distances, pairing, reference)
    z = (e * xi).sum(axis=-1)  # Z_i = e_i^T xi_i
    return e.T @ e, e.T @ z  # eq. (5.7)


def radical_cost(p, stations, distances, pairing: str = "reference", reference: int = -1):
    """The convex cost ``J(p) = 1/2 sum_i [(p - xi_i)^T e_i]^2`` of eq. (5.2)."""
    e, xi = radical_pairs(stations, distances, pairing, reference)
    return 0.5 * jnp.sum(jnp.sum((p - xi) * e, axis=-1) ** 2)  # eq. (5.2)


def radical_gradient_law(p, stations, distances, pairing: str = "reference", reference: int = -1):
    """The gradient law ``p' = -dJ/dp = -A p + b`` of eq. (5.6), with A, b of (5.7)."""
    a, b = radical_matrices(stations, distances, pairing, reference)
    return -a @ p + b  # eq. (5.6)


def nonconvex_cost(p, stations, distances, weights=None):
    """The non-convex cost ``J_bar(p) = 1/4 sum_i lambda_i (d_i^2 - d_i*^2)^2`` of eq. (5.1)."""
    p_i = jnp.asarray(stations)
    lam = jnp.ones(p_i.shape[0]) if weights is None else jnp.asarray(weights)
    d2 = jnp.sum((p - p_i) ** 2, axis=-1)
    return 0.25 * jnp.sum(lam * (d2 - jnp.asarray(distances) ** 2) ** 2)  # eq. (5.1)


def nonconvex_gradient_law(p, stations, distances, weights=None):
    """The gradient law of (5.1), eq. (5.9).

    ``p' = sum_i lambda_i (d_i*^2 - ||p - p_i||^2) (p - p_i)``, equal weights by default.
    """
    p_i = jnp.asarray(stations)
    lam = jnp.ones(p_i.shape[0]) if weights is None else jnp.asarray(weights)
    r = p - p_i
    gap = jnp.asarray(distances) ** 2 - jnp.sum(r**2, axis=-1)
    return jnp.sum((lam * gap)[:, None] * r, axis=0)  # eq. (5.9)


# ---------------------------------------------------------------------------------------------
# checked construction
# ---------------------------------------------------------------------------------------------

DEGENERATE_TOL = 1e-9
"""Relative size of the smallest singular value of the centred stations below which they are
taken as collinear (2D) or coplanar (3D)."""


def _labels(indices) -> str:
    return ", ".join(str(int(i) + 1) for i in indices)


def check_stations(stations, field: str = "stations") -> np.ndarray:
    """The stations as a float ``(N, n)`` array, refusing what Problem 5.2.1 excludes.

    Raises FormationError naming the field: not ``(N, n)`` with n in {2, 3} and
    N > n; not finite; two stations at one point; all stations collinear (2D)
    or coplanar (3D), naming them (1-based).
    """
    p = np.asarray(stations, dtype=float)
    if p.ndim != 2 or p.shape[1] not in (2, 3):
        raise FormationError(f"expected N points in 2D or 3D, got shape {p.shape}", field=field)
    n_st, dim = p.shape
    if n_st <= dim:
        raise FormationError(
            f"{field}: need more than {dim} stations in {dim}D (N > n, Problem 5.1.1), got {n_st}"
        )
    if not np.all(np.isfinite(p)):
        raise FormationError("every coordinate must be finite", field=field)
    atol = 1e-12 * max(1.0, float(np.abs(p).max()))
    together = np.all(np.abs(p[:, None, :] - p[None, :, :]) <= atol, axis=-1)
    pairs = np.argwhere(np.triu(together, k=1))  # (i, j), i < j, in row-major order
    if pairs.size:
        i, j = pairs[0]
        raise FormationError(f"stations {i + 1} and {j + 1} are at one point", field=field)
    centred = p - p.mean(axis=0)
    singular = np.linalg.svd(centred, compute_uv=False)
    if singular[-1] <= DEGENERATE_TOL * singular[0]:
        shape = "collinear" if dim == 2 else "coplanar"
        raise FormationError(
            f"{field}: stations {_labels(range(n_st))} are {shape}; the target is not fixed by "
            f"its distances (Problem 5.1.1 needs them not {shape})"
        )
    return p


def check_distances(distances, n_stations: int, field: str = "distances") -> np.ndarray:
    """The desired distances ``d_i*`` as a float ``(N,)`` array, each finite and >= 0."""
    d = np.asarray(distances, dtype=float)
    if d.shape != (n_stations,):
        raise FormationError(
            f"{field}: need one distance per station ({n_stations}), got shape {d.shape}"
        )
    bad = np.flatnonzero(~np.isfinite(d) | (d < 0))
    if bad.size:
        k = int(bad[0])
        raise FormationError(f"must be a finite distance >= 0, got {d[k]}", field=f"{field}[{k}]")
    return d


def target_point(
    stations,
    distances,
    pairing: str = "reference",
    reference: int = -1,
    *,
    field: str = "distances",
    rtol: float = 1e-6,
) -> np.ndarray:
    """``p_A* = A^-1 b`` of eq. (5.8), the unique point at distances ``d_i*`` from the stations.

    Checks the stations (:func:`check_stations`) and the distances, and that the
    point found is at the given distances: distances that no point can have
    (e.g. breaking the triangle inequality) are refused, naming the stations
    whose distance is not met.
    """
    p = check_stations(stations, "stations")
    d = check_distances(distances, p.shape[0], field)
    if pairing not in PAIRINGS:
        raise FormationError(f"pairing: must be one of {PAIRINGS}, got {pairing!r}")
    a, b = (np.asarray(m) for m in radical_matrices(p, d, pairing, reference))
    target = np.linalg.solve(a, b)  # eq. (5.8)
    got = np.linalg.norm(target - p, axis=1)
    scale = max(1.0, float(np.abs(p).max()), float(d.max()))
    off = np.flatnonzero(np.abs(got - d) > rtol * scale)
    if off.size:
        pairs = _inconsistent_pair(p, d)
        why = f" (triangle inequality fails for stations {pairs})" if pairs else ""
        raise FormationError(
            f"{field}: no point is at these distances from stations {_labels(off)}{why}; "
            f"the radical axes meet at {np.round(target, 6).tolist()}, at distances "
            f"{np.round(got, 6).tolist()}"
        )
    return target


def _inconsistent_pair(p: np.ndarray, d: np.ndarray) -> str:
    """``"i and j"`` for the first stations with abs(d_i - d_j) > ||p_i - p_j|| or
    d_i + d_j < ||p_i - p_j||; ``""`` if every pair meets the triangle inequality."""
    n = p.shape[0]
    for i in range(n):
        for j in range(i + 1, n):
            gap = float(np.linalg.norm(p[i] - p[j]))
            if abs(d[i] - d[j]) > gap * (1 + 1e-12) or d[i] + d[j] < gap * (1 - 1e-12):
                return f"{i + 1} and {j + 1}"
    return ""


def distances_to(target, stations) -> np.ndarray:
    """The distances ``d_i* = ||p_A* - p_i||`` of a target point to the stations."""
    return np.linalg.norm(np.asarray(target, float) - np.asarray(stations, float), axis=-1)


def layout_quality(stations: Sequence) -> float:
    """The smallest over largest singular value of the centred stations: 1 for an equilateral
    triangle (regular tetrahedron), 0 for collinear (coplanar) stations."""
    p = np.asarray(stations, dtype=float)
    singular = np.linalg.svd(p - p.mean(axis=0), compute_uv=False)
    return float(singular[-1] / singular[0]) if singular[0] > 0 else 0.0
