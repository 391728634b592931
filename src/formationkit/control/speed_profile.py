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
from pydantic import BaseModel, ConfigDict, Field

from formationkit.control.goto import GoalReference, leader_targets, safe_unit, switching_gamma
from formationkit.control.law import Law, Tracking
from formationkit.control.problems import FormationProblem
from formationkit.control.setup import sensed_edge
from formationkit.dynamics.plant import VELOCITY
from formationkit.errors import FormationError
from formationkit.measurements import Measurements
from formationkit.variables import Variable


def backward_function(r, sigma):
    """The Gaussian backward function f_ij(r) = exp(-r^2 / (2 sigma^2)) of eq. (3.35)."""
    return jnp.exp(-(r * r) / (2.0 * sigma * sigma))  # eq. (3.35)


Positive = Annotated[float, Field(gt=0, allow_inf_nan=False)]


class SpeedProfileParams(BaseModel):
    """Parameters of the speed-profile laws (3.35)-(3.39)."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    vbar_1: Positive = Field(
        1.0, description="The leader's top speed vbar_1 (m/s) (default 1; the thesis gives none)."
    )
    alpha_2: Positive = Field(
        0.1,
        description="alpha_2 (m/s) of (3.39), 'small' (default 0.1); the follower's top speed is "
        "vbar_1 + alpha_2.",
    )
    sigma: Positive = Field(
        1.0, description="sigma (m) of (3.35) (default 1; the thesis gives none)."
    )
    eps_f: Positive = Field(
        0.05, description="eps_f (m) of the switching function (3.7) (default 0.05)."
    )
    goal_time: Annotated[float, Field(ge=0, allow_inf_nan=False)] | None = Field(
        None,
        description="Time t_f (s) at which p_1*(t_f) is the final point when the scenario "
        "gives no final_point.",
    )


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

    Built from a scenario by :meth:`build` (two agents, one constraint edge, a final point).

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
    params:
        The validated :class:`SpeedProfileParams` (vbar_1, alpha_2, sigma, eps_f > 0).
    """

    name = "speed_profile"
    Params = SpeedProfileParams
    problem = FormationProblem
    input = VELOCITY
    default_plant = "single_integrator"
    measurements = ("own_position", "relative_position")
    # A go-to law heads for reference.final_point (through its waypoints): any leader
    # reference gives the default final point p_1*(duration) and the default start.
    references = ("goal",)
    variables = {
        "delta_1f": Variable(
            ("axis",),
            "m",
            "leader's error delta_1f = p_1 - p_1f to its final point (3.37)-(3.38)",
            error=True,
        ),
        "delta_12": Variable(
            ("axis",), "m", "first follower's error delta_12 = r_12 - r_12* (3.38)", error=True
        ),
        "f_12": Variable(
            (), "1", "backward function f_12(||delta_12||) of (3.35), the leader's view"
        ),
        "s_1": Variable((), "m/s", "leader's speed s_1 of (3.37)"),
        "s_2": Variable((), "m/s", "first follower's speed s_2 of (3.39)"),
    }
    figures = ("paths", "speeds", "distance_error")

    n_agents: int = eqx.field(static=True)
    vbar_1: jax.Array
    alpha_2: jax.Array
    sigma: jax.Array
    eps_f: jax.Array
    goal: jax.Array
    r12_star: jax.Array
    leader_index: int = eqx.field(static=True)
    first_index: int = eqx.field(static=True)
    edge_12: int = eqx.field(static=True)
    edge_21: int = eqx.field(static=True)

    def __init__(self, sensor, leader: int, first: int, r12_star, goal, params: SpeedProfileParams):
        self.n_agents = sensor.n_agents
        if self.n_agents != 2:
            raise FormationError(
                "the speed-profile law (3.37)-(3.39) is a two-agent law, for a leader and a "
                f"first follower, got N = {self.n_agents}",
                field="formation.edges",
            )
        if not {"own_position", "relative_position"} <= set(sensor.kinds):
            raise FormationError(
                "the speed-profile law needs own_position and relative_position", field="sensor"
            )
        self.leader_index, self.first_index = leader - 1, first - 1
        self.edge_12 = sensed_edge(sensor, leader, first, "first follower")
        self.edge_21 = sensed_edge(sensor, first, leader, "leader")
        self.r12_star = jnp.asarray(r12_star, dtype=jnp.float64)
        self.goal = jnp.asarray(goal, dtype=jnp.float64)
        self.vbar_1 = jnp.asarray(float(params.vbar_1))
        self.alpha_2 = jnp.asarray(float(params.alpha_2))
        self.sigma = jnp.asarray(float(params.sigma))
        self.eps_f = jnp.asarray(float(params.eps_f))

    @property
    def leader(self) -> int:
        """The leader, 1-based."""
        return self.leader_index + 1

    @property
    def first(self) -> int:
        """The first follower, 1-based."""
        return self.first_index + 1

    def reads(self):
        """The leader's own position; the relative positions of edges (1, 2) and (2, 1)."""
        return {
            "own_position": [self.leader_index],
            "relative_position": [self.edge_12, self.edge_21],
        }

    def parts(self, y: Measurements) -> dict:
        """delta_1f, delta_12 (each agent's own), f_12 and the speeds s_1, s_2 of (3.37), (3.39)."""
        delta_1f = y.take("own_position", self.leader_index) - self.goal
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
            u.at[self.leader_index]
            .set(q["s_1"] * q["e_1"])
            .at[self.first_index]
            .set(q["s_2"] * q["e_2"])
        )  # eq. (3.36)

    def record(self, t, y, z):
        q = self.parts(y)
        return {k: q[k] for k in ("delta_1f", "delta_12", "f_12", "s_1", "s_2")}

    def tracking(self) -> Tracking:
        """The leader's distance to its final point, ||p_1 - p_1f||."""
        return Tracking(GoalReference(self.goal, self.leader, 2), (self.leader,))

    @classmethod
    def compare_params(cls, n_agents, speed):
        """The law's own defaults (vbar_1 = 1, alpha_2 = 0.1, sigma = 1, eps_f = 0.05): it is a
        two-agent law, whose :meth:`build` refuses any other formation (the comparison then
        lists that reason)."""
        return {}

    @classmethod
    def build(cls, problem, params, sensor, plant):
        """The two-agent speed-profile laws (3.37)-(3.39) on a leader and its first follower.

        Raises FormationError on ``formation.edges`` for any graph other than one leader
        and one first follower (the constructor refuses N != 2, this method any number of
        constraint edges but one), on ``reference.waypoints`` for waypoints and on
        ``reference.final_point`` for a missing final point.
        """
        spec, motion = problem.spec, problem.motion
        if len(spec.edges) != 1:
            raise FormationError(
                "the speed-profile law (3.37)-(3.39) is a two-agent law, for a leader and a "
                f"first follower (N = 2, one edge such as (2, 1)), got N = {spec.n} with edges "
                f"{list(spec.edges)}",
                field="formation.edges",
            )
        first, leader = spec.edges[0]
        targets = leader_targets(motion, params.goal_time)
        if len(targets) > 1:
            raise FormationError(
                "the speed-profile law goes to its final point only", field="reference.waypoints"
            )
        return cls(sensor, leader, first, spec.relative(leader, first), targets[-1], params)
