"""Speed-profile laws of thesis section 3.6.2, eqs. (3.35)-(3.39): leader and first follower.

The leader's speed is cut by the Gaussian "backward" function f_12 of the
first follower's error (3.35), so that it waits for a follower that lags far
behind (a spring-like action); the follower speeds up by up to alpha_2 when it
lags. Sign conventions (the thesis writes delta_ij = [x~_ij, y~_ij] (3.38)
without spelling them out; these make e_1 and e_2 point where (3.37), (3.39)
and the proof (B.8) need them):

* delta_1f = p_1 - p_1f: the leader's error to its final point, so
  e_1 = -delta_1f / ||delta_1f|| points to the goal (3.37);
* delta_12 = r_12 - r_12* = (p_1 - r_12*) - p_2 = p_2* - p_2 with
  r_12 = p_1 - p_2: the follower's error to its desired position, so
  e_2 = delta_12 / ||delta_12|| points the follower towards it (3.39), and
  delta_12' = v_1 - v_2 as in (B.8).

beta in (3.37) and (3.39) is the switching function gamma of (3.7). Only the
two-agent case of the thesis is implemented.
"""

from __future__ import annotations

from typing import Annotated

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from formationkit.control.hierarchical import (
    GoalReference,
    leader_targets,
    safe_unit,
    switching_gamma,
)
from formationkit.control.setup import FormationSpec, InitialState, LeaderMotion, formation_loop
from formationkit.errors import FormationError
from formationkit.sensing import Measurements, Sensor
from formationkit.sim.system import Law

PLANT = "single_integrator"


def backward_function(r, sigma):
    """The Gaussian backward function f_ij(r) = exp(-r^2 / (2 sigma^2)) of eq. (3.35)."""
    return jnp.exp(-(r * r) / (2.0 * sigma * sigma))  # eq. (3.35)


class SpeedProfileLaw(Law):
    """Leader (3.37) and first follower (3.39) with the backward function (3.35), integrators (2.1).

    Leader: v_1 = s_1 e_1, s_1 = vbar_1 f_12(||delta_12||) gamma(||delta_1f||),
    e_1 = -delta_1f / ||delta_1f||. It reads its own position (GPS), its final
    point and r_12 = p_1 - p_2 along its sensing edge (1, 2), from which it
    computes delta_12 = r_12 - r_12*.

    First follower: v_2 = s_2 e_2, s_2 = (vbar_1 + (1 - f_12) alpha_2) gamma(||delta_12||),
    e_2 = delta_12 / ||delta_12||. It reads r_21 = p_2 - p_1 along (2, 1):
    delta_12 = -r_21 - r_12*. It knows vbar_1 and sigma (Assumption 3.6.1).
    The module docstring gives the sign conventions of (3.38).

    Parameters
    ----------
    sensor:
        With ``own_position``, ``relative_position`` and the edges (1, 2), (2, 1)
        (leader and follower numbered as in ``leader``, ``first``).
    leader, first:
        The two agents, 1-based.
    r12_star:
        r_12* = p_1* - p_2*.
    goal:
        p_1f.
    vbar_1, alpha_2, sigma, eps_f:
        > 0.
    """

    vbar_1: jax.Array
    alpha_2: jax.Array
    sigma: jax.Array
    eps_f: jax.Array
    goal: jax.Array
    r12_star: jax.Array
    leader: int = eqx.field(static=True)
    first: int = eqx.field(static=True)
    edge_12: int = eqx.field(static=True)
    edge_21: int = eqx.field(static=True)

    def __init__(
        self, sensor: Sensor, leader: int, first: int, r12_star, goal, vbar_1, alpha_2, sigma, eps_f
    ):
        self.n_agents = sensor.n_agents
        if self.n_agents != 2:
            raise FormationError(
                f"n_agents: the speed-profile law (3.37)-(3.39) is for 2 agents, "
                f"got {self.n_agents}"
            )
        if not {"own_position", "relative_position"} <= set(sensor.kinds):
            raise FormationError(
                "sensor: the speed-profile law needs own_position and relative_position"
            )
        for name, value in (
            ("vbar_1", vbar_1),
            ("alpha_2", alpha_2),
            ("sigma", sigma),
            ("eps_f", eps_f),
        ):
            if not (np.isfinite(value) and value > 0):
                raise FormationError(f"{name}: must be > 0, got {value}")
        self.leader, self.first = leader - 1, first - 1
        self.edge_12, self.edge_21 = (
            sensor.edge_index(leader, first),
            sensor.edge_index(first, leader),
        )
        self.r12_star = jnp.asarray(r12_star, dtype=jnp.float64)
        self.goal = jnp.asarray(goal, dtype=jnp.float64)
        self.vbar_1, self.alpha_2 = jnp.asarray(float(vbar_1)), jnp.asarray(float(alpha_2))
        self.sigma, self.eps_f = jnp.asarray(float(sigma)), jnp.asarray(float(eps_f))

    def reads(self):
        """The leader's own position; the relative positions of edges (1, 2) and (2, 1)."""
        return {"own_position": [self.leader], "relative_position": [self.edge_12, self.edge_21]}

    def parts(self, y: Measurements) -> dict:
        """delta_1f, delta_12 (each agent's own), f_12 and the speeds s_1, s_2 of (3.37), (3.39)."""
        delta_1f = y.take("own_position", self.leader) - self.goal
        r_12 = y.take("relative_position", self.edge_12)
        r_21 = y.take("relative_position", self.edge_21)
        delta_12_leader = r_12 - self.r12_star  # eq. (3.38), leader's view
        delta_12 = -r_21 - self.r12_star  # eq. (3.38), follower's view
        e_1, n_1f = safe_unit(-delta_1f)
        e_2, n_12 = safe_unit(delta_12)
        f_leader = backward_function(safe_unit(delta_12_leader)[1], self.sigma)
        f_12 = backward_function(n_12, self.sigma)
        s_1 = self.vbar_1 * f_leader * switching_gamma(n_1f, self.eps_f)  # eq. (3.37)
        s_2 = (self.vbar_1 + (1.0 - f_12) * self.alpha_2) * switching_gamma(
            n_12, self.eps_f
        )  # eq. (3.39)
        return dict(
            delta_1f=delta_1f, delta_12=delta_12, f_12=f_leader, s_1=s_1, s_2=s_2, e_1=e_1, e_2=e_2
        )

    def command(self, t, y, z):
        q = self.parts(y)
        u = jnp.zeros((2, self.goal.shape[-1]))
        return (
            u.at[self.leader].set(q["s_1"] * q["e_1"]).at[self.first].set(q["s_2"] * q["e_2"])
        )  # eq. (3.36)

    def record(self, t, y, z):
        q = self.parts(y)
        return {k: q[k] for k in ("delta_1f", "delta_12", "f_12", "s_1", "s_2")}

    def record_dims(self):
        return {"delta_1f": ("axis",), "delta_12": ("axis",), "f_12": (), "s_1": (), "s_2": ()}


