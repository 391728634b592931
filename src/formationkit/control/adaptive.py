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

from typing import Annotated

import equinox as eqx
import jax.numpy as jnp
import numpy as np
from pydantic import AfterValidator, BaseModel, ConfigDict, Field, ValidationInfo, field_validator

from formationkit.control.law import Law, Tracking
from formationkit.control.problems import FormationProblem
from formationkit.control.setup import fields_renamed
from formationkit.dynamics.plant import ANY_DERIVATIVE
from formationkit.errors import FormationError
from formationkit.estimation.adaptation import ESTIMATOR_VARIABLES, ParameterEstimator
from formationkit.estimation.least_squares import LeastSquares
from formationkit.estimation.least_squares_settings import (
    LeastSquaresSettings,
    ResetLevel,
    ResetTarget,
    ScalarCovariance,
    check_reset_level,
)
from formationkit.estimation.observer import TrackingObserver, controller_poles, hurwitz_gain
from formationkit.estimation.projection import BetaRowSet
from formationkit.measurements import Measurements


class AdaptiveLaw(Law):
    """Abstract base of chapter 4's certainty-equivalence laws (4.6) on a ParameterEstimator.

    Each agent runs its own estimator; after each step the law applies its covariance
    resetting and projection (4.9)-(4.10), a jump (``has_reset``) unless resetting is off.
    """

    adaptation: ParameterEstimator

    @property
    def has_reset(self) -> bool:
        """Covariance resetting jumps after each step; without it the loop is a smooth ODE."""
        return self.adaptation.resets

    def reset(self, t, y, z):
        return self.adaptation.reset(z)  # covariance resetting (4.9), projection (4.10)


Positive = Annotated[float, Field(gt=0, allow_inf_nan=False)]
Finite = Annotated[float, Field(allow_inf_nan=False)]


def _square_with_nonzero_diagonal(rows):
    """``beta_hat0`` as it is if it is a square matrix whose diagonal has no zero."""
    m = len(rows)
    if m == 0 or any(len(row) != m for row in rows):
        lengths = [len(row) for row in rows]
        raise ValueError(f"must be a square m x m matrix, got rows of lengths {lengths}")
    zero = [j for j in range(m) if rows[j][j] == 0]
    if zero:
        j = zero[0]
        raise ValueError(
            f"diagonal entry [{j + 1}, {j + 1}] = 0 must be nonzero, with the known sign of "
            "beta's (Assumption 4.2.1)"
        )
    return rows


