"""Adaptive CFSFC of uncertain second-order agents, section 4.4.2, (4.23), Proposition 4.4.1.

The leader is a double integrator moving at the constant velocity v_c (u_1 = 0).
Each follower has the dynamics (4.22) with r = 2, p_i'' = alpha_i(t) + beta_i u_i,
unknown alpha_i and beta_i, and applies the certainty-equivalence input (4.6)
u_i = beta_hat_i^-1 (-alpha_hat_i + nu_i) with nu_i the CFSFC law (4.23), i.e.
(3.4) computed from its own velocity, its flocking neighbours' velocities and
its relative positions along the shape graph, and the estimates of the normalised
least squares (4.8)-(4.11) with projection and covariance resetting, driven by
its own position and input only.
"""

from __future__ import annotations

from typing import Annotated

import equinox as eqx
import jax.numpy as jnp
import numpy as np
from pydantic import Field

from formationkit.control.adaptive import AdaptiveLaw, EstimatorParams
from formationkit.control.cfsfc import CFSFCLaw
from formationkit.errors import FormationError
from formationkit.estimation.adaptation import ParameterEstimator
from formationkit.sensing import Measurements


class AdaptiveCFSFCLaw(AdaptiveLaw):
    """Adaptive CFSFC law (4.23) with (4.6), (4.8)-(4.11): CFSFC nu_i, certainty-equivalence u_i.

    Parameters
    ----------
    cfsfc:
        The :class:`~formationkit.control.cfsfc.CFSFCLaw` whose command is nu_i (4.23)
        (its sensor must also provide ``own_position`` for the estimator).
    estimator:
        :class:`~formationkit.estimation.least_squares.LeastSquares` (mu, P0, projection).
    filter_bandwidth:
        lambda_filt of (4.8); the filters have order r = 2.
    theta_hat0:
        ``(N, m, m+1)`` initial estimates (the leader's row is kept but unused: u_1 = 0).
    """

    cfsfc: CFSFCLaw
    leader: int = eqx.field(static=True)

    def __init__(self, cfsfc: CFSFCLaw, estimator, filter_bandwidth, theta_hat0):
        self.n_agents = cfsfc.n_agents
        self.cfsfc = cfsfc
        self.leader = cfsfc.leader
        self.adaptation = ParameterEstimator(
            self.n_agents, 2, estimator, filter_bandwidth, theta_hat0
        )

    def reads(self):
        """What CFSFC reads, and every agent's own position for its estimator."""
        return {**self.cfsfc.reads(), "own_position": None}

    def init(self, y0: Measurements):
        if y0.own_position is None:
            raise FormationError("sensor: the adaptive CFSFC law needs own_position")
        return self.adaptation.init(y0.own_position)

    def command(self, t, y, z):
        nu = self.cfsfc.command(t, y, {})  # eq. (4.23): nu_i from (3.4); 0 for the leader
        u = self.adaptation.control(z, nu)  # eq. (4.6)
        return u.at[self.leader - 1].set(0.0)  # the leader: u_1 = 0, v_1 = v_c

    def rate(self, t, y, z):
        return self.adaptation.rate(z, y.own_position, self.command(t, y, z))

    def record(self, t, y, z):
        used = jnp.ones(self.n_agents).at[self.leader - 1].set(0.0)  # u_1 = 0
        return {**self.cfsfc.record(t, y, {}), **self.adaptation.record(z, y.own_position, used)}

    def record_dims(self):
        return {**self.cfsfc.record_dims(), **self.adaptation.record_dims()}


PLANT = "brunovsky"
PLANT_FROM_SCENARIO = True
"""build_loop takes the scenario's [plant] table: the followers' true alpha_i(t), beta_i (r = 2)."""

_Positive = Annotated[float, Field(gt=0, allow_inf_nan=False)]


class Params(EstimatorParams):
    """Design values of adaptive CFSFC (section 4.4.2); the thesis gives none beyond (3.5).

    ``flocking_gain``, ``shape_gain``, ``flocking_edges`` as for CFSFC (3.4)-(3.5);
    the estimator's fields are those of
    :class:`~formationkit.control.adaptive.EstimatorParams` (``alpha_hat0``,
    ``beta_hat0``: every follower's initial estimates).
    """

    flocking_gain: _Positive = 1.0
    shape_gain: _Positive = 4.0
    flocking_edges: list[tuple[int, int]] | None = None


def build_loop(spec, motion, params: Params, initial, plant=None):
    """Adaptive CFSFC (4.23) on ``spec``: a double-integrator leader at v_c, followers (4.22).

    The followers' alpha_i, beta_i come from the scenario's ``brunovsky`` plant
    table (order 2); the leader's are 0 and I (its u_1 = 0). Graphs, sensing and
    the leader's velocity are those of :func:`formationkit.control.cfsfc.build_loop`.
    """
    from formationkit.control import cfsfc
    from formationkit.control.adaptive import PLANT_FIELDS, estimator_from_params
    from formationkit.control.setup import fields_renamed, formation_loop
    from formationkit.dynamics.brunovsky import Brunovsky
    from formationkit.sensing import Sensor

    if plant is None or plant.model != "brunovsky" or plant.beta is None:
        raise FormationError("plant.beta: adaptive CFSFC needs a brunovsky plant with its beta")
    if plant.order != 2:
        raise FormationError(f"plant.order: adaptive CFSFC is for r = 2, got {plant.order}")
    with fields_renamed(PLANT_FIELDS):  # the followers' shared alpha, beta against (4.22)
        Brunovsky(1, order=2, dim=spec.dim, alpha=plant.alpha, beta=np.asarray(plant.beta, float))
    base = cfsfc.Params(
        flocking_gain=params.flocking_gain,
        shape_gain=params.shape_gain,
        flocking_edges=params.flocking_edges,
    )
    base_loop, (x0, _) = cfsfc.build_loop(spec, motion, base, initial)
    n, m = spec.n, spec.dim
    old = base_loop.sensor
    sensor = Sensor(
        n,
        old.edges,
        own_position=True,
        own_velocity=True,
        relative_position=True,
        distance=False,
        neighbour_velocity=True,
    )
    law_cfsfc = base_loop.law  # its edge indices follow old.edges, the same order as sensor's
    leader = law_cfsfc.leader
    estimator, follower = estimator_from_params(params, plant.beta)
    # The leader's estimator runs but is unused (u_1 = 0); it starts where the
    # followers' do, so that it starts inside the projection set as theirs does.
    theta0 = np.repeat(follower[None], n, axis=0)
    law = AdaptiveCFSFCLaw(law_cfsfc, estimator, params.filter_bandwidth, theta0)
    alpha = [list(plant.alpha) if plant.alpha is not None else [0.0] * m for _ in range(n)]
    alpha[leader - 1] = [0.0] * m
    beta = np.repeat(np.asarray(plant.beta, float)[None], n, axis=0)
    beta[leader - 1] = np.eye(m)
    agents = Brunovsky(n, order=2, dim=m, alpha=alpha, beta=beta)
    loop = formation_loop(spec, agents, sensor, law, base_loop.reference, base_loop.tracked_agents)
    x = agents.initial_state(x0["position"], velocity=x0["velocity"])
    return loop, loop.initial_state(x)
