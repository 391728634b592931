"""Normalised least squares with projection and covariance resetting, thesis eqs. (4.9)-(4.11).

Per agent, with ``m`` channels and the shared regressor ``phi`` (``m + 1``):

    theta_hat_j' = Proj{P eps_j phi},          eps_j = (z_j - theta_hat_j^T phi) / psi^2,
    P' = -P phi phi^T P / psi^2,               psi^2 = 1 + phi^T phi,

one covariance ``P`` shared by the ``m`` channels of an agent, as in (4.9).
Lemma 4.3.1 gives eps_j, eps_j psi, theta_hat_j' in L2 ∩ L∞, theta_hat_j
converging, theta_tilde_j^T phi = -eps_j psi^2 -> 0, and theta_hat_j -> theta_j*
when phi / psi is persistently exciting.
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from formationkit.errors import FormationError
from formationkit.estimation.projection import BallSet, BetaRowSet, BoxSet

RESET_TARGETS = ("mu", "P0", "none")


class LeastSquares(eqx.Module):
    """LS estimator with normalisation, projection and covariance resetting, eqs. (4.9)-(4.11).

    Shapes (leading axes ``...`` are agents or any batch): ``theta_hat``
    ``(..., m, m+1)`` with row j = ``[alpha_hat_j, beta_hat_j^T]``; ``P``
    ``(..., m+1, m+1)``; ``z`` ``(..., m)``; ``phi`` ``(..., m+1)``.

    Covariance resetting (4.9): :meth:`reset`, applied after each integration
    step, sets ``P`` to ``mu I`` (``reset_to="mu"``, the thesis's rule) or to
    ``P0`` (``reset_to="P0"``, the usual rule of [82]) wherever
    ``lambda_min(P) < mu``; ``reset_to="none"`` turns resetting off, which
    leaves a smooth ODE that an adaptive solver can integrate. Resetting keeps
    ``P >= mu I`` at the step ends only: within a step ``P`` can fall below
    ``mu I`` by one step's decrease.
    :meth:`reset` also symmetrises ``P`` and projects ``theta_hat`` onto the
    projection set, so that discrete steps cannot leave it.

    Parameters
    ----------
    mu:
        Reset level ``mu > 0`` (the thesis gives no value; default 0.01).
    P0:
        Initial covariance, a scalar ``> 0`` (meaning ``P0 I``) or an SPD
        ``(m+1, m+1)`` matrix (default 10). With ``reset_to="P0"``,
        ``lambda_min(P0) >= mu`` is required.
    projection:
        ``None``; a :class:`BoxSet`/:class:`BallSet` acting on each row
        ``theta_hat_j`` (a ball uses the P-weighted projection); or a
        :class:`BetaRowSet` acting on ``beta_hat = theta_hat[..., 1:]``
        (the set S of (4.10), keeping ``beta_hat`` nonsingular).
    reset_to:
        ``"mu"``, ``"P0"`` or ``"none"``.
    """

    mu: jax.Array
    P0: jax.Array
    projection: BoxSet | BallSet | BetaRowSet | None = None
    reset_to: str = eqx.field(static=True, default="mu")

    def __init__(self, mu=0.01, P0=10.0, projection=None, reset_to: str = "mu"):
        mu_a = np.asarray(mu, dtype=float)
        if mu_a.shape != () or not np.isfinite(mu_a) or mu_a <= 0:
            raise FormationError(f"estimator.mu: must be a finite scalar > 0, got {mu!r}")
        p0 = np.asarray(P0, dtype=float)
        if not np.all(np.isfinite(p0)):
            raise FormationError(f"estimator.P0: must be finite, got {P0!r}")
        if p0.ndim == 0:
            if p0 <= 0:
                raise FormationError(f"estimator.P0: must be > 0, got {P0!r}")
            lam_min = float(p0)
        elif p0.ndim == 2 and p0.shape[0] == p0.shape[1]:
            if not np.allclose(p0, p0.T, rtol=1e-12, atol=0.0):
                raise FormationError("estimator.P0: must be symmetric")
            lam_min = float(np.linalg.eigvalsh(p0)[0])
            if lam_min <= 0:
                raise FormationError(
                    f"estimator.P0: must be positive definite, lambda_min = {lam_min:.3g}"
                )
        else:
            raise FormationError(
                f"estimator.P0: must be a scalar or a square matrix, got shape {p0.shape}"
            )
        if reset_to not in RESET_TARGETS:
            raise FormationError(
                f"estimator.reset_to: must be 'mu', 'P0' or 'none', got {reset_to!r}"
            )
        if reset_to == "P0" and lam_min < mu_a:
            raise FormationError(
                f"estimator.P0: lambda_min(P0) = {lam_min:.3g} < mu = {float(mu_a)} "
                "with reset_to='P0'"
            )
        if projection is not None and not isinstance(projection, (BoxSet, BallSet, BetaRowSet)):
            raise FormationError(
                "estimator.projection: must be None, BoxSet, BallSet or BetaRowSet, "
                f"got {type(projection).__name__}"
            )
        self.mu = jnp.asarray(mu_a)
        self.P0 = jnp.asarray(p0)
        self.projection = projection
        self.reset_to = reset_to

    @property
    def resets(self) -> bool:
        """True when covariance resetting is on (a jump after each step)."""
        return self.reset_to != "none"

    # ---------------------------------------------------------------- state
    def initial_covariance(self, theta_hat):
        """``P0`` broadcast to ``theta_hat.shape[:-2] + (m+1, m+1)``."""
        n = theta_hat.shape[-1]
        p0 = self.P0 * jnp.eye(n) if self.P0.ndim == 0 else self.P0
        if p0.shape != (n, n):
            raise FormationError(f"estimator.P0: shape {p0.shape} does not fit m + 1 = {n}")
        return jnp.broadcast_to(p0, theta_hat.shape[:-2] + (n, n))

    def init(self, theta_hat0):
        """Checked initial state ``(theta_hat0, P0)`` (concrete values, call at construction).

        Raises
        ------
        FormationError
            ``estimator.theta_hat0`` of the wrong shape or not finite, outside the
            projection set, or with a singular ``beta_hat(0)``.
        """
        th = np.asarray(theta_hat0, dtype=float)
        if th.ndim < 2 or th.shape[-1] != th.shape[-2] + 1:
            raise FormationError(
                f"estimator.theta_hat0: shape must be (..., m, m+1), got {th.shape}"
            )
        if not np.all(np.isfinite(th)):
            raise FormationError("estimator.theta_hat0: must be finite")
        beta = th[..., 1:]
        proj = self.projection
        if proj is not None:
            target = beta if isinstance(proj, BetaRowSet) else th
            inside = np.asarray(proj.contains(target))
            if not np.all(inside):
                raise FormationError(f"estimator.theta_hat0: {_outside(proj, target, inside)}")
        sv = np.linalg.svd(beta, compute_uv=False)
        smin, smax = sv[..., -1], sv[..., 0]
        singular = smin <= 1e-12 * np.maximum(smax, 1.0)
        if np.any(singular):
            k = int(np.flatnonzero(np.ravel(singular))[0])
            raise FormationError(
                f"estimator.theta_hat0: beta_hat(0) is singular (batch entry {k}, "
                f"smallest singular value {np.ravel(smin)[k]:.3g})"
            )
        theta = jnp.asarray(th)
        return theta, self.initial_covariance(theta)

    # ---------------------------------------------------------------- pieces
    @staticmethod
    def normaliser(phi):
        """``psi^2 = 1 + phi^T phi``, ``(...)``."""
        return 1.0 + jnp.sum(phi * phi, axis=-1)  # eq. (4.9): psi^2 = 1 + phi^T phi

    @staticmethod
    def estimate(theta_hat, phi):
        """``z_hat_j = theta_hat_j^T phi``, ``(..., m)``."""
        return jnp.einsum("...jk,...k->...j", theta_hat, phi)  # eq. (4.11)

    def prediction_error(self, theta_hat, z, phi):
        """Normalised error ``eps_j = (z_j - z_hat_j) / psi^2`` of (4.9).

        Note ``theta_tilde_j^T phi = -eps_j psi^2``.
        """
        psi2 = self.normaliser(phi)
        return (z - self.estimate(theta_hat, phi)) / psi2[..., None]  # eq. (4.9): eps_j

    def _project_rate(self, theta_hat, v, P):
        proj = self.projection
        if proj is None:
            return v
        if isinstance(proj, BetaRowSet):
            dbeta = proj.project_rate(theta_hat[..., 1:], v[..., 1:])  # eq. (4.10): v_pr
            return jnp.concatenate([v[..., :1], dbeta], axis=-1)
        if isinstance(proj, BallSet):
            return proj.project_rate(theta_hat, v, P[..., None, :, :])
        return proj.project_rate(theta_hat, v)

    def _project(self, theta_hat):
        proj = self.projection
        if proj is None:
            return theta_hat
        if isinstance(proj, BetaRowSet):
            return jnp.concatenate([theta_hat[..., :1], proj.project(theta_hat[..., 1:])], axis=-1)
        return proj.project(theta_hat)

    # ---------------------------------------------------------------- dynamics
    def rate(self, theta_hat, P, z, phi):
        """``(theta_hat', P')`` of eq. (4.9) with the projection of (4.10)."""
        psi2 = self.normaliser(phi)
        eps = self.prediction_error(theta_hat, z, phi)
        Pphi = jnp.einsum("...ab,...b->...a", P, phi)
        v = eps[..., :, None] * Pphi[..., None, :]  # eq. (4.9): P eps_j phi, one row per channel
        dtheta = self._project_rate(theta_hat, v, P)  # eq. (4.10): Proj{P eps_j phi}
        dP = -Pphi[..., :, None] * Pphi[..., None, :] / psi2[..., None, None]  # eq. (4.9): P'
        return dtheta, dP

    def reset(self, theta_hat, P):
        """Covariance resetting and projection of the state, after a step.

        Where ``lambda_min(P) < mu``, ``P`` becomes ``mu I`` or ``P0`` (``reset_to``);
        ``theta_hat`` is projected onto the set. With ``reset_to="none"`` only
        the projection is applied.
        """
        if not self.resets:
            return self._project(theta_hat), P
        P = 0.5 * (P + jnp.swapaxes(P, -1, -2))
        n = P.shape[-1]
        lam_min = jnp.linalg.eigvalsh(P)[..., 0]
        target = (
            self.mu * jnp.eye(n) if self.reset_to == "mu" else self.initial_covariance(theta_hat)
        )
        target = jnp.broadcast_to(target, P.shape)
        P = jnp.where((lam_min < self.mu)[..., None, None], target, P)  # eq. (4.9): P(t_r+) = mu I
        return self._project(theta_hat), P


def _outside(proj, target, inside) -> str:
    """Which entry of an initial estimate lies outside the projection set, and its bounds."""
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
