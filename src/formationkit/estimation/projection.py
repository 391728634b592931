"""Parameter sets and projection for continuous-time adaptation, thesis eq. (4.10).

Each set offers ``contains(theta)``, ``project(theta)`` (the closest point of
the set, used by estimators after every step so that discrete steps cannot
leave it) and ``project_rate(theta, v)`` (the projection operator applied to an
adaptation rate: inside, or on the boundary with ``v`` pointing inward, ``v``
is unchanged; on the boundary with ``v`` pointing outward, the outward part is
removed). "On the boundary" means at or beyond it, up to a relative tolerance
``EDGE_RTOL`` of the bound (a clipped state sits exactly on it).
All functions are vectorised over leading batch axes.
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from formationkit.errors import FormationError

EDGE_RTOL = 1e-12
"""Relative tolerance within which a point counts as on a set's boundary."""


def _finite_array(name: str, value, *, ndim_min: int = 0) -> np.ndarray:
    arr = np.asarray(value, dtype=float)
    if arr.ndim < ndim_min:
        raise FormationError(f"needs at least {ndim_min} axis, got shape {arr.shape}", field=name)
    if not np.all(np.isfinite(arr)):
        raise FormationError(f"must be finite, got {value!r}", field=name)
    return arr


def _safe_norm(d):
    """``||d||`` over the last axis without overflow for huge entries; 0 at d = 0."""
    scale = jnp.max(jnp.abs(d), axis=-1, keepdims=True)
    safe = jnp.where(scale > 0, scale, 1.0)
    return (safe * jnp.sqrt(jnp.sum((d / safe) ** 2, axis=-1, keepdims=True)))[..., 0]


class BoxSet(eqx.Module):
    """The box ``{theta : lower <= theta <= upper}`` (entry-wise; bounds may be +-inf).

    ``project_rate`` zeroes the entries of ``v`` that push an entry at its bound
    outward, the rule of eq. (4.10) (for a box this is also the closest tangent vector).

    Raises
    ------
    FormationError
        ``box.lower``/``box.upper`` NaN, of incompatible shapes, or ``lower > upper``.
    """

    lower: jax.Array
    upper: jax.Array

    def __init__(self, lower, upper):
        lo = np.asarray(lower, dtype=float)
        hi = np.asarray(upper, dtype=float)
        if np.any(np.isnan(lo)):
            raise FormationError(f"must not be NaN, got {lower!r}", field="box.lower")
        if np.any(np.isnan(hi)):
            raise FormationError(f"must not be NaN, got {upper!r}", field="box.upper")
        try:
            lo, hi = np.broadcast_arrays(lo, hi)
        except ValueError:
            raise FormationError(
                f"shape {hi.shape} does not match box.lower's {lo.shape}",
                field="box.upper",
            ) from None
        if np.any(lo > hi):
            k = int(np.flatnonzero(lo > hi)[0])
            raise FormationError(
                f"must be <= box.upper, entry {k}: {lo.flat[k]} > {hi.flat[k]}",
                field="box.lower",
            )
        self.lower = np.array(lo, dtype=float)  # copies: the caller's arrays are not aliased
        self.upper = np.array(hi, dtype=float)

    def _tol(self, bound):
        return EDGE_RTOL * jnp.where(jnp.isfinite(bound), jnp.abs(bound), 0.0)

    def g(self, theta):
        """Convex boundary ``g = max_k max(theta_k - upper_k, lower_k - theta_k)`` (<= 0 inside)."""
        return jnp.max(jnp.maximum(theta - self.upper, self.lower - theta), axis=-1)

    def contains(self, theta):
        return jnp.all((theta >= self.lower) & (theta <= self.upper), axis=-1)

    def project(self, theta):
        """Closest point: entry-wise clip."""
        return jnp.clip(theta, self.lower, self.upper)

    def project_rate(self, theta, v):
        """Zero ``v_k`` where ``theta_k`` is at/over a bound and ``v_k`` points out (eq. (4.10))."""
        up = (theta >= self.upper - self._tol(self.upper)) & (v > 0)
        down = (theta <= self.lower + self._tol(self.lower)) & (v < 0)
        return jnp.where(up | down, 0.0, v)


