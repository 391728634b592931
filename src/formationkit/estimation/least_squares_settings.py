"""The checked settings of :class:`~formationkit.estimation.least_squares.LeastSquares`.

Each setting is checked alone and against the others (``lambda_min(P0) >= mu`` with
``reset_to="P0"``, ``lambda_max(P0) <= rho_max``); a bad one raises
:class:`~formationkit.errors.FormationError` naming it ``estimator.<setting>``.
"""

from __future__ import annotations

import numpy as np

from formationkit.errors import FormationError
from formationkit.estimation.projection import BallSet, BetaRowSet, BoxSet

RESET_TARGETS = ("mu", "P0", "none")
"""The values of ``reset_to``: reset ``P`` to ``mu I``, to ``P0``, or not at all."""


def check_settings(mu, P0, projection, reset_to, forgetting, rho_max, layout):
    """``(mu, P0, forgetting, rho_max)`` as float arrays, once all settings are checked.

    Raises
    ------
    FormationError
        A setting out of its range, or two that contradict each other.
    """
    mu_a = np.asarray(mu, dtype=float)
    if mu_a.shape != () or not np.isfinite(mu_a) or mu_a <= 0:
        raise FormationError(f"must be a finite scalar > 0, got {mu!r}", field="estimator.mu")
    beta = np.asarray(forgetting, dtype=float)
    if beta.shape != () or not np.isfinite(beta) or beta < 0:
        raise FormationError(
            f"must be a finite scalar >= 0, got {forgetting!r}",
            field="estimator.forgetting",
        )
    top = np.asarray(rho_max, dtype=float)
    if top.shape != () or np.isnan(top) or top <= mu_a:
        raise FormationError(
            f"must be > mu = {float(mu_a)}, got {rho_max!r}", field="estimator.rho_max"
        )
    if layout not in ("alpha_beta", "vector"):
        raise FormationError(
            f"must be 'alpha_beta' or 'vector', got {layout!r}", field="estimator.layout"
        )
    p0 = np.asarray(P0, dtype=float)
    if not np.all(np.isfinite(p0)):
        raise FormationError(f"must be finite, got {P0!r}", field="estimator.P0")
    if p0.ndim == 0:
        if p0 <= 0:
            raise FormationError(f"must be > 0, got {P0!r}", field="estimator.P0")
        lam_min = float(p0)
    elif p0.ndim == 2 and p0.shape[0] == p0.shape[1]:
        if not np.allclose(p0, p0.T, rtol=1e-12, atol=0.0):
            raise FormationError("must be symmetric", field="estimator.P0")
        lam_min = float(np.linalg.eigvalsh(p0)[0])
        if lam_min <= 0:
            raise FormationError(
                f"must be positive definite, lambda_min = {lam_min:.3g}",
                field="estimator.P0",
            )
    else:
        raise FormationError(
            f"must be a scalar or a square matrix, got shape {p0.shape}",
            field="estimator.P0",
        )
    if reset_to not in RESET_TARGETS:
        raise FormationError(
            f"must be 'mu', 'P0' or 'none', got {reset_to!r}", field="estimator.reset_to"
        )
    if reset_to == "P0" and lam_min < mu_a:
        raise FormationError(
            f"lambda_min(P0) = {lam_min:.3g} < mu = {float(mu_a)} with reset_to='P0'",
            field="estimator.P0",
        )
    if projection is not None and not isinstance(projection, (BoxSet, BallSet, BetaRowSet)):
        raise FormationError(
            f"must be None, BoxSet, BallSet or BetaRowSet, got {type(projection).__name__}",
            field="estimator.projection",
        )
    lam_max = float(p0) if p0.ndim == 0 else float(np.linalg.eigvalsh(p0)[-1])
    if lam_max > top:
        raise FormationError(
            f"lambda_max(P0) = {lam_max:.6g} > rho_max = {float(top):.6g}",
            field="estimator.P0",
        )
    return mu_a, p0, beta, top
