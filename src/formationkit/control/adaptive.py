"""Adaptive virtual-leader formation control of uncertain Brunovsky agents, thesis section 4.4.1.

Each agent i, with dynamics (4.22) p_i^(r) = alpha_i(t) + beta_i u_i and unknown
alpha_i, beta_i, tracks its virtual-leader trajectory p_i*(t) = p_v*(t) + r_iv*
(3.2) with the indirect adaptive scheme of section 4.3, using only its own
position:

* the filtered parametric model z_j = theta_j*^T phi, (4.7)-(4.8), with
  z = s^r F[p_i], phi = F[[1, u_i^T]^T], F = lambda^r / (s + lambda)^r;
* the normalised least squares (4.9)-(4.11) with the projection of beta_hat onto
  the set S of (4.10), and covariance resetting, after every step;
* the certainty-equivalence input u_i = beta_hat_i^-1 (-alpha_hat_i + nu_i) (4.6);
* the linear law nu_ij = p_ij*^(r) - c^T E_hat_ij (4.15) with the Luenberger
  observer (4.19) of E_ij = [e_ij, e_ij', ..., e_ij^(r-1)], e = p_i - p_i*.

Corollary 4.4.1: every agent tracks p_i*, so the formation moves as a whole.
"""

from __future__ import annotations

from typing import Annotated, Literal

import equinox as eqx
import jax.numpy as jnp
import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from formationkit.errors import FormationError
from formationkit.estimation.adaptation import ParameterEstimator
from formationkit.estimation.least_squares import LeastSquares
from formationkit.estimation.observer import TrackingObserver
from formationkit.sensing import Measurements, Sensor
from formationkit.sim.system import Law


class AdaptiveLaw(Law):
    """A certainty-equivalence law of chapter 4 built on a per-agent :class:`ParameterEstimator`.

    After each step it applies the estimator's covariance resetting and projection
    (4.9)-(4.10); it jumps (``has_reset``) unless resetting is off.
    """

    adaptation: ParameterEstimator

    @property
    def has_reset(self) -> bool:
        """Covariance resetting jumps after each step; without it the loop is a smooth ODE."""
        return self.adaptation.resets

    def reset(self, t, y, z):
        return self.adaptation.reset(z)  # covariance resetting (4.9), projection (4.10)


class AdaptiveVirtualLeaderLaw(AdaptiveLaw):
    """Adaptive virtual-leader law of section 4.4.1: (4.6), (4.8)-(4.11), (4.15), (4.19) per agent.

    Internal state per agent: ``theta_hat`` ``(N, m, m+1)`` (row j =
    ``[alpha_hat_j, beta_hat_j^T]``), ``P`` ``(N, m+1, m+1)``, the filter states
    of p (``(N, m, r)``) and of ``[1, u^T]`` (``(N, m+1, r)``), and the observer
    state ``E_hat`` ``(N, m, r)``. Agent i reads only ``own_position[i]`` and t.

    Parameters
    ----------
    sensor:
        Must provide ``own_position``.
    references:
        ``t -> (N, m)`` desired positions p_i*(t), with ``derivative(t, k)``
        (e.g. :func:`formationkit.references.stack` of virtual-leader references).
    order:
        Relative degree r of the agents (4.22).
    observer:
        The :class:`~formationkit.estimation.observer.TrackingObserver` (c, h).
    estimator:
        The :class:`~formationkit.estimation.least_squares.LeastSquares` (mu, P0, projection).
    filter_bandwidth:
        lambda_filt of (4.8).
    theta_hat0:
        ``(N, m, m+1)`` initial estimates (checked: inside the projection set, nonsingular).
    """

    references: object
    observer: TrackingObserver
    order: int = eqx.field(static=True)

    def __init__(
        self,
        sensor: Sensor,
        references,
        order: int,
        observer,
        estimator,
        filter_bandwidth,
        theta_hat0,
    ):
        if "own_position" not in sensor.kinds:
            raise FormationError("sensor: the adaptive law needs own_position")
        if observer.order != order:
            raise FormationError(f"observer: order {observer.order} does not match r = {order}")
        self.n_agents = sensor.n_agents
        self.references = references
        self.order = int(order)
        self.observer = observer
        self.adaptation = ParameterEstimator(
            self.n_agents, order, estimator, filter_bandwidth, theta_hat0
        )

    def reads(self):
        """Every agent's own position, nothing along the edges."""
        return {"own_position": None}

    def init(self, y0: Measurements):
        p0 = y0.own_position
        n, m = p0.shape
        e0 = p0 - self.references(0.0)
        E_hat0 = jnp.zeros((n, m, self.order)).at[..., 0].set(e0)  # observer starts on e(0)
        return {**self.adaptation.init(p0), "E_hat": E_hat0}

    def _derivatives(self, t):
        return self.references.derivative(t, self.order)  # p_i*^(r), (N, m)

    def _nu(self, t, z):
        return self.observer.nu(z["E_hat"], self._derivatives(t))  # eq. (4.15)

    def command(self, t, y, z):
        return self.adaptation.control(z, self._nu(t, z))  # eq. (4.6)

    def rate(self, t, y, z):
        u = self.command(t, y, z)
        nu = self._nu(t, z)
        p = y.own_position
        e = p - self.references(t)
        return {
            **self.adaptation.rate(z, p, u),
            "E_hat": self.observer.rate(z["E_hat"], e, nu, self._derivatives(t)),  # eq. (4.19)
        }

    def record(self, t, y, z):
        return self.adaptation.record(z, y.own_position)

    def record_dims(self):
        return self.adaptation.record_dims()