class BallSet(eqx.Module):
    """The ball ``{theta : ||theta - centre|| <= radius}``.

    ``project_rate(theta, v, P=None)`` on the boundary with ``v . n > 0``
    (``n`` the outward normal) returns ``v - P n n^T v / (n^T P n)``: with
    ``P = I`` the orthogonal removal of the outward component, with the LS
    covariance ``P`` the standard projection of [82] that keeps the LS properties.

    ``checked=True``: the caller has checked both (a localiser from its checked settings).

    Raises
    ------
    FormationError
        ``ball.centre`` not finite, or ``ball.radius`` not finite and > 0.
    """

    centre: jax.Array
    radius: jax.Array

    def __init__(self, centre, radius, *, checked: bool = False):
        c, r = np.asarray(centre, dtype=float), np.asarray(radius, dtype=float)
        if not checked:
            c = _finite_array("ball.centre", centre, ndim_min=1)
            if not np.all(np.isfinite(r)) or np.any(r <= 0):
                raise FormationError(f"must be finite and > 0, got {radius!r}", field="ball.radius")
        self.centre = c.copy()  # the caller's arrays are not aliased
        self.radius = r.copy()

    def g(self, theta):
        """Convex boundary function ``||theta - centre|| - radius``."""
        return _safe_norm(theta - self.centre) - self.radius

    def contains(self, theta):
        """``||theta - centre|| <= radius (1 + EDGE_RTOL)`` (projected points carry rounding)."""
        return _safe_norm(theta - self.centre) <= self.radius * (1.0 + EDGE_RTOL)

    def project(self, theta):
        """Closest point: ``centre + (theta - centre) min(1, radius / ||theta - centre||)``."""
        d = theta - self.centre
        n = _safe_norm(d)
        factor = jnp.where(n > self.radius, self.radius / jnp.where(n > 0, n, 1.0), 1.0)
        return self.centre + d * factor[..., None]

    def project_rate(self, theta, v, P=None):
        """Remove the outward part of ``v`` on the boundary (eq. (4.10) for a ball)."""
        d = theta - self.centre
        dist = _safe_norm(d)
        n = d / jnp.where(dist > 0, dist, 1.0)[..., None]
        vn = jnp.sum(v * n, axis=-1)
        on_edge = dist >= self.radius * (1.0 - EDGE_RTOL)
        if P is None:
            Pn = n
        else:
            Pn = jnp.einsum("...ab,...b->...a", P, n)
        nPn = jnp.sum(n * Pn, axis=-1)
        corrected = v - Pn * (vn / jnp.where(nPn > 0, nPn, 1.0))[..., None]
        return jnp.where((on_edge & (vn > 0))[..., None], corrected, v)


