"""The per-agent parameter estimation loop of the indirect adaptive laws, eqs. (4.6), (4.8)-(4.11).

:class:`ParameterEstimator` bundles what every certainty-equivalence law of
chapter 4 runs for each agent from its own position p_i and input u_i: the
filters of the parametric model (4.8), the least squares (4.9)-(4.11) with
projection and covariance resetting, and the input (4.6). Its state is a dict
(``theta_hat``, ``P``, ``p_filter``, ``phi_filter``) that a Law merges into its own.
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from formationkit.errors import FormationError
from formationkit.estimation.filters import LowPassFilter, parametric_model, regressor_signal
from formationkit.estimation.least_squares import LeastSquares
from formationkit.variables import Variable


class ParameterEstimator(eqx.Module):
    """Filters, LS with projection and certainty equivalence for N agents, (4.6), (4.8)-(4.11).

    Parameters
    ----------
    n_agents:
        N.
    order:
        Relative degree r of the agents (the filters' order).
    estimator:
        The :class:`~formationkit.estimation.least_squares.LeastSquares`.
    filter_bandwidth:
        lambda_filt of (4.8).
    theta_hat0:
        ``(N, m, m+1)`` initial estimates, row j = ``[alpha_hat_j, beta_hat_j^T]``
        (checked: one per agent, inside the projection set, beta_hat nonsingular).
    checked:
        The caller has checked ``filter_bandwidth`` and ``theta_hat0`` (a law that builds
        them from its checked ``Params``): they are not checked again.
    """

    estimator: LeastSquares
    filt: LowPassFilter
    theta_hat0: jax.Array

    def __init__(
        self,
        n_agents: int,
        order: int,
        estimator,
        filter_bandwidth,
        theta_hat0,
        *,
        checked: bool = False,
    ):
        self.estimator = estimator
        self.filt = LowPassFilter(order, filter_bandwidth, checked=checked)
        if checked:
            self.theta_hat0 = jnp.asarray(np.asarray(theta_hat0, dtype=float))
            return
        theta, _ = estimator.init(theta_hat0)
        if theta.shape[0] != n_agents:
            raise FormationError(
                f"need one estimate per agent, got {theta.shape[0]}", field="estimator.theta_hat0"
            )
        self.theta_hat0 = theta

    @property
    def resets(self) -> bool:
        """True when the estimator resets its covariance after each step (a jump)."""
        return self.estimator.resets

    def init(self, p0) -> dict:
        """Initial state; the p filter starts at rest on p(0), exact for agents starting at rest."""
        n, m = p0.shape
        return {
            "theta_hat": self.theta_hat0,
            "P": self.estimator.initial_covariance(self.theta_hat0),
            "p_filter": self.filt.init(w0=p0),
            "phi_filter": self.filt.init(shape=(n, m + 1)),
        }

    def control(self, z, nu):
        """Certainty-equivalence input u = beta_hat^-1 (-alpha_hat + nu), eq. (4.6)."""
        theta = z["theta_hat"]
        return jnp.linalg.solve(theta[..., 1:], (nu - theta[..., 0])[..., None])[..., 0]  # (4.6)

    def model(self, z, p):
        """``(z, phi)`` of the filtered parametric model (4.8)."""
        return parametric_model(self.filt, z["p_filter"], p, z["phi_filter"])

    def rate(self, z, p, u) -> dict:
        """Rates of the estimator state for own position ``p`` and applied input ``u``."""
        zz, phi = self.model(z, p)  # eq. (4.8)
        dtheta, dP = self.estimator.rate(z["theta_hat"], z["P"], zz, phi)  # eqs. (4.9)-(4.10)
        return {
            "theta_hat": dtheta,
            "P": dP,
            "p_filter": self.filt.rate(z["p_filter"], p),
            "phi_filter": self.filt.rate(z["phi_filter"], regressor_signal(u)),
        }

    def reset(self, z) -> dict:
        """Covariance resetting and projection of ``theta_hat`` after a step (4.9)-(4.10)."""
        theta, P = self.estimator.reset(z["theta_hat"], z["P"])
        return {**z, "theta_hat": theta, "P": P}

    def record(self, z, p, uses_estimate=None) -> dict:
        """``prediction_error`` z - z_hat = -theta_tilde^T phi, ``theta_hat``, det beta_hat.

        ``uses_estimate`` (``(N,)``, default all ones) marks the agents whose input
        (4.6) applies the estimates; figures and the smallest |det beta_hat| of a
        result leave the others out (the adaptive CFSFC leader, u_1 = 0).
        """
        zz, phi = self.model(z, p)
        n = p.shape[0]
        return {
            "prediction_error": zz - self.estimator.estimate(z["theta_hat"], phi),
            "theta_hat": z["theta_hat"],
            "det_beta_hat": jnp.linalg.det(z["theta_hat"][..., 1:]),
            "uses_estimate": jnp.ones(n) if uses_estimate is None else uses_estimate,
        }


ESTIMATOR_VARIABLES = {
    "prediction_error": Variable(
        ("agent", "axis"),
        "{input}",
        "prediction error z - theta_hat^T phi = -theta_tilde^T phi of (4.8)-(4.9)",
        error=True,
    ),
    "theta_hat": Variable(
        ("agent", "axis", "parameter"),
        "{input}, 1",
        "estimates theta_hat_j = [alpha_hat_j, beta_hat_j^T] of (4.7), (4.9)",
    ),
    "det_beta_hat": Variable(
        ("agent",), "1", "det(beta_hat), kept away from 0 by the projection (4.10), Remark 4.3.2"
    ),
    "uses_estimate": Variable(
        ("agent",), "1", "1 where the agent's input (4.6) applies its estimates, else 0"
    ),
}
"""What :meth:`Adaptation.record` records, for the laws that run the estimator."""