PLANT = "brunovsky"
PLANT_FROM_SCENARIO = True
"""build_loop takes the scenario's [plant] table: the true alpha_i(t), beta_i and order r (4.22)."""

Positive = Annotated[float, Field(gt=0, allow_inf_nan=False)]
Finite = Annotated[float, Field(allow_inf_nan=False)]


class EstimatorParams(BaseModel):
    """Design values of the per-agent estimator (4.8)-(4.11), shared by both adaptive laws.

    ``filter_bandwidth`` is lambda_filt of (4.8); ``mu``, ``P0`` the resetting level and
    initial covariance of (4.9), ``resetting`` the reset target (``"mu"`` the thesis's
    rule, ``"P0"``, or ``"none"``: a smooth loop the adaptive solver can run);
    ``alpha_hat0``, ``beta_hat0`` the initial estimates; ``M1``, ``M2`` the projection
    bounds of (4.10) (diagonal signs from ``beta_hat0``). The thesis gives none but
    the estimates.
    """

    model_config = ConfigDict(extra="forbid", frozen=True)

    filter_bandwidth: Positive = 5.0
    mu: Positive = 3.0
    P0: Positive = 10.0
    resetting: Literal["mu", "P0", "none"] = "mu"
    alpha_hat0: list[Finite]
    beta_hat0: list[list[Finite]]
    M1: list[Positive]
    M2: list[Annotated[float, Field(ge=0, allow_inf_nan=False)]]


class Params(EstimatorParams):
    """Design values of the adaptive virtual-leader law (section 4.4.1); the thesis gives c only.

    ``c``: [c_0, ..., c_{r-1}] of (4.15) (section 4.5: c0 = 25, c1 = 15); the observer
    (4.19) gets the controller's poles times ``observer_speedup``; ``offsets`` the r_iv*
    of (3.2) (default: shape minus the leader's place); the estimator's fields are
    those of :class:`EstimatorParams`.
    """

    c: list[Positive] = Field(min_length=1)
    observer_speedup: Annotated[float, Field(gt=1, allow_inf_nan=False)] = 5.0
    offsets: list[list[Finite]] | None = None


PLANT_FIELDS = {"alpha": "plant.alpha", "beta": "plant.beta", "order": "plant.order"}
"""Scenario names of the Brunovsky plant's fields, for its error messages."""