class EstimatorParams(BaseModel):
    """Per-agent estimator of both adaptive laws: least squares (4.8)-(4.11), projection (4.10).

    ``mu``, ``resetting`` and ``P0`` have the types of
    :class:`~formationkit.estimation.least_squares_settings.LeastSquaresSettings`, and
    ``P0`` its check against ``mu``
    (:func:`~formationkit.estimation.least_squares_settings.check_reset_level`): the
    estimator built of them (:meth:`least_squares`) checks nothing again.
    """

    model_config = ConfigDict(extra="forbid", frozen=True)

    filter_bandwidth: Positive = Field(
        5.0,
        description="lambda_filt (1/s) of the filters F = lambda^r / (s + lambda)^r of the "
        "parametric model (4.8). The thesis gives none: formationkit's choice.",
    )
    mu: ResetLevel = Field(
        3.0,
        description="Resetting level mu of (4.9): P is reset wherever lambda_min(P) < mu. "
        "The thesis gives no value: formationkit's choice.",
    )
    resetting: ResetTarget = Field(
        "mu",
        description="'mu': P = mu I whenever lambda_min(P) < mu, the thesis's rule of (4.9); "
        "'P0': reset to P0 I (then P0 >= mu); 'none': no resetting, a smooth loop that "
        "simulation.method = 'adaptive' can run.",
    )
    P0: ScalarCovariance = Field(
        10.0,
        validate_default=True,  # checked against the fields before it
        description="Initial covariance P(0) = P0 I of (4.9), also the reset value with "
        "resetting = 'P0'. The thesis gives none: formationkit's choice.",
    )
    alpha_hat0: list[Finite] = Field(
        description="Initial estimate alpha_hat(0), m numbers (one per input channel), the "
        "same for every agent; the thesis gives it for its simulations (section 4.5).",
    )
    beta_hat0: Annotated[list[list[Finite]], AfterValidator(_square_with_nonzero_diagonal)] = Field(
        description="Initial estimate beta_hat(0), an m x m matrix, the same for every "
        "agent: inside the set S of (4.10) and nonsingular; the signs of its diagonal "
        "(nonzero) are the known signs of beta_i's (Assumption 4.2.1). The thesis gives "
        "it (section 4.5).",
    )
    M1: list[Positive] = Field(
        description="Bounds M_j1 > 0 of the projection set S (4.10), one per channel j: "
        "sgn(beta_jj) beta_hat_jj >= M_j1. Needs (m - 1) M_j2 < M_j1, so every beta_hat in "
        "S is nonsingular. The thesis gives none: formationkit's choice per scenario.",
    )
    M2: list[Annotated[float, Field(ge=0, allow_inf_nan=False)]] = Field(
        description="Bounds M_j2 >= 0 of the projection set S (4.10), one per channel j: "
        "abs(beta_hat_jk) <= M_j2 for k != j. The thesis gives none: formationkit's choice.",
    )

    @field_validator("beta_hat0")
    @classmethod
    def _one_row_per_alpha(cls, beta_hat0, info: ValidationInfo):
        alpha = info.data.get("alpha_hat0")
        if alpha is not None and len(alpha) != len(beta_hat0):
            raise ValueError(
                f"must have one row per entry of alpha_hat0 ({len(alpha)}), got {len(beta_hat0)}"
            )
        return beta_hat0

    @field_validator("P0")
    @classmethod
    def _fits_mu(cls, P0, info: ValidationInfo):
        if "mu" in info.data and "resetting" in info.data:
            check_reset_level(P0, info.data["mu"], info.data["resetting"], "resetting")
        return P0

    def least_squares(self) -> LeastSquaresSettings:
        """The settings of the least squares (4.9), of these checked values."""
        return LeastSquaresSettings.model_construct(mu=self.mu, P0=self.P0, reset_to=self.resetting)


class AdaptiveVirtualLeaderParams(EstimatorParams):
    """Adaptive virtual-leader law, section 4.4.1: (4.6), (4.8)-(4.11), (4.15), (4.19)."""

    c: Annotated[list[Positive], AfterValidator(hurwitz_gain)] = Field(
        min_length=1,
        description="Controller coefficients [c_0, ..., c_{r-1}] of (4.15), one per derivative "
        "(r the plant's order), with s^r + c_{r-1} s^{r-1} + ... + c_0 Hurwitz; section 4.5 "
        "has c_0 = 25, c_1 = 15.",
    )
    observer_speedup: Annotated[float, Field(gt=1, allow_inf_nan=False)] = Field(
        5.0,
        description="Factor > 1: the observer (4.19) gets the controller's poles times this "
        "factor. The thesis gives none: formationkit's choice.",
    )
    offsets: list[list[Finite]] | None = Field(
        None,
        description="The offsets r_iv* of (3.2), one vector per agent: p_i*(t) = p_v*(t) + "
        "r_iv*, p_v* the leader's reference. None: the shape minus the leader's place in it.",
    )


def true_input_gain(plant) -> np.ndarray:
    """The plant's true beta_i of (4.22), ``(N, m, m)``: only its diagonal signs are used.

    FormationError on ``plant.model`` for a plant that declares no input gain.
    """
    beta = plant.input_gain()
    if beta is None:
        raise FormationError(
            f"plant {plant.name!r} declares no input gain beta, whose diagonal signs the "
            "estimator must know (Assumption 4.2.1)",
            field="plant.model",
        )
    n, m = plant.n_agents, plant.dim
    return np.broadcast_to(np.asarray(beta, dtype=float), (n, m, m))