Positive = Annotated[float, Field(gt=0, allow_inf_nan=False)]


class Params(BaseModel):
    """Parameters of the speed-profile laws (3.35)-(3.39)."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    vbar_1: Positive = Field(
        1.0, description="The leader's top speed vbar_1 (default 1; the thesis gives none)."
    )
    alpha_2: Positive = Field(
        0.1,
        description="alpha_2 of (3.39), 'small' (default 0.1); the follower's top speed is "
        "vbar_1 + alpha_2.",
    )
    sigma: Positive = Field(
        1.0, description="sigma of (3.35), a length (default 1; the thesis gives none)."
    )
    eps_f: Positive = Field(
        0.05, description="eps_f of the switching function (3.7) (default 0.05)."
    )
    goal_time: Annotated[float, Field(ge=0, allow_inf_nan=False)] | None = Field(
        None,
        description="Time t_f at which p_1*(t_f) is the final point when the scenario "
        "gives no final_point.",
    )


def build_loop(spec: FormationSpec, motion: LeaderMotion, params: Params, initial: InitialState):
    """The two-agent speed-profile loop (3.37)-(3.39): single integrators, edges (1, 2) and (2, 1).

    Records ``delta_1f``, ``delta_12``, ``f_12``, ``s_1``, ``s_2``, the
    ``distance_error`` of the edge and the leader's ``tracking_error``
    ||p_1 - p_1f||. FormationError naming the field for any graph other than
    one leader and one first follower, or a missing final point.
    """
    from formationkit.dynamics import SingleIntegrator

    if spec.n != 2 or len(spec.edges) != 1:
        raise FormationError(
            "formation.edges: the speed-profile law (3.37)-(3.39) is for a leader and a first "
            f"follower (N = 2, one edge such as (2, 1)), got N = {spec.n} with edges "
            f"{list(spec.edges)}"
        )
    first, leader = spec.edges[0]
    targets = leader_targets(motion, params.goal_time)
    if len(targets) > 1:
        raise FormationError(
            "reference.waypoints: the speed-profile law goes to its final point only"
        )
    sensor = Sensor(
        2, spec.bidirectional_edges(), own_position=True, relative_position=True, distance=False
    )
    law = SpeedProfileLaw(
        sensor,
        leader,
        first,
        spec.relative(leader, first),
        targets[-1],
        params.vbar_1,
        params.alpha_2,
        params.sigma,
        params.eps_f,
    )
    plant = SingleIntegrator(2, spec.dim)
    loop = formation_loop(
        spec, plant, sensor, law, GoalReference(jnp.asarray(targets[-1]), leader, 2), (leader,)
    )
    return loop, loop.initial_state(plant.initial_state(initial.positions))
