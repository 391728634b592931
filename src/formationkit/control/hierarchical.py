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

Only 2D is implemented (circle intersections); 3D formations are refused.
"""

from __future__ import annotations

from typing import Annotated, ClassVar

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from formationkit.control.setup import FormationSpec, InitialState, LeaderMotion, formation_loop
from formationkit.errors import FormationError
from formationkit.sensing import Measurements, Sensor
from formationkit.sim.system import Law

PLANT = "single_integrator"


def switching_gamma(r, eps_f):
    """Switch gamma of eq. (3.7): 0 below eps_f, (r - eps_f)/eps_f to 2 eps_f, 1 above."""
    return jnp.clip((r - eps_f) / eps_f, 0.0, 1.0)  # eq. (3.7)


def safe_unit(v):
    """``(v / ||v||, ||v||)`` along the last axis; the unit vector is 0 (finite jacfwd) at v = 0."""
    n2 = jnp.sum(v * v, axis=-1)
    nonzero = n2 > 0
    norm = jnp.where(nonzero, jnp.sqrt(jnp.where(nonzero, n2, 1.0)), 0.0)
    unit = jnp.where(nonzero[..., None], v / jnp.where(nonzero, norm, 1.0)[..., None], 0.0)
    return unit, norm


def circle_target(c1, r1, c2, r2):
    """Closest intersection to the origin of the circles (c1, r1) and (c2, r2) (thesis Fig. 2.1).

    Vectorised jnp version for an ordinary follower sitting at the origin of
    its own frame: ``c_k = p_jk - p_i = -r_ijk`` are its leaders seen from it
    and ``r_k = d_ijk*``. With ``d = ||c2 - c1||`` and ``u = (c2 - c1)/d`` the
    chord lies at ``a = (d^2 + r1^2 - r2^2) / (2d)`` from c1 along u, with
    half-length ``h = sqrt(r1^2 - a^2)``; of ``c1 + a u +- h u_perp`` the one
    nearer the origin is returned.

    When the circles do not meet (``h^2 <= 0``) the point ``c1 + a u`` is
    returned: where the radical axis of the two circles crosses the line
    through the leaders, the point on that line with equal circle power, so
    the law stays finite and heads for the nearest "compromise" until the
    circles meet again. If the leaders coincide it is c1.

    Returns
    -------
    (point, meets):
        ``(..., 2)`` target relative to the agent and a boolean mask ``(...)``.
    """
    u, d = safe_unit(c2 - c1)
    safe_d = jnp.where(d > 0, d, 1.0)
    a = jnp.where(d > 0, (d * d + r1 * r1 - r2 * r2) / (2.0 * safe_d), 0.0)
    h2 = r1 * r1 - a * a
    meets = (h2 > 0) & (d > 0)
    h = jnp.where(meets, jnp.sqrt(jnp.where(meets, h2, 1.0)), 0.0)
    base = c1 + a[..., None] * u
    perp = jnp.stack([-u[..., 1], u[..., 0]], axis=-1)
    side = jnp.where(jnp.sum(base * perp, axis=-1) > 0, -1.0, 1.0)  # the point nearer the agent
    return base + (side * h)[..., None] * perp, meets


class HierarchicalLaw(Law):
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

    Parameters
    ----------
    sensor:
        With ``own_position`` and ``relative_position`` and the edges (2, 1)
        and (i, j) for each ordinary follower i and leader j.
    roles:
        :class:`formationkit.graphs.MPFRoles` of a 2D acyclic MPF.
    shape:
        ``(N, 2)`` desired shape (r_ij* = shape_i - shape_j).
    speeds:
        vbar_1..vbar_N > 0.
    eps_f:
        The threshold of (3.7), > 0.
    targets:
        ``(K, 2)`` the leader's waypoints then its final point (K >= 1).
    feedforward, bandwidth:
        The FF's leader-velocity estimate above and its lambda > 0.
    """

    speeds: jax.Array
    eps_f: jax.Array
    targets: jax.Array
    r21_star: jax.Array
    radii: jax.Array
    bandwidth: jax.Array
    leader: int = eqx.field(static=True)
    first: int = eqx.field(static=True)
    ff_edge: int = eqx.field(static=True)
    ordinary: tuple[int, ...] = eqx.field(static=True)
    ordinary_edges: tuple[tuple[int, int], ...] = eqx.field(static=True)
    feedforward: bool = eqx.field(static=True)

    def __init__(
        self,
        sensor: Sensor,
        roles,
        shape,
        speeds,
        eps_f,
        targets,
        feedforward=False,
        bandwidth=10.0,
    ):
        n = sensor.n_agents
        self.n_agents = n
        shape = np.asarray(shape, dtype=float)
        if roles.dim != 2 or shape.shape != (n, 2):
            raise FormationError(
                f"shape: the hierarchical law is 2D only, expected ({n}, 2), got {shape.shape}"
            )
        if not {"own_position", "relative_position"} <= set(sensor.kinds):
            raise FormationError(
                "sensor: the hierarchical law needs own_position and relative_position"
            )
        speeds = np.broadcast_to(np.asarray(speeds, dtype=float), (n,))
        for k, value in enumerate(speeds):
            if not (np.isfinite(value) and value > 0):
                raise FormationError(f"speeds[{k + 1}]: must be > 0, got {value}")
        for name, value in (("eps_f", eps_f), ("bandwidth", bandwidth)):
            if not (np.isfinite(value) and value > 0):
                raise FormationError(f"{name}: must be > 0, got {value}")
        targets = np.atleast_2d(np.asarray(targets, dtype=float))
        if targets.ndim != 2 or targets.shape[1] != 2 or not np.all(np.isfinite(targets)):
            raise FormationError(
                f"targets: expected finite (K, 2) points, got shape {targets.shape}"
            )
        self.speeds, self.eps_f = jnp.asarray(speeds), jnp.asarray(float(eps_f))
        self.targets, self.bandwidth = jnp.asarray(targets), jnp.asarray(float(bandwidth))
        self.leader, self.first = roles.leader - 1, roles.first_follower - 1
        self.ff_edge = sensor.edge_index(roles.first_follower, roles.leader)
        self.r21_star = jnp.asarray(shape[self.first] - shape[self.leader])
        agents = sorted(roles.ordinary)
        self.ordinary = tuple(a - 1 for a in agents)
        self.ordinary_edges = tuple(
            tuple(sensor.edge_index(a, j) for j in roles.ordinary[a]) for a in agents
        )
        radii = [
            [np.linalg.norm(shape[a - 1] - shape[j - 1]) for j in roles.ordinary[a]] for a in agents
        ]
        self.radii = jnp.asarray(np.reshape(np.asarray(radii, dtype=float), (len(agents), 2)))
        self.feedforward = bool(feedforward)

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
        delta = delta.at[self.leader].set(self.targets[k] - y.own_position[self.leader])
        delta = delta.at[self.first].set(self.r21_star - y.take("relative_position", self.ff_edge))
        if self.ordinary:
            # p_j - p_i, (M, 2, 2)
            centres = -y.take("relative_position", np.asarray(self.ordinary_edges))
            point, _ = circle_target(
                centres[:, 0], self.radii[:, 0], centres[:, 1], self.radii[:, 1]
            )
            delta = delta.at[jnp.asarray(self.ordinary)].set(point)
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
            u = u.at[self.first].add(self.leader_velocity_estimate(y, z))
        return u

    def rate(self, t, y, z):
        dz = {"waypoint": jnp.zeros(())}
        if self.feedforward:
            dz["odometry"] = self.command(t, y, z)[self.first]
            dz["leader_filter"] = self.leader_velocity_estimate(y, z)
        return dz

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

    def record_dims(self):
        dims = {
            "desired_position": ("agent", "axis"),
            "goal_error": ("agent",),
            "speed": ("agent",),
        }
        dims["waypoint"] = ()
        if self.feedforward:
            dims["leader_velocity_estimate"] = ("axis",)
        return dims