class BetaRowSet(eqx.Module):
    """The set S = S_1 ∩ S_2 of eq. (4.10) for the rows of beta_hat, vectorised over rows/agents.

    Row j of a square ``beta_hat`` (``(..., m, m)``) lies in S when
    ``sgn(beta_jj) beta_hat_jj >= M_{j,1}`` (S_1) and ``|beta_hat_jk| <= M_{j,2}``
    for ``k != j`` (S_2). S is a box (unbounded on the diagonal's far side), so
    the closest point is an entry-wise clip. ``project_rate`` zeroes the entries
    of ``v`` that would push an entry at its bound out of S, the thesis's v_pr
    (applied only when the entry points outward, the case split of (4.10)).

    Every matrix whose rows lie in S is strictly diagonally dominant with row
    margins ``delta_j = M_{j,1} - (m - 1) M_{j,2} > 0`` (Assumption 4.2.1(ii)),
    hence nonsingular by Gershgorin, with ``|det| >= prod_j delta_j``
    (Ostrowski) and ``sigma_min >= min_j delta_j / sqrt(m)`` (Varah's
    ``||A^{-1}||_inf <= 1 / min_j delta_j``).

    Parameters
    ----------
    signs:
        Known signs of the diagonal entries, ``(..., m)`` of +-1.
    M1, M2:
        Bounds ``M_{j,1} > 0``, ``M_{j,2} >= 0``, broadcastable to ``signs``.
    checked:
        The caller has checked each value (signs +-1, finite bounds ``M1 > 0``, ``M2 >= 0``:
        a law's ``Params`` do): only how they fit together is checked.

    Raises
    ------
    FormationError
        ``beta_set.signs`` not +-1, ``beta_set.M1`` not > 0, ``beta_set.M2`` < 0,
        ``beta_set.M1`` whose shape does not fit the rows, or "beta_set.M2: projection
        bounds contradict each other: ..." when ``(m - 1) M_{j,2} >= M_{j,1}`` for some
        row (then S holds singular matrices).
    """

    signs: jax.Array
    M1: jax.Array
    M2: jax.Array

    def __init__(self, signs, M1, M2, *, checked: bool = False):
        s, m1, m2 = (np.asarray(v, dtype=float) for v in (signs, M1, M2))
        if not checked:
            s = _finite_array("beta_set.signs", signs, ndim_min=1)
            if not np.all(np.abs(s) == 1):
                raise FormationError(
                    f"entries must be +1 or -1, got {signs!r}", field="beta_set.signs"
                )
            m1 = _finite_array("beta_set.M1", M1)
            m2 = _finite_array("beta_set.M2", M2)
            if np.any(m1 <= 0):
                raise FormationError(f"must be > 0, got {M1!r}", field="beta_set.M1")
            if np.any(m2 < 0):
                raise FormationError(f"must be >= 0, got {M2!r}", field="beta_set.M2")
        try:
            s, m1, m2 = np.broadcast_arrays(s, m1, m2)
        except ValueError:
            raise FormationError(
                f"M1 of shape {np.shape(M1)} and M2 of shape {np.shape(M2)} "
                f"must both fit the {s.shape[-1]} rows of beta",
                field="beta_set.M1",
            ) from None
        m = s.shape[-1]
        bad = (m - 1) * m2 >= m1
        if np.any(bad):
            k = int(np.flatnonzero(bad)[0])
            raise FormationError(
                "projection bounds contradict each other: need "
                f"M2 < M1 / (m - 1) (Assumption 4.2.1(ii)), row {k % m + 1}: "
                f"M2 = {m2.flat[k]}, M1 / (m - 1) = {m1.flat[k] / (m - 1)}",
                field="beta_set.M2",
            )
        self.signs = jnp.asarray(s)
        self.M1 = jnp.asarray(m1)
        self.M2 = jnp.asarray(m2)

    @property
    def m(self) -> int:
        return int(self.signs.shape[-1])

    def bounds(self):
        """Entry-wise ``(lower, upper)`` of S, ``(..., m, m)``."""
        m = self.m
        eye = jnp.eye(m, dtype=bool)
        s, m1, m2 = self.signs[..., :, None], self.M1[..., :, None], self.M2[..., :, None]
        lo_diag = jnp.where(s > 0, m1, -jnp.inf)
        hi_diag = jnp.where(s > 0, jnp.inf, -m1)
        lower = jnp.where(eye, lo_diag, -m2)
        upper = jnp.where(eye, hi_diag, m2)
        return lower, upper

    def margin(self):
        """Gershgorin row margins ``delta_j = M_{j,1} - (m - 1) M_{j,2} > 0``."""
        return self.M1 - (self.m - 1) * self.M2

    def det_bound(self):
        """``prod_j delta_j``, a lower bound of ``|det beta_hat|`` on S (Ostrowski)."""
        return jnp.prod(self.margin(), axis=-1)

    def sigma_min_bound(self):
        """``min_j delta_j / sqrt(m)``, a lower bound of the smallest singular value on S."""
        return jnp.min(self.margin(), axis=-1) / jnp.sqrt(self.m)

    def g(self, beta):
        """Convex boundary function per row (<= 0 on S), ``(..., m)``."""
        lower, upper = self.bounds()
        return jnp.max(jnp.maximum(beta - upper, lower - beta), axis=-1)

    def contains(self, beta):
        """Whether every row of ``beta`` lies in S, ``(...)``."""
        lower, upper = self.bounds()
        return jnp.all((beta >= lower) & (beta <= upper), axis=(-2, -1))

    def project(self, beta):
        """Closest point of S (entry-wise clip), ``(..., m, m)``."""
        lower, upper = self.bounds()
        return jnp.clip(beta, lower, upper)

    def project_rate(self, beta, v):
        """The thesis's v_pr (4.10): zero entries of ``v`` that push ``beta`` out of S."""
        lower, upper = self.bounds()
        tol_u = EDGE_RTOL * jnp.where(jnp.isfinite(upper), jnp.abs(upper), 0.0)
        tol_l = EDGE_RTOL * jnp.where(jnp.isfinite(lower), jnp.abs(lower), 0.0)
        up = (beta >= upper - tol_u) & (v > 0)
        down = (beta <= lower + tol_l) & (v < 0)
        return jnp.where(up | down, 0.0, v)


