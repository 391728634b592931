"""Least squares with projection and covariance resetting, thesis (4.9)-(4.11) and (5.14)-(5.16).

Per agent, with channels ``j`` sharing the regressor ``phi`` and one covariance ``P``:

    theta_hat_j' = Proj{P eps_j phi},          eps_j = (z_j - theta_hat_j^T phi) / psi^2,
    P' = beta P - P phi phi^T P / psi^2,

* chapter 4 (4.9): normalised, ``psi^2 = 1 + phi^T phi``, no forgetting (beta = 0);
  rows ``theta_hat_j = [alpha_hat_j, beta_hat_j^T]`` (``layout="alpha_beta"``).
  Lemma 4.3.1 gives eps_j, eps_j psi, theta_hat_j' in L2 ∩ L∞, theta_hat_j
  converging, theta_tilde_j^T phi = -eps_j psi^2 -> 0, and theta_hat_j -> theta_j*
  when phi / psi is persistently exciting.
* chapter 5 (5.14)-(5.16), (5.21), (5.24): unnormalised (``psi^2 = 1``), forgetting
  ``beta > 0`` with the bounded update of (5.15) (no growth past
  ``lambda_max(P) = rho_max``), reset to ``P0 = rho0 I`` when ``lambda_min(P)``
  reaches ``rho_min`` (``mu``), and the ball projection of radius R; each row is a
  position vector (``layout="vector"``).

The settings are checked in :mod:`~formationkit.estimation.least_squares_settings`;
the rows are projected by ``project_rows`` and ``project_rows_rate`` of
:mod:`~formationkit.estimation.projection`.
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from formationkit.errors import FormationError
from formationkit.estimation import bound
from formationkit.estimation.least_squares_settings import RESET_TARGETS, LeastSquaresSettings
from formationkit.estimation.projection import (
    BallSet,
    BetaRowSet,
    BoxSet,
    describe_outside,
    project_rows,
    project_rows_rate,
)
from formationkit.linalg import small_inverse, symmetric_eigh, symmetric_eigvalsh
from formationkit.settings import checked

__all__ = ["RESET_TARGETS", "LeastSquares", "LeastSquaresSettings"]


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
    projection:
        ``None``; a :class:`BoxSet`/:class:`BallSet` acting on each row
        ``theta_hat_j`` (a ball uses the P-weighted projection); or a
        :class:`BetaRowSet` acting on ``beta_hat = theta_hat[..., 1:]``
        (the set S of (4.10), keeping ``beta_hat`` nonsingular).
    settings:
        A :class:`~formationkit.estimation.least_squares_settings.LeastSquaresSettings`,
        checked already (built from a law's checked ``Params``): not checked again.
    **values:
        Or the settings by name (``mu``, ``P0``, ``reset_to``, ``normalised``, ``forgetting``,
        ``rho_max``, ``weighted_projection``, ``layout``: the fields of
        :class:`~formationkit.estimation.least_squares_settings.LeastSquaresSettings`, with
        their meanings and defaults), checked here: FormationError on ``estimator.<name>``.

    Notes
    -----
    Chapter 5's estimator (5.14)-(5.16) is ``normalised=False``, ``forgetting > 0``, a
    finite ``rho_max``, ``reset_to="P0"`` and ``layout="vector"``.
    The bound ``rho_max`` of (5.15) is a mode, ``held``, passed to :meth:`rate` /
    :meth:`information_rate`: while held, ``P' = 0``. It is entered where
    ``lambda_max(P)`` reaches ``rho_max`` and the update would raise it, and left once
    the update would lower it (:meth:`bound_hold` decides it after a fixed step,
    :meth:`bound_margin` is the event function that locates both switches): the Filippov
    solution of (5.15) as printed (on the boundary the only velocity between the update,
    pointing out, and 0 that stays in the set is 0). "Raise" is read on the whole top
    eigenspace. :meth:`reset` clips the eigenvalues of ``P`` to ``rho_max`` after each step.
    A :class:`BallSet` projects with the covariance ``P`` (``weighted_projection``, [82])
    or orthogonally (the operator printed under (5.16)).
    """

    mu: jax.Array
    P0: jax.Array
    projection: BoxSet | BallSet | BetaRowSet | None = None
    reset_to: str = eqx.field(static=True, default="mu")
    forgetting: jax.Array = None
    rho_max: jax.Array = None
    normalised: bool = eqx.field(static=True, default=True)
    weighted_projection: bool = eqx.field(static=True, default=True)
    layout: str = eqx.field(static=True, default="alpha_beta")
    forgets: bool = eqx.field(static=True, default=False)
    bounded: bool = eqx.field(static=True, default=False)
    """Static flags: ``forgetting > 0``; ``rho_max`` finite (the bounded update of (5.15))."""

    def __init__(self, projection=None, *, settings: LeastSquaresSettings | None = None, **values):
        if settings is None:
            settings = checked(LeastSquaresSettings, values, "estimator")
        elif values:
            raise FormationError(
                f"give the settings or their values, not both (got {sorted(values)})",
                field="estimator",
            )
        if projection is not None and not isinstance(projection, (BoxSet, BallSet, BetaRowSet)):
            raise FormationError(
                f"must be None, BoxSet, BallSet or BetaRowSet, got {type(projection).__name__}",
                field="estimator.projection",
            )
        top = np.asarray(settings.rho_max, dtype=float)
        beta = np.asarray(settings.forgetting, dtype=float)
        self.mu = np.array(settings.mu, dtype=float)
        self.P0 = np.array(settings.P0, dtype=float)
        self.projection = projection
        self.reset_to = settings.reset_to
        self.forgetting = beta.copy()
        self.rho_max = top.copy()
        self.normalised = bool(settings.normalised)
        self.weighted_projection = bool(settings.weighted_projection)
        self.layout = settings.layout
        self.forgets = bool(beta > 0)
        self.bounded = bool(np.isfinite(top))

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
            raise FormationError(f"shape {p0.shape} does not fit m + 1 = {n}", field="estimator.P0")
        return jnp.broadcast_to(p0, theta_hat.shape[:-2] + (n, n))

    def init(self, theta_hat0):
        """Checked initial state ``(theta_hat0, P0)`` (concrete values, call at construction).

        Raises
        ------
        FormationError
            ``estimator.theta_hat0`` of the wrong shape or not finite, and those of
            :meth:`check_start`.
        """
        th = np.asarray(theta_hat0, dtype=float)
        vector = self.layout == "vector"
        if th.ndim < 2 or (not vector and th.shape[-1] != th.shape[-2] + 1):
            expected = "(..., channels, k)" if vector else "(..., m, m+1)"
            raise FormationError(
                f"shape must be {expected}, got {th.shape}", field="estimator.theta_hat0"
            )
        if not np.all(np.isfinite(th)):
            raise FormationError("must be finite", field="estimator.theta_hat0")
        self.check_start(th)
        theta = jnp.asarray(th)
        return theta, self.initial_covariance(theta)

    def check_start(self, theta_hat0) -> None:
        """Refuse finite initial estimates of the right shape that lie outside the projection
        set, or (``layout="alpha_beta"``) whose ``beta_hat(0)`` is singular, naming
        ``estimator.theta_hat0``: what :meth:`init` checks of estimates known to be finite."""
        th = np.asarray(theta_hat0, dtype=float)
        beta = th[..., 1:]
        proj = self.projection
        if proj is not None:
            target = beta if isinstance(proj, BetaRowSet) else th
            inside = np.asarray(proj.contains(target))
            if not np.all(inside):
                where = describe_outside(proj, target, inside)
                raise FormationError(f"{where}", field="estimator.theta_hat0")
        if self.layout == "vector":
            return
        sv = np.linalg.svd(beta, compute_uv=False)
        smin, smax = sv[..., -1], sv[..., 0]
        singular = smin <= 1e-12 * np.maximum(smax, 1.0)
        if np.any(singular):
            k = int(np.flatnonzero(np.ravel(singular))[0])
            raise FormationError(
                f"beta_hat(0) is singular (batch entry {k}, "
                f"smallest singular value {np.ravel(smin)[k]:.3g})",
                field="estimator.theta_hat0",
            )

    # ---------------------------------------------------------------- pieces
    def normaliser(self, phi):
        """``psi^2 = 1 + phi^T phi`` (4.9), or 1 when not normalised (5.14), ``(...)``."""
        if not self.normalised:
            return jnp.ones(phi.shape[:-1], dtype=phi.dtype)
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
        weight = P if self.weighted_projection else None
        return project_rows_rate(self.projection, theta_hat, v, weight)  # Proj of (4.10) / (5.14)

    def _project(self, theta_hat):
        return project_rows(self.projection, theta_hat)

    # ---------------------------------------------------------------- dynamics
    def rate(self, theta_hat, P, z, phi, update=None, held=None):
        """``(theta_hat', P')`` of eq. (4.9) / (5.14)-(5.15) with the projection of (4.10).

        ``update`` (optional, ``(..., channels)`` booleans) turns the update of a
        channel off where False (a measurement that did not arrive). ``held``
        (optional, ``(...)`` booleans) is the mode of the bound (5.15): ``P' = 0``
        where True (:meth:`bound_hold`); without it the bound is kept by
        :meth:`reset`'s clip alone.
        """
        dtheta = self._estimate_rate(theta_hat, P, z, phi, update)
        dP = self._covariance_rate(P, phi)
        if held is not None:
            dP = jnp.where(held[..., None, None], 0.0, dP)  # eq. (5.15): P' = 0 at the bound
        return dtheta, dP

    def _covariance_rate(self, P, phi):
        """``P'`` of (4.9) / (5.15) off the bound: ``beta P - P phi phi^T P / psi^2``."""
        psi2 = self.normaliser(phi)
        Pphi = jnp.einsum("...ab,...b->...a", P, phi)
        dP = -Pphi[..., :, None] * Pphi[..., None, :] / psi2[..., None, None]  # eq. (4.9): P'
        if self.forgets:
            dP = dP + self.forgetting * P  # eq. (5.15): P' = beta P - P phi phi^T P
        return dP

    def _information_rate(self, Q, phi):
        """``Q'`` off the bound: ``-beta Q + phi phi^T / psi^2`` (``Q = P^-1``)."""
        psi2 = self.normaliser(phi)
        dQ = phi[..., :, None] * phi[..., None, :] / psi2[..., None, None]  # Q' = phi phi^T / psi^2
        if self.forgets:
            dQ = dQ - self.forgetting * Q  # eq. (5.15) for Q = P^-1: Q' = -beta Q + phi phi^T
        return dQ

    # -------------------------------------------------------- the bound (5.15)
    def bound_hold(self, P, phi):
        """Where the bound (5.15) holds ``P' = 0`` now, ``(...)`` booleans: ``lambda_max(P)``
        at ``rho_max`` and the update raising it (False everywhere when unbounded)."""
        if not self.bounded:
            return jnp.zeros(P.shape[:-2], bool)
        return bound.hold(-P, -self._covariance_rate(P, phi), -self.rho_max)

    def bound_margin(self, P, phi, held):
        """The event function of the bound's mode ``held`` ``(...)``: zero at a switch.

        Not held: ``(rho_max - lambda_max(P)) / rho_max`` (+ ``BOUND_TOL``), reaching 0
        as ``lambda_max`` reaches the bound. Held: the rate at which the update would
        raise ``lambda_max(P)``, over ``rho_max`` (positive while held), reaching 0 as
        the update turns to lower it. ``+inf`` when unbounded.
        """
        if not self.bounded:
            return jnp.full(P.shape[:-2], jnp.inf)
        return bound.margin(-P, -self._covariance_rate(P, phi), -self.rho_max, held)

    def information_bound_hold(self, Q, phi):
        """:meth:`bound_hold` for ``Q = P^-1`` (``lambda_min(Q)`` at ``1 / rho_max``)."""
        if not self.bounded:
            return jnp.zeros(Q.shape[:-2], bool)
        return bound.hold(Q, self._information_rate(Q, phi), 1.0 / self.rho_max)

    def information_bound_margin(self, Q, phi, held):
        """:meth:`bound_margin` for ``Q = P^-1``."""
        if not self.bounded:
            return jnp.full(Q.shape[:-2], jnp.inf)
        return bound.margin(Q, self._information_rate(Q, phi), 1.0 / self.rho_max, held)

    def _estimate_rate(self, theta_hat, P, z, phi, update):
        eps = self.prediction_error(theta_hat, z, phi)
        if update is not None:
            eps = jnp.where(update, eps, 0.0)
        Pphi = jnp.einsum("...ab,...b->...a", P, phi)
        v = eps[..., :, None] * Pphi[..., None, :]  # eq. (4.9): P eps_j phi, one row per channel
        return self._project_rate(theta_hat, v, P)  # eq. (4.10): Proj{P eps_j phi}

    # ------------------------------------------------------- information form
    # The same estimator written for Q = P^-1 and r_j = Q theta_hat_j. With
    # P' = beta P - P phi phi^T P / psi^2, Q' = -Q P' Q = -beta Q + phi phi^T / psi^2 and
    # r_j' = Q' theta_hat_j + Q theta_hat_j' = -beta r_j + z_j phi / psi^2 (projection inactive):
    # linear, with rates bounded by the signals, where the covariance form has the stiff
    # P phi phi^T of the early transient. theta_hat = Q^-1 r is read off the state.
    def information_state(self, theta_hat, P):
        """``(r, Q)`` of ``(theta_hat, P)``: ``Q = P^-1``, ``r_j = Q theta_hat_j``."""
        Q = small_inverse(P)
        return jnp.einsum("...ab,...jb->...ja", Q, theta_hat), Q

    def from_information(self, r, Q):
        """``(theta_hat, P)`` of the information state ``(r, Q)``."""
        P = small_inverse(Q)
        return jnp.einsum("...ab,...jb->...ja", P, r), P

    def information_rate(self, r, Q, z, phi, update=None, held=None):
        """``(r', Q')``: the rates of :meth:`rate` for ``Q = P^-1``, ``r_j = Q theta_hat_j``.

        ``Q' = -beta Q + phi phi^T / psi^2`` (``Q' = 0`` where ``held``, the mode of the
        bound (5.15), :meth:`information_bound_hold`),
        ``r_j' = Q' theta_hat_j + Q theta_hat_j'``
        with ``theta_hat_j'`` of (5.14) (projected, and zero where not ``update``).
        """
        theta, P = self.from_information(r, Q)
        dtheta = self._estimate_rate(theta, P, z, phi, update)
        dQ = self._information_rate(Q, phi)
        if held is not None:
            dQ = jnp.where(held[..., None, None], 0.0, dQ)  # eq. (5.15): P' = 0 at the bound
        dr = jnp.einsum("...ab,...jb->...ja", dQ, theta) + jnp.einsum(
            "...ab,...jb->...ja", Q, dtheta
        )
        return dr, dQ

    def information_margin(self, Q):
        """``lambda_min(P) - mu = 1 / lambda_max(Q) - mu``: the reset of (4.9) / (5.16) is due at 0.

        :meth:`reset_margin` for the information form.
        """
        return 1.0 / symmetric_eigvalsh(Q)[..., -1] - self.mu

    def information_reset(self, r, Q, due=None):
        """:meth:`reset` on ``(r, Q)``: ``lambda_min(Q)`` raised to ``1 / rho_max`` (5.15), the
        reset ``Q = P0^-1`` of (5.16) where ``lambda_max(Q) > 1 / mu`` (or where ``due``), and the
        estimates projected into the set (5.14)."""
        theta, _ = self.from_information(r, Q)
        Q = 0.5 * (Q + jnp.swapaxes(Q, -1, -2))
        if self.bounded:
            lam, vecs = symmetric_eigh(Q)
            floor = 1.0 / self.rho_max
            raised = jnp.einsum("...ak,...k,...bk->...ab", vecs, jnp.maximum(lam, floor), vecs)
            Q = jnp.where((lam[..., 0] < floor)[..., None, None], raised, Q)
        if self.resets:
            if due is None:
                due = self.information_margin(Q) < 0
            Q0 = small_inverse(self.initial_covariance(theta))
            Q = jnp.where(due[..., None, None], jnp.broadcast_to(Q0, Q.shape), Q)  # eq. (5.16)
        theta = self._project(theta)
        return jnp.einsum("...ab,...jb->...ja", Q, theta), Q

    def reset_margin(self, P):
        """``lambda_min(P) - mu``: the reset of (4.9) / (5.16) is due where it reaches 0.

        A continuous event function for solvers that locate the reset in time.
        """
        P = 0.5 * (P + jnp.swapaxes(P, -1, -2))
        return symmetric_eigvalsh(P)[..., 0] - self.mu

    def reset_now(self, theta_hat, P, due):
        """The jump of (4.9) / (5.16) where ``due`` (``(...)`` booleans), whatever lambda_min."""
        n = P.shape[-1]
        target = (
            self.mu * jnp.eye(n) if self.reset_to == "mu" else self.initial_covariance(theta_hat)
        )
        target = jnp.broadcast_to(target, P.shape)
        return self._project(theta_hat), jnp.where(due[..., None, None], target, P)

    def reset(self, theta_hat, P, due=None):
        """Covariance resetting (4.9) / (5.16) and projection (4.10) / (5.14), after a step.

        Where ``lambda_min(P) < mu`` (or where ``due``, ``(...)`` booleans, if given),
        ``P`` becomes ``mu I`` or ``P0`` (``reset_to``); ``theta_hat`` is projected
        onto the set. With ``reset_to="none"`` only the projection is applied.
        """
        P = 0.5 * (P + jnp.swapaxes(P, -1, -2))
        if self.bounded:  # (5.15): a step may overshoot rho_max; clip the eigenvalues back
            lam, vecs = symmetric_eigh(P)
            kept = jnp.minimum(lam, self.rho_max)
            clipped = jnp.einsum("...ak,...k,...bk->...ab", vecs, kept, vecs)
            P = jnp.where((lam[..., -1] > self.rho_max)[..., None, None], clipped, P)
            lam_min = kept[..., 0]
        else:
            lam_min = symmetric_eigvalsh(P)[..., 0]
        if not self.resets:
            return self._project(theta_hat), P
        # eq. (4.9): P(t_r+) = mu I; eq. (5.16): P(t_r+) = rho0 I
        return self.reset_now(theta_hat, P, lam_min < self.mu if due is None else due)