def estimator_from_params(params: EstimatorParams, beta) -> tuple[LeastSquares, np.ndarray]:
    """The least squares (4.9)-(4.11) with the set S (4.10) and ``[alpha_hat0, beta_hat0]``.

    ``beta`` is the plant's
    true beta, whose diagonal signs S must share (Assumption 4.2.1: they are
    known). Returns the estimator and the ``(m, m+1)`` initial row block.

    Raises
    ------
    FormationError
        Naming the scenario field: ``law.beta_hat0`` of the wrong shape, with a
        zero diagonal entry or one whose sign differs from beta's, outside S or
        singular; ``law.M1``/``law.M2`` bounds that contradict each other.
    """
    from formationkit.control.setup import fields_renamed
    from formationkit.estimation.projection import BetaRowSet

    beta = np.asarray(beta, float)
    m = beta.shape[0]
    rows = params.beta_hat0
    if len(rows) != m or any(len(row) != m for row in rows) or len(params.alpha_hat0) != m:
        raise FormationError(f"law.beta_hat0: need an ({m}, {m}) matrix and {m} alpha_hat0 entries")
    beta_hat0 = np.asarray(rows, float)
    signs = np.sign(np.diag(beta_hat0))
    wrong = np.flatnonzero(signs != np.sign(np.diag(beta)))
    if wrong.size:
        j = int(wrong[0])
        raise FormationError(
            f"law.beta_hat0: diagonal entry [{j + 1}, {j + 1}] = {beta_hat0[j, j]:g} must have "
            f"the known sign of plant.beta[{j + 1}, {j + 1}] = {beta[j, j]:g} (Assumption 4.2.1)"
        )
    theta_row0 = np.concatenate([np.asarray(params.alpha_hat0, float)[:, None], beta_hat0], 1)
    renamed = {
        "beta_set.M1": "law.M1",
        "beta_set.M2": "law.M2",
        "estimator.theta_hat0": "law.beta_hat0",
    }
    with fields_renamed(renamed):
        projection = BetaRowSet(signs, params.M1, params.M2)
        estimator = LeastSquares(
            mu=params.mu, P0=params.P0, projection=projection, reset_to=params.resetting
        )
        estimator.init(theta_row0[None])
    return estimator, theta_row0


def build_loop(spec, motion, params: Params, initial, plant=None):
    """The adaptive virtual-leader loop on ``spec`` for the scenario's Brunovsky ``plant`` table.

    Every agent starts with the same estimates ``[alpha_hat0, beta_hat0]`` and at
    rest; it tracks p_i*(t) = p_v*(t) + r_iv* (3.2), p_v* = ``motion.reference``.
    """
    from formationkit.control.setup import fields_renamed, formation_loop
    from formationkit.dynamics.brunovsky import Brunovsky
    from formationkit.references import stack, virtual_leader

    if plant is None or plant.model != "brunovsky" or plant.beta is None:
        raise FormationError("plant.beta: the adaptive law needs a brunovsky plant with its beta")
    n, m, r = spec.n, spec.dim, plant.order
    with fields_renamed(PLANT_FIELDS):
        agents = Brunovsky(n, order=r, dim=m, alpha=plant.alpha, beta=np.asarray(plant.beta, float))
    if len(params.c) != r:
        raise FormationError(
            f"law.c: need r = {r} coefficients c_0..c_{r - 1}, got {len(params.c)}"
        )
    controller = TrackingObserver(params.c)
    ctrl_poles = controller.poles()[0]
    observer = TrackingObserver.from_poles(ctrl_poles, params.observer_speedup * ctrl_poles)
    estimator, theta_row0 = estimator_from_params(params, plant.beta)
    theta0 = np.broadcast_to(theta_row0, (n, m, m + 1))
    if params.offsets is not None:
        offsets = np.asarray(params.offsets, float)
        if offsets.shape != (n, m):
            raise FormationError(f"law.offsets: need ({n}, {m}), got {offsets.shape}")
    else:
        offsets = spec.shape - spec.shape[spec.roles().leader - 1]
    references = stack([virtual_leader(motion.reference, o) for o in offsets])
    sensor = Sensor(n, [], own_position=True, relative_position=False, distance=False)
    law = AdaptiveVirtualLeaderLaw(
        sensor, references, r, observer, estimator, params.filter_bandwidth, theta0
    )
    loop = formation_loop(spec, agents, sensor, law, references, range(1, n + 1))
    return loop, loop.initial_state(agents.initial_state(initial.positions))
