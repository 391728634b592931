"""Hierarchical cohesive motion control, thesis section 3.3.3, eqs. (3.6)-(3.7).

Every agent of a 2D acyclic MPF of single integrators runs the speed-bounded
go-to law v_i = vbar_i gamma(||delta_i||) e_i towards a desired position p_i*
it computes online from what it senses (3.6); the switching function gamma of
(3.7) stops it within eps_f of p_i* and ramps its speed up to vbar_i between
eps_f and 2 eps_f:

* the leader goes to its final point, through the waypoints first if any;
* the first follower goes to p_1 + r_21*, i.e. keeps r_12* (it reads
  r_21 = p_2 - p_1 along its sensing edge (2, 1));
* an ordinary follower goes to the intersection of the circles centred at its
  two leaders with radii d_ij*, the one closest to itself (flip ambiguity,
  thesis Fig. 2.1), computed from its two relative positions.

The law comes in two final variants of :class:`AbstractHierarchicalLaw`:
:class:`HierarchicalLaw` (the leader goes straight to its final point; the
registered ``"hierarchical"``) and :class:`HierarchicalWaypointLaw` (it visits
waypoints first); :meth:`HierarchicalLaw.build` returns the one the leader's motion
needs. The switch, the circle targets and the leader's targets live in
:mod:`formationkit.control.goto`. Only 2D is implemented (circle intersections);
3D formations are refused.
"""

from __future__ import annotations

import abc
from typing import Annotated, ClassVar

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from formationkit.control.goto import (  # noqa: F401  (circle_target, safe_unit re-exported)
    GoalReference,
    check_circles_meet,
    circle_target,
    leader_targets,
    safe_unit,
    switching_gamma,
)
from formationkit.control.law import Law, Tracking
from formationkit.control.problems import FormationProblem
from formationkit.control.setup import PerAgentGain, per_agent, sensed_edge
from formationkit.dynamics.plant import VELOCITY
from formationkit.errors import FormationError
from formationkit.measurements import Measurements
from formationkit.variables import Variable

Positive = Annotated[float, Field(gt=0, allow_inf_nan=False)]