def check_input_gain(params: EstimatorParams, beta, agents) -> None:
    """Refuse estimates that do not fit the plant's true beta ``(N, m, m)``.

    FormationError on ``law.beta_hat0`` when ``beta_hat0`` is not m x m or ``alpha_hat0``
    not of m entries; on ``plant.beta`` when the diagonal signs of ``beta`` of one of
    ``agents`` (0-based, those whose input (4.6) applies the estimates) are not those of
    ``beta_hat0``, which S takes (Assumption 4.2.1: they are known).
    """
    beta = np.asarray(beta, float)
    m = beta.shape[-1]
    if len(params.beta_hat0) != m or len(params.alpha_hat0) != m:
        raise FormationError(
            f"need an ({m}, {m}) matrix and {m} alpha_hat0 entries", field="law.beta_hat0"
        )
    beta_hat0 = np.asarray(params.beta_hat0, float)
    signs = np.sign(np.diag(beta_hat0))
    for a in agents:
        wrong = np.flatnonzero(np.sign(np.diag(beta[a])) != signs)
        if wrong.size:
            j = int(wrong[0])
            raise FormationError(
                f"agent {a + 1}: beta_{j + 1}{j + 1} = {beta[a, j, j]:g} has not the sign of "
                f"law.beta_hat0[{j + 1}, {j + 1}] = {beta_hat0[j, j]:g}, the known sign "
                "(Assumption 4.2.1)",
                field="plant.beta",
            )


def least_squares_from_params(params: EstimatorParams) -> tuple[LeastSquares, np.ndarray]:
    """The least squares (4.9)-(4.11) with the set S (4.10) and ``[alpha_hat0, beta_hat0]``.

    Returns the estimator and the ``(m, m+1)`` initial row block. The values were checked
    by ``params``; what they do not check alone is checked here, once.

    Raises
    ------
    FormationError
        ``law.M1``/``law.M2`` bounds that do not fit beta_hat0's rows or contradict each
        other; ``law.beta_hat0`` outside S.
    """
    beta_hat0 = np.asarray(params.beta_hat0, float)
    signs = np.sign(np.diag(beta_hat0))
    theta_row0 = np.concatenate([np.asarray(params.alpha_hat0, float)[:, None], beta_hat0], 1)
    renamed = {
        "beta_set.M1": "law.M1",
        "beta_set.M2": "law.M2",
        "estimator.theta_hat0": "law.beta_hat0",
    }
    with fields_renamed(renamed):
        projection = BetaRowSet(signs, params.M1, params.M2, checked=True)
        estimator = LeastSquares(projection, settings=params.least_squares())
        estimator.check_start(theta_row0[None])
    return estimator, theta_row0


def estimator_from_params(params: EstimatorParams, beta, agents) -> tuple[LeastSquares, np.ndarray]:
    """:func:`check_input_gain` and :func:`least_squares_from_params`: the estimator of
    ``params`` for a plant whose true beta is ``beta`` ``(N, m, m)``, checked against the
    diagonal signs of ``agents`` (0-based). Returns the estimator and the ``(m, m+1)``
    initial row block."""
    check_input_gain(params, beta, agents)
    return least_squares_from_params(params)