class HierarchicalWaypointLaw(HierarchicalLaw):
    """:class:`HierarchicalLaw` (3.6) whose leader visits waypoints before its final point.

    After each step (:meth:`reset`) the leader moves on to the next target once
    ``||delta_1|| <= 2 eps_f``, where gamma of (3.7) starts to slow it (the
    leader only approaches ``||delta_1|| = eps_f`` asymptotically, so a
    threshold of eps_f would never fire). The last target, the final point, is
    kept.
    """

    has_reset: ClassVar[bool] = True

    def reset(self, t, y, z):
        k = z["waypoint"]
        dist = jnp.linalg.norm(self.targets[k.astype(jnp.int32)] - y.own_position[self.leader])
        advance = (dist <= 2.0 * self.eps_f) & (k < self.targets.shape[0] - 1)
        return {**z, "waypoint": jnp.where(advance, k + 1.0, k)}


Positive = Annotated[float, Field(gt=0, allow_inf_nan=False)]


class Params(BaseModel):
    """Speeds and threshold of the hierarchical law (3.6)-(3.7)."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    speeds: list[Positive] | Positive = Field(
        1.0,
        description="vbar_i, one per agent or one for all (default 1; the thesis gives "
        "none). A follower slower than the desired point it chases lags behind: with "
        "vbar_i > vbar_1 its lag in a straight cruise settles at eps_f (1 + vbar_1 / vbar_i) "
        "< 2 eps_f.",
    )
    eps_f: Positive = Field(
        0.05, description="eps_f of (3.7), a length (default 0.05; the thesis says 'small')."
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
        description="Time t_f at which p_1*(t_f) is the final point when the scenario "
        "gives no final_point.",
    )


def leader_targets(motion: LeaderMotion, goal_time: float | None) -> np.ndarray:
    """The leader's waypoints then its final point, ``(K, dim)``; FormationError if none."""
    if motion.final_point is None and goal_time is None:
        raise FormationError(
            "reference.final_point: a go-to law needs a final point (or law.goal_time)"
        )
    goal = motion.goal(0.0 if goal_time is None else goal_time)
    return np.stack([*(np.asarray(w, dtype=float) for w in motion.waypoints), goal])