class HierarchicalParams(BaseModel):
    """Speeds and threshold of the hierarchical law (3.6)-(3.7)."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    speeds: PerAgentGain = Field(
        1.0,
        description="vbar_i (m/s), one per agent or one for all (default 1; the thesis gives "
        "none). A follower slower than the desired point it chases lags behind: with "
        "vbar_i > vbar_1 its lag in a straight cruise settles at eps_f (1 + vbar_1 / vbar_i) "
        "< 2 eps_f.",
    )
    eps_f: Positive = Field(
        0.05, description="eps_f (m) of (3.7) (default 0.05; the thesis says 'small')."
    )
    first_follower_feedforward: bool = Field(
        False,
        description="The FF adds its estimate of the leader's velocity ([45]); default off ([44]).",
    )
    feedforward_bandwidth: Positive = Field(
        10.0,
        description="lambda (1/s) of the FF's leader-velocity estimate (default 10; the "
        "thesis gives none).",
    )
    goal_time: Annotated[float, Field(ge=0, allow_inf_nan=False)] | None = Field(
        None,
        description="Time t_f (s) at which p_1*(t_f) is the final point when the scenario "
        "gives no final_point.",
    )


class AbstractHierarchicalLaw(Law):
    """Hierarchical cohesive motion, eqs. (3.6)-(3.7), on a 2D acyclic MPF of single integrators.

    v_i = vbar_i gamma(||delta_i||) delta_i / ||delta_i||, delta_i = p_i* - p_i (3.6),
    gamma of (3.7). What each agent reads (sensing graph: both directions of
    every constraint edge, section 3.2):

    * leader: its own position (GPS); p_1* is the current target, the final
      point or the next waypoint (index in the law state ``z["waypoint"]``,
      advanced by :class:`HierarchicalWaypointLaw`);
    * first follower (FF): r_21 = p_2 - p_1 along (2, 1); delta_2 = r_21* - r_21;
    * ordinary follower i with leaders j, k: r_ij and r_ik; delta_i is the
      closest intersection of the circles of radii d_ij*, d_ik* about its
      leaders (:func:`circle_target`; the radical-axis point when they miss).

    What the FF knows of the leader's velocity: the thesis cites two variants.
    With ``feedforward=False`` ([44]) the FF knows nothing of it: a pure go-to.
    With ``feedforward=True`` ([45], velocity "obtained by interpolation") the
    FF adds an estimate of v_1 to its command. v_1 itself depends on the
    leader's goal, which the FF does not sense, so the estimate is built from
    the FF's own data only: it integrates its own command (odometry
    ``s_2 = p_2 - p_2(0)``), so ``s_2 - r_21 = p_1 - p_2(0)`` is the leader's
    position in the FF's odometry frame, and a first-order dirty derivative
    with bandwidth lambda gives ``vhat_1 = lambda (s_2 - r_21 - q)``,
    ``q' = vhat_1``, i.e. vhat_1 = lambda / (s + lambda) v_1. The FF's speed is
    then no longer bounded by vbar_2 (up to vbar_2 + vbar_1).

    The two final variants differ only in :meth:`reset`, what happens to the
    leader's target after each step.

    Parameters
    ----------
    sensor:
        With ``own_position`` and ``relative_position`` and the edges (2, 1)
        and (i, j) for each ordinary follower i and leader j.
    roles:
        :class:`formationkit.graphs.MPFRoles` of a 2D acyclic MPF.
    shape:
        ``(N, 2)`` desired shape (r_ij* = shape_i - shape_j).
    params:
        The validated :class:`HierarchicalParams`: ``speeds`` vbar_1..vbar_N > 0 (N of
        them or one for all; another count: FormationError on ``law.speeds``), the
        threshold ``eps_f`` > 0 of (3.7), and the FF's leader-velocity estimate above
        (``first_follower_feedforward``) with its lambda ``feedforward_bandwidth`` > 0.
    targets:
        ``(K, 2)`` the leader's waypoints then its final point (K >= 1).
    """

    name = "hierarchical"
    Params = HierarchicalParams
    problem = FormationProblem
    input = VELOCITY
    default_plant = "single_integrator"
    measurements = ("own_position", "relative_position")
    # A go-to law heads for reference.final_point (through its waypoints): any leader
    # reference gives the default final point p_1*(duration) and the default start.
    references = ("goal",)
    variables = {
        "desired_position": Variable(
            ("agent", "axis"), "m", "desired position p_i* = p_i + delta_i of the go-to law (3.6)"
        ),
        "goal_error": Variable(
            ("agent",), "m", "go-to error ||delta_i|| = ||p_i* - p_i|| of (3.6)", error=True
        ),
        "speed": Variable(
            ("agent",), "m/s", "speed ||v_i|| = vbar_i gamma(||delta_i||) of (3.6)-(3.7)"
        ),
        "waypoint": Variable(
            (), "1", "index of the leader's current target: waypoints, then the final point"
        ),
        "leader_velocity_estimate": Variable(
            ("axis",),
            "m/s",
            "first follower's estimate of the leader's velocity (feed-forward variant of (3.6))",
        ),
    }
    figures = ("paths", "distance_error", "speeds")

    n_agents: int = eqx.field(static=True)
    speeds: jax.Array
    eps_f: jax.Array
    targets: jax.Array
    r21_star: jax.Array
    radii: jax.Array
    bandwidth: jax.Array
    leader_index: int = eqx.field(static=True)
    first_index: int = eqx.field(static=True)
    ff_edge: int = eqx.field(static=True)
    ordinary_index: tuple[int, ...] = eqx.field(static=True)
    ordinary_edges: tuple[tuple[int, int], ...] = eqx.field(static=True)
    feedforward: bool = eqx.field(static=True)

    def __init__(self, sensor, roles, shape, params: HierarchicalParams, targets):
        n = sensor.n_agents
        self.n_agents = n
        if roles.dim != 2:
            raise FormationError(
                f"the hierarchical law is implemented in 2D only, got {roles.dim}D",
                field="formation.dim",
            )
        shape = np.asarray(shape, dtype=float)
        if shape.shape != (n, 2):
            raise FormationError(f"expected ({n}, 2), got {shape.shape}", field="shape")
        if not {"own_position", "relative_position"} <= set(sensor.kinds):
            raise FormationError(
                "the hierarchical law needs own_position and relative_position", field="sensor"
            )
        speeds = per_agent(params.speeds, n, "law.speeds", f"speeds vbar_1..vbar_{n}")
        targets = np.atleast_2d(np.asarray(targets, dtype=float))
        if targets.ndim != 2 or targets.shape[1] != 2 or not np.all(np.isfinite(targets)):
            raise FormationError(
                f"expected finite (K, 2) points, got shape {targets.shape}", field="targets"
            )
        self.speeds = jnp.asarray(speeds)
        self.eps_f = jnp.asarray(float(params.eps_f))
        self.targets = jnp.asarray(targets)
        self.bandwidth = jnp.asarray(float(params.feedforward_bandwidth))
        self.leader_index, self.first_index = roles.leader - 1, roles.first_follower - 1
        self.ff_edge = sensed_edge(sensor, roles.first_follower, roles.leader, "leader")
        self.r21_star = jnp.asarray(shape[self.first_index] - shape[self.leader_index])
        agents = sorted(roles.ordinary)
        self.ordinary_index = tuple(a - 1 for a in agents)
        self.ordinary_edges = tuple(
            tuple(sensed_edge(sensor, a, j, "leader") for j in roles.ordinary[a]) for a in agents
        )
        radii = [
            [np.linalg.norm(shape[a - 1] - shape[j - 1]) for j in roles.ordinary[a]] for a in agents
        ]
        self.radii = jnp.asarray(np.reshape(np.asarray(radii, dtype=float), (len(agents), 2)))
        self.feedforward = params.first_follower_feedforward

    @property
    def leader(self) -> int:
        """The leader, 1-based."""
        return self.leader_index + 1

    @property
    def first(self) -> int:
        """The first follower, 1-based."""
        return self.first_index + 1

    @property
    def ordinary(self) -> tuple[int, ...]:
        """The ordinary followers, 1-based, in label order."""
        return tuple(i + 1 for i in self.ordinary_index)

    def reads(self):
        """Own positions (the leader's for control, all for the recorded desired positions);
        the relative positions of the first follower's and each ordinary follower's edges."""
        edges = [self.ff_edge, *np.asarray(self.ordinary_edges, dtype=int).ravel().tolist()]
        return {"own_position": None, "relative_position": edges}

    def init(self, y0: Measurements):
        z = {"waypoint": jnp.zeros(())}
        if self.feedforward:
            z["odometry"] = jnp.zeros(2)
            z["leader_filter"] = -y0.take("relative_position", self.ff_edge)  # vhat_1(0) = 0
        return z

    def deltas(self, y: Measurements, z):
        """delta_i = p_i* - p_i of (3.6), ``(N, 2)``, each agent's from its own measurements."""
        k = z["waypoint"].astype(jnp.int32)
        delta = jnp.zeros((self.n_agents, 2))
        delta = delta.at[self.leader_index].set(self.targets[k] - y.own_position[self.leader_index])
        delta = delta.at[self.first_index].set(
            self.r21_star - y.take("relative_position", self.ff_edge)
        )
        if self.ordinary_index:
            # p_j - p_i, (M, 2, 2)
            centres = -y.take("relative_position", np.asarray(self.ordinary_edges))
            point, _ = circle_target(
                centres[:, 0], self.radii[:, 0], centres[:, 1], self.radii[:, 1]
            )
            delta = delta.at[jnp.asarray(self.ordinary_index)].set(point)
        return delta

    def leader_velocity_estimate(self, y: Measurements, z):
        """The FF's estimate vhat_1 = lambda (s_2 - r_21 - q) (feed-forward variant only)."""
        return self.bandwidth * (
            z["odometry"] - y.take("relative_position", self.ff_edge) - z["leader_filter"]
        )

    def command(self, t, y, z):
        e, norm = safe_unit(self.deltas(y, z))
        u = (self.speeds * switching_gamma(norm, self.eps_f))[:, None] * e  # eq. (3.6)
        if self.feedforward:
            u = u.at[self.first_index].add(self.leader_velocity_estimate(y, z))
        return u

    def rate(self, t, y, z):
        dz = {"waypoint": jnp.zeros(())}
        if self.feedforward:
            dz["odometry"] = self.command(t, y, z)[self.first_index]
            dz["leader_filter"] = self.leader_velocity_estimate(y, z)
        return dz

    @abc.abstractmethod
    def reset(self, t, y, z):
        """The leader's target after a step: kept, or advanced to the next waypoint."""

    def record(self, t, y, z):
        delta = self.deltas(y, z)
        out = {
            "desired_position": y.own_position + delta,
            "goal_error": jnp.linalg.norm(delta, axis=-1),
            "speed": jnp.linalg.norm(self.command(t, y, z), axis=-1),
            "waypoint": z["waypoint"],
        }
        if self.feedforward:
            out["leader_velocity_estimate"] = self.leader_velocity_estimate(y, z)
        return out

    def tracking(self) -> Tracking:
        """The leader's distance to its final point, ||p_1 - p_1f||."""
        return Tracking(GoalReference(self.targets[-1], self.leader, self.n_agents), (self.leader,))

    @classmethod
    def compare_params(cls, n_agents, speed):
        """The leader at the reference's speed, followers twice as fast (they must outrun the
        leader to close up), eps_f = 0.05 (formationkit's choice for ``formationkit compare``)."""
        return {"speeds": [speed] + [2.0 * speed] * (n_agents - 1), "eps_f": 0.05}

    @classmethod
    def build(cls, problem, params, sensor, plant):
        """The hierarchical law (3.6)-(3.7) on the problem's 2D acyclic MPF.

        Returns :class:`HierarchicalWaypointLaw` when the leader has waypoints, else
        :class:`HierarchicalLaw`. Raises GraphError for a graph that is not an acyclic
        MPF, FormationError on ``reference.final_point`` when there is no final point, on
        ``initial.positions`` when an ordinary follower's leaders' circles miss at t = 0;
        the constructor raises it on ``formation.dim`` for a 3D formation and on
        ``law.speeds`` for a speed list of the wrong length.
        """
        spec, motion, initial = problem.spec, problem.motion, problem.initial
        roles = spec.roles()
        targets = leader_targets(motion, params.goal_time)
        variant = HierarchicalWaypointLaw if len(targets) > 1 else HierarchicalLaw
        law = variant(sensor, roles, spec.shape, params, targets)
        x0 = plant.initial_state(initial.positions, initial.velocities, initial.headings)
        check_circles_meet(spec, roles, plant.position(x0))
        return law


class HierarchicalLaw(AbstractHierarchicalLaw):
    """:class:`AbstractHierarchicalLaw` (3.6) whose leader goes straight to its final point.

    Registered as ``"hierarchical"``; its :meth:`build` returns
    :class:`HierarchicalWaypointLaw` instead when the leader has waypoints.
    """

    def reset(self, t, y, z):
        """No jump: the leader's one target is its final point."""
        return z


class HierarchicalWaypointLaw(AbstractHierarchicalLaw):
    """:class:`AbstractHierarchicalLaw` (3.6) whose leader visits waypoints before its final point.

    After each step (:meth:`reset`) the leader moves on to the next target once
    ``||delta_1|| <= 2 eps_f``, where gamma of (3.7) starts to slow it (the
    leader only approaches ``||delta_1|| = eps_f`` asymptotically, so a
    threshold of eps_f would never fire). The last target, the final point, is
    kept.
    """

    has_reset: ClassVar[bool] = True

    def reset(self, t, y, z):
        k = z["waypoint"]
        dist = jnp.linalg.norm(
            self.targets[k.astype(jnp.int32)] - y.own_position[self.leader_index]
        )
        advance = (dist <= 2.0 * self.eps_f) & (k < self.targets.shape[0] - 1)
        return {**z, "waypoint": jnp.where(advance, k + 1.0, k)}
