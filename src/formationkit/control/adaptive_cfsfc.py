"""Adaptive CFSFC of uncertain second-order agents, section 4.4.2, (4.23), Proposition 4.4.1.

The leader is a double integrator moving at the constant velocity v_c (u_1 = 0).
Each follower has the dynamics (4.22) with r = 2, p_i'' = alpha_i(t) + beta_i u_i,
unknown alpha_i and beta_i, and applies the certainty-equivalence input (4.6)
u_i = beta_hat_i^-1 (-alpha_hat_i + nu_i) with nu_i the CFSFC law (4.23), i.e.
(3.4) computed from its own velocity, its flocking neighbours' velocities and
its relative positions along the shape graph, and the estimates of the normalised
least squares (4.8)-(4.11) with projection and covariance resetting, driven by
its own position and input only.

The plant is the scenario's ``brunovsky`` chain of order 2 as it is: a scenario gives
alpha and beta per agent, the leader's row alpha = 0 and beta = I (a double integrator).
"""

from __future__ import annotations

import equinox as eqx
import jax.numpy as jnp
import numpy as np
from pydantic import Field

from formationkit.control.adaptive import (
    AdaptiveLaw,
    EstimatorParams,
    check_input_gain,
    least_squares_from_params,
    true_input_gain,
)
from formationkit.control.cfsfc import CFSFCLaw, CFSFCParams, Gain, Link
from formationkit.control.law import Tracking
from formationkit.control.problems import FormationProblem
from formationkit.dynamics.plant import ACCELERATION
from formationkit.errors import FormationError
from formationkit.estimation.adaptation import ESTIMATOR_VARIABLES, ParameterEstimator
from formationkit.measurements import Measurements


class AdaptiveCFSFCParams(EstimatorParams):
    """Adaptive CFSFC, section 4.4.2: the CFSFC nu_i (4.23) in the input (4.6), (4.8)-(4.11)."""

    flocking_gain: Gain = Field(
        1.0,
        description="k_f, weight of the alignment sum of the CFSFC nu_i (4.23), as in (3.4); "
        "(3.5) has 1, and the thesis gives no other value for chapter 4.",
    )
    shape_gain: Gain = Field(
        4.0,
        description="c in the shape potential V = (c/4) sum (d_ij^2 - d_ij*^2)^2 of (3.4), "
        "used in (4.23); (3.5) has c = 4.",
    )
    flocking_edges: list[Link] | None = Field(
        None,
        description="Links [i, j] of G_f, i != j: one touching the leader is one-way towards it, "
        "one between followers two-way. Default: the constraint edges of the formation.",
    )


class AdaptiveCFSFCLaw(AdaptiveLaw):
    """Adaptive CFSFC law (4.23) with (4.6), (4.8)-(4.11): CFSFC nu_i, certainty-equivalence u_i.

    Built from a scenario by :meth:`build` (graphs, sensing and the leader's velocity
    as for :class:`~formationkit.control.cfsfc.CFSFCLaw`).

    Parameters
    ----------
    cfsfc:
        The :class:`~formationkit.control.cfsfc.CFSFCLaw` whose command is nu_i (4.23)
        (its sensor must also provide ``own_position`` for the estimator).
    params:
        The validated :class:`AdaptiveCFSFCParams`; its estimator fields are read here (the
        CFSFC part's are ``cfsfc``'s): the least squares with the set S (4.10), every
        agent's estimates starting at ``[alpha_hat0, beta_hat0]`` (the leader's too, kept
        but unused: u_1 = 0), and lambda_filt of (4.8), the filters of order r = 2.

    Raises
    ------
    FormationError
        Those of :func:`~formationkit.control.adaptive.least_squares_from_params`.
    """

    name = "adaptive_cfsfc"
    Params = AdaptiveCFSFCParams
    problem = FormationProblem
    input = ACCELERATION
    default_plant = "brunovsky"
    measurements = ("own_position", "own_velocity", "relative_position", "neighbour_velocity")
    references = ("constant_velocity",)
    variables = {**CFSFCLaw.variables, **ESTIMATOR_VARIABLES}
    figures = (
        "paths",
        "formation_totals",
        "distance_error",
        "velocity_error",
        "velocities",
        "prediction_error",
    )

    n_agents: int = eqx.field(static=True)
    cfsfc: CFSFCLaw
    leader: int = eqx.field(static=True)

    def __init__(self, cfsfc: CFSFCLaw, params: AdaptiveCFSFCParams):
        n = cfsfc.n_agents
        self.n_agents = n
        self.cfsfc = cfsfc
        self.leader = cfsfc.leader
        estimator, theta_row0 = least_squares_from_params(params)
        theta0 = np.repeat(theta_row0[None], n, axis=0)
        self.adaptation = ParameterEstimator(
            n, 2, estimator, params.filter_bandwidth, theta0, checked=True
        )

    @property
    def leader_index(self) -> int:
        """The leader, 0-based."""
        return self.leader - 1

    def reads(self):
        """What CFSFC reads, and every agent's own position for its estimator."""
        return {**self.cfsfc.reads(), "own_position": None}

    def init(self, y0: Measurements):
        if y0.own_position is None:
            raise FormationError("the adaptive CFSFC law needs own_position", field="sensor")
        return self.adaptation.init(y0.own_position)

    def command(self, t, y, z):
        nu = self.cfsfc.command(t, y, {})  # eq. (4.23): nu_i from (3.4); 0 for the leader
        u = self.adaptation.control(z, nu)  # eq. (4.6)
        return u.at[self.leader_index].set(0.0)  # the leader: u_1 = 0, v_1 = v_c

    def rate(self, t, y, z):
        return self.adaptation.rate(z, y.own_position, self.command(t, y, z))

    def record(self, t, y, z):
        used = jnp.ones(self.n_agents).at[self.leader_index].set(0.0)  # u_1 = 0
        return {**self.cfsfc.record(t, y, {}), **self.adaptation.record(z, y.own_position, used)}

    def tracking(self) -> Tracking | None:
        """The leader's tracking error, as for CFSFC."""
        return self.cfsfc.tracking()

    def initial_plant_state(self, plant, initial) -> dict:
        """As for CFSFC: the leader starts at p_1*'(0), the followers as given (default at rest)."""
        return self.cfsfc.initial_plant_state(plant, initial)

    @classmethod
    def build(cls, problem, params, sensor, plant):
        """Adaptive CFSFC (4.23): :meth:`CFSFCLaw.build` on the same sensor, and the estimators.

        Every agent's estimator starts at ``[alpha_hat0, beta_hat0]``; the leader's runs
        but is unused (u_1 = 0), started where the followers' are so that it starts
        inside the projection set as theirs do. FormationError as for CFSFC, and those of
        :func:`~formationkit.control.adaptive.check_input_gain` (on ``plant.beta`` when a
        follower's true beta has a diagonal sign other than ``beta_hat0``'s, Assumption
        4.2.1) and of the constructor.
        """
        # the CFSFC part's values, checked by ``params`` with CFSFCParams's own types
        base = CFSFCParams.model_construct(
            flocking_gain=params.flocking_gain,
            shape_gain=params.shape_gain,
            flocking_edges=params.flocking_edges,
        )
        cfsfc = CFSFCLaw.build(problem, base, sensor, plant)
        followers = [a for a in range(cfsfc.n_agents) if a != cfsfc.leader_index]
        check_input_gain(params, true_input_gain(plant), followers)
        return cls(cfsfc, params)