class GoalReference(eqx.Module):
    """p*(t), ``(N, dim)``, the leader's final point in its row: tracking_error = ||p_1 - p_1f||."""

    goal: jax.Array
    leader: int = eqx.field(static=True)
    n_agents: int = eqx.field(static=True)

    def __call__(self, t):
        return jnp.zeros((self.n_agents, self.goal.shape[-1])).at[self.leader - 1].set(self.goal)


def check_circles_meet(spec: FormationSpec, roles, positions) -> None:
    """FormationError naming the first ordinary follower whose leaders' circles miss at t = 0."""
    p = np.asarray(positions, dtype=float)
    for agent in roles.order:
        if agent not in roles.ordinary:
            continue
        j, k = roles.ordinary[agent]
        r1, r2 = (float(np.linalg.norm(spec.relative(agent, m))) for m in (j, k))
        gap = float(np.linalg.norm(p[j - 1] - p[k - 1]))
        tol = 1e-12 * max(r1, r2, gap)
        if gap > r1 + r2 + tol or gap < abs(r1 - r2) - tol:
            raise FormationError(
                f"initial.positions: agent {agent}'s leaders' circles do not meet at t = 0 "
                f"(d_{agent},{j}* = {r1:.6g}, d_{agent},{k}* = {r2:.6g}, |p{j} - p{k}| = {gap:.6g})"
            )


def build_loop(spec: FormationSpec, motion: LeaderMotion, params: Params, initial: InitialState):
    """The hierarchical loop (3.6)-(3.7) on ``spec``: single integrators, bidirectional sensing.

    Records ``desired_position``, ``goal_error`` (||delta_i||), ``speed``,
    ``waypoint``, ``distance_error`` on the constraint edges and the leader's
    ``tracking_error`` ||p_1 - p_1f|| to its final point. FormationError naming
    the field for a 3D formation, a speed list of the wrong length, a missing
    final point, or an ordinary follower whose leaders' circles miss at t = 0.
    """
    from formationkit.dynamics import SingleIntegrator

    if spec.dim != 2:
        raise FormationError(
            f"formation.dim: the hierarchical law is implemented in 2D only, got {spec.dim}D"
        )
    roles = spec.roles()
    speeds = params.speeds
    if isinstance(speeds, list) and len(speeds) != spec.n:
        raise FormationError(
            f"law.speeds: need {spec.n} speeds vbar_1..vbar_{spec.n} or one, got {len(speeds)}"
        )
    targets = leader_targets(motion, params.goal_time)
    plant = SingleIntegrator(spec.n, spec.dim)
    x0 = plant.initial_state(initial.positions)
    check_circles_meet(spec, roles, x0["position"])
    sensor = Sensor(
        spec.n,
        spec.bidirectional_edges(),
        own_position=True,
        relative_position=True,
        distance=False,
    )
    cls = HierarchicalWaypointLaw if len(targets) > 1 else HierarchicalLaw
    law = cls(
        sensor,
        roles,
        spec.shape,
        speeds,
        params.eps_f,
        targets,
        params.first_follower_feedforward,
        params.feedforward_bandwidth,
    )
    loop = formation_loop(
        spec,
        plant,
        sensor,
        law,
        GoalReference(jnp.asarray(targets[-1]), roles.leader, spec.n),
        (roles.leader,),
    )
    return loop, loop.initial_state(x0)