class AdaptiveVirtualLeaderLaw(AdaptiveLaw):
    """Adaptive virtual-leader law of section 4.4.1: (4.6), (4.8)-(4.11), (4.15), (4.19) per agent.

    Internal state per agent: ``theta_hat`` ``(N, m, m+1)`` (row j =
    ``[alpha_hat_j, beta_hat_j^T]``), ``P`` ``(N, m+1, m+1)``, the filter states
    of p (``(N, m, r)``) and of ``[1, u^T]`` (``(N, m+1, r)``), and the observer
    state ``E_hat`` ``(N, m, r)``. Agent i reads only ``own_position[i]`` and t.

    Built from a scenario by :meth:`build`, on the chains (4.22) of its ``[plant]``.

    Parameters
    ----------
    sensor:
        Must provide ``own_position``.
    references:
        ``t -> (N, m)`` desired positions p_i*(t), with ``derivative(t, k)``
        (e.g. :func:`formationkit.references.stack` of virtual-leader references); kept as
        ``targets`` (the class variable ``references`` names the leader motions it follows).
    order:
        Relative degree r of the agents (4.22).
    params:
        The checked :class:`AdaptiveVirtualLeaderParams`: r coefficients ``c`` of (4.15),
        the observer (4.19) at ``observer_speedup`` times the controller's poles, the least
        squares with the set S and the initial estimates ``[alpha_hat0, beta_hat0]`` of
        every agent (:func:`least_squares_from_params`) and lambda_filt of (4.8).

    Raises
    ------
    FormationError
        ``sensor`` without ``own_position``; ``law.c`` not of r coefficients; and those of
        :func:`least_squares_from_params`.
    """

    name = "adaptive_virtual_leader"
    Params = AdaptiveVirtualLeaderParams
    problem = FormationProblem
    input = ANY_DERIVATIVE
    default_plant = "brunovsky"
    measurements = ("own_position",)
    references = ("trajectory",)
    variables = dict(ESTIMATOR_VARIABLES)
    figures = ("paths", "tracking_error", "prediction_error", "parameter_error")

    n_agents: int = eqx.field(static=True)
    targets: object
    observer: TrackingObserver
    order: int = eqx.field(static=True)

    def __init__(self, sensor, references, order: int, params: AdaptiveVirtualLeaderParams):
        if "own_position" not in sensor.kinds:
            raise FormationError("the adaptive law needs own_position", field="sensor")
        if len(params.c) != order:
            raise FormationError(
                f"need r = {order} coefficients c_0..c_{order - 1}, got {len(params.c)}",
                field="law.c",
            )
        self.n_agents = sensor.n_agents
        self.targets = references
        self.order = int(order)
        poles = controller_poles(params.c)  # the observer's: observer_speedup times these
        self.observer = TrackingObserver.from_poles(
            poles, params.observer_speedup * poles, checked=True
        )
        estimator, theta_row0 = least_squares_from_params(params)
        m = theta_row0.shape[0]
        theta0 = np.broadcast_to(theta_row0, (self.n_agents, m, m + 1))
        self.adaptation = ParameterEstimator(
            self.n_agents, order, estimator, params.filter_bandwidth, theta0, checked=True
        )

    def reads(self):
        """Every agent's own position, nothing along the edges."""
        return {"own_position": None}

    def init(self, y0: Measurements):
        p0 = y0.own_position
        n, m = p0.shape
        e0 = p0 - self.targets(0.0)
        E_hat0 = jnp.zeros((n, m, self.order)).at[..., 0].set(e0)  # observer starts on e(0)
        return {**self.adaptation.init(p0), "E_hat": E_hat0}

    def _derivatives(self, t):
        return self.targets.derivative(t, self.order)  # p_i*^(r), (N, m)

    def _nu(self, t, z):
        return self.observer.nu(z["E_hat"], self._derivatives(t))  # eq. (4.15)

    def command(self, t, y, z):
        return self.adaptation.control(z, self._nu(t, z))  # eq. (4.6)

    def rate(self, t, y, z):
        u = self.command(t, y, z)
        nu = self._nu(t, z)
        p = y.own_position
        e = p - self.targets(t)
        return {
            **self.adaptation.rate(z, p, u),
            "E_hat": self.observer.rate(z["E_hat"], e, nu, self._derivatives(t)),  # eq. (4.19)
        }

    def record(self, t, y, z):
        return self.adaptation.record(z, y.own_position)

    def tracking(self) -> Tracking:
        """Every agent's tracking error ||p_i - p_i*(t)|| (Corollary 4.4.1)."""
        return Tracking(self.targets, tuple(range(1, self.n_agents + 1)))

    @classmethod
    def build(cls, problem, params, sensor, plant):
        """The adaptive virtual-leader law on the problem for the chains (4.22) of ``plant``.

        r is the order of the plant's input; every agent starts with the same estimates
        ``[alpha_hat0, beta_hat0]`` and tracks p_i*(t) = p_v*(t) + r_iv* (3.2), p_v* the
        leader's reference. FormationError on ``law.offsets``, those of
        :func:`check_input_gain` (the plant's dim and the signs of its beta) and of the
        constructor.
        """
        from formationkit.references import stack, virtual_leader

        spec = problem.spec
        n, m, r = spec.n, spec.dim, int(plant.input.order)
        check_input_gain(params, true_input_gain(plant), range(n))
        if params.offsets is not None:
            offsets = np.asarray(params.offsets, float)
            if offsets.shape != (n, m):
                raise FormationError(f"need ({n}, {m}), got {offsets.shape}", field="law.offsets")
        else:
            offsets = spec.shape - spec.shape[spec.roles().leader - 1]
        references = stack([virtual_leader(problem.motion.reference, o) for o in offsets])
        return cls(sensor, references, r, params)