def describe_outside(proj, target, inside) -> str:
    """Which entry of an initial estimate lies outside the projection set ``proj``, and its
    bounds: one clause for an error message (``inside`` the set's ``contains`` of ``target``)."""
    batch = np.unravel_index(int(np.flatnonzero(~inside.ravel())[0]), inside.shape)
    if len(batch) == 1:
        where = f" of agent {batch[0] + 1}"
    else:
        where = f" at batch index {tuple(int(i) + 1 for i in batch)}" if batch else ""
    if isinstance(proj, BetaRowSet):
        lower, upper = (np.broadcast_to(np.asarray(b), target.shape)[batch] for b in proj.bounds())
        row = target[batch]
        j, k = np.argwhere((row < lower) | (row > upper))[0]
        return (
            f"beta_hat(0){where}: entry [{j + 1}, {k + 1}] = {row[j, k]:.6g} is outside "
            f"[{lower[j, k]:.6g}, {upper[j, k]:.6g}], the bounds of the set S (4.10)"
        )
    return f"theta_hat(0){where} lies outside the projection set"


def project_rows(proj, theta_hat):
    """The rows ``theta_hat`` ``(..., channels, k)`` of an estimator projected onto ``proj``.

    A :class:`BetaRowSet` acts on ``beta_hat = theta_hat[..., 1:]`` (rows ``[alpha_hat_j,
    beta_hat_j^T]`` of (4.10)), a :class:`BoxSet` or :class:`BallSet` on each row (the
    ball of (5.14)); ``None`` leaves ``theta_hat`` as it is.
    """
    if proj is None:
        return theta_hat
    if isinstance(proj, BetaRowSet):
        return jnp.concatenate([theta_hat[..., :1], proj.project(theta_hat[..., 1:])], axis=-1)
    return proj.project(theta_hat)


def project_rows_rate(proj, theta_hat, v, P=None):
    """The projection operator of (4.10) / (5.14) on a rate ``v`` of the rows ``theta_hat``.

    The sets act on the rows as in :func:`project_rows`. A :class:`BallSet` projects with
    the covariance ``P`` ``(..., k, k)`` (shared by the channels), or orthogonally when
    ``P`` is None.
    """
    if proj is None:
        return v
    if isinstance(proj, BetaRowSet):
        dbeta = proj.project_rate(theta_hat[..., 1:], v[..., 1:])  # eq. (4.10): v_pr
        return jnp.concatenate([v[..., :1], dbeta], axis=-1)
    if isinstance(proj, BallSet):
        weight = None if P is None else P[..., None, :, :]
        return proj.project_rate(theta_hat, v, weight)  # Proj of (4.10) / (5.14)
    return proj.project_rate(theta_hat, v)
