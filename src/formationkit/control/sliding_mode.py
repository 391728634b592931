"""Sliding-mode leader-follower formation control, thesis section 3.3.4, eqs. (3.8)-(3.11).

On an acyclic minimally persistent formation (MPF) of single integrators (2.1):

* the leader moves with the reference velocity, p_1' = f_1(t) = p_1*'(t), plus an
  optional proportional correction k_1 (p_1*(t) - p_1) (``leader_gain``, default
  0: the thesis's pure f_1);
* every follower i combines the errors of its own constraint edges (i, j),
  j one of its leaders (from :func:`formationkit.graphs.mpf_roles`),

      e_i = sum_j (r_ij - r_ij*),   r_ij = p_i - p_j,          (3.9), (3.11)
      v_i = -(alpha e_i + beta sgn(e_i)),  sgn per component.   (3.8), (3.10)

**Signs.** The thesis defines r_ij = p_i - p_j (section 3.2). With that, its
(3.9) e_2 = r_12 - r* is leader-minus-follower and (3.8) with the + sign is
stabilising (e_2' = v_1 - v_2); the form above is the same law written on the
follower's own edge (2, 1). Its (3.11), though, uses r_{i,i-1} and r_{i,i-2},
follower-minus-leader, and (3.10) with the + sign then gives
e_i' = 2 alpha e_i + 2 beta sgn(e_i) - v_{i-1} - v_{i-2}: unstable (presumably the
sign of a source written with r_ij = p_j - p_i). This module implements the
stabilising sign for every follower; ``literal_thesis_sign=True`` on
:class:`SlidingModeLaw` reproduces (3.10)-(3.11) as printed, for demonstration.

**Sliding condition and chattering.** Per component, the first follower's
error (as above, e_2 = r_21 - r_21*) obeys e_2' = -alpha e_2 - beta sgn(e_2) - v_1;
with beta > sup |v_1| it
reaches e_2 = 0 within |e_2(0)|_inf / (beta - sup |v_1|) and slides there. An
agent with m leaders has e_i' = -m (alpha e_i + beta sgn(e_i)) - sum_j v_j and
slides when m beta > sup |sum_j v_j|. A fixed-step integrator cannot slide
exactly: pure sgn (``boundary_layer = 0``) chatters in a band of about
(beta + sup |v_1|) dt per component around e = 0 (deeper followers, whose
leaders chatter too, show wider bands; see the tests). ``boundary_layer = phi > 0``
replaces sgn(e) by the saturation clip(e / phi, -1, 1): a continuous law,
linear with gain alpha + beta / phi inside the layer |e| < phi, without
chattering, at the price of an error of order sup |v_j| / (alpha + beta / phi)
instead of zero.
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from formationkit.control.law import Law, Tracking
from formationkit.control.problems import FormationProblem
from formationkit.control.setup import LeaderReference, sensed_edge
from formationkit.dynamics.plant import VELOCITY
from formationkit.errors import FormationError
from formationkit.graphs import mpf_roles
from formationkit.measurements import Measurements
from formationkit.variables import Variable


class SlidingModeParams(BaseModel):
    """Gains of the sliding-mode law (3.8)-(3.11); the thesis gives no values."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    alpha: float = Field(
        default=1.0,
        ge=0,
        allow_inf_nan=False,
        description="alpha >= 0, the linear part of (3.8)/(3.10); default 1 (1 s time constant).",
    )
    beta: float = Field(
        default=3.0,
        gt=0,
        allow_inf_nan=False,
        description=(
            "beta > 0, the switching gain; sliding needs beta > sup |v_leader| per component. "
            "Default 3 covers Fig. 3.6's reference (sup |p1*'| = 2); chattering band ~ beta dt."
        ),
    )
    boundary_layer: float = Field(
        default=0.0,
        ge=0,
        allow_inf_nan=False,
        description="phi: 0 = pure sgn (chatters with a fixed step); > 0 = clip(e/phi, -1, 1).",
    )
    leader_gain: float = Field(
        default=0.0,
        ge=0,
        allow_inf_nan=False,
        description=(
            "k_1 >= 0: leader v_1 = p1*' + k_1 (p1* - p1); default 0, the thesis's p1' = f1(t)."
        ),
    )


class SlidingModeLaw(Law):
    """Sliding-mode leader-follower law, eqs. (3.8)-(3.11), with the stabilising sign.

    Follower i: e_i = sum over its constraint edges (i, j) of r_ij - r_ij*
    ((3.9), (3.11)) and v_i = -(alpha e_i + beta sgn(e_i)) ((3.8), (3.10)); the
    printed (3.10) has the opposite, destabilising sign for ordinary followers
    (see the module docstring). Leader: v_1 = p_1*'(t) + k_1 (p_1*(t) - p_1).
    Follower i reads only ``relative_position`` on its own sensing edges (i, j)
    to its leaders; the leader reads its own position (only if k_1 > 0) and t.

    Built from a scenario by :meth:`build` (on an acyclic MPF).

    Parameters
    ----------
    sensor:
        Must contain (i, j) for every constraint edge, with ``relative_position``
        and ``own_position`` enabled.
    edges:
        Constraint edges (i, j): follower i keeps r_ij* to leader j.
    desired_relative:
        ``(len(edges), dim)``: r_ij* = p_i* - p_j* for each constraint edge.
    leader:
        The leader (1-based), the only agent with no constraint edge.
    reference:
        p_1*(t): callable ``t -> (dim,)`` with ``velocity(t)``.
    params:
        The validated :class:`SlidingModeParams`: alpha >= 0, beta > 0, the boundary layer
        phi >= 0 (0 for pure sgn, > 0 for the saturation clip(e / phi, -1, 1)) and the
        leader's gain k_1 >= 0.
    literal_thesis_sign:
        Use (3.10) as printed (v_i = +(alpha e_i + beta sgn e_i)) for followers
        with more than one leader: unstable, for demonstration only.
    """

    name = "sliding_mode"
    Params = SlidingModeParams
    problem = FormationProblem
    input = VELOCITY
    default_plant = "single_integrator"
    measurements = ("own_position", "relative_position")
    references = ("trajectory",)
    variables = {
        "sliding_error": Variable(
            ("agent", "axis"),
            "m",
            "sliding-mode error e_i = sum_j (r_ij - r_ij*) of (3.9), (3.11)",
            error=True,
        )
    }
    figures = ("paths", "distance_error", "tracking_error")

    n_agents: int = eqx.field(static=True)
    alpha: jax.Array
    beta: jax.Array
    boundary_layer: jax.Array
    leader_gain: jax.Array
    desired_relative: jax.Array
    reference: object
    leader_index: int = eqx.field(static=True)
    edge_index: tuple[int, ...] = eqx.field(static=True)
    edge_agent: tuple[int, ...] = eqx.field(static=True)
    follower_sign: tuple[float, ...] = eqx.field(static=True)

    def __init__(
        self,
        sensor,
        edges,
        desired_relative,
        leader: int,
        reference,
        params: SlidingModeParams,
        literal_thesis_sign: bool = False,
    ):
        n = sensor.n_agents
        self.n_agents = n
        for kind in ("own_position", "relative_position"):
            if kind not in sensor.kinds:
                raise FormationError(f"the sliding-mode law needs {kind}", field="sensor")
        self.alpha = jnp.asarray(float(params.alpha))
        self.beta = jnp.asarray(float(params.beta))
        self.boundary_layer = jnp.asarray(float(params.boundary_layer))
        self.leader_gain = jnp.asarray(float(params.leader_gain))
        edges = tuple((int(i), int(j)) for i, j in edges)
        if not 1 <= int(leader) <= n:
            raise FormationError(f"agent {leader} is not one of 1..{n}", field="leader")
        self.leader_index = int(leader) - 1
        if any(i == int(leader) for i, _ in edges):
            raise FormationError(
                f"the leader {leader} cannot have a constraint edge", field="edges"
            )
        self.edge_index = tuple(sensed_edge(sensor, i, j, "leader") for i, j in edges)
        self.edge_agent = tuple(i - 1 for i, _ in edges)
        rel = jnp.asarray(desired_relative, dtype=jnp.float64)
        if rel.ndim != 2 or rel.shape[0] != len(edges):
            raise FormationError(
                f"expected shape ({len(edges)}, dim), got {tuple(rel.shape)}",
                field="desired_relative",
            )
        self.desired_relative = rel
        self.reference = reference
        out_degree = np.bincount(np.array(self.edge_agent, dtype=int), minlength=n)
        flip = bool(literal_thesis_sign)
        self.follower_sign = tuple(1.0 if (flip and m > 1) else -1.0 for m in out_degree)

    @property
    def leader(self) -> int:
        """The leader, 1-based (the agent that moves with the reference, p_1' = f_1(t))."""
        return self.leader_index + 1

    def reads(self):
        """The leader's own position; each follower's relative positions on its constraint edges."""
        return {"own_position": [self.leader_index], "relative_position": list(self.edge_index)}

    def error(self, t, y: Measurements):
        """e_i = sum_j (r_ij - r_ij*) over follower i's constraint edges, ``(N, dim)``; leader 0."""
        rel = y.take("relative_position", np.asarray(self.edge_index)) - self.desired_relative
        return jax.ops.segment_sum(  # eqs. (3.9), (3.11)
            rel, jnp.asarray(self.edge_agent, dtype=jnp.int32), num_segments=self.n_agents
        )

    def switch(self, e):
        """sgn(e) per component, or the saturation clip(e / phi, -1, 1) for phi > 0."""
        phi = self.boundary_layer
        layer = jnp.clip(e / jnp.where(phi > 0, phi, 1.0), -1.0, 1.0)
        return jnp.where(phi > 0, layer, jnp.sign(e))

    def command(self, t, y, z):
        e = self.error(t, y)
        sign = jnp.asarray(self.follower_sign)[:, None]
        u = sign * (self.alpha * e + self.beta * self.switch(e))  # eqs. (3.8), (3.10)
        p1 = y.take("own_position", self.leader_index)
        leader = self.reference.velocity(t) + self.leader_gain * (self.reference(t) - p1)
        return u.at[self.leader_index].set(leader)  # p_1' = f_1(t) = p_1*'(t) (+ k_1 correction)

    def record(self, t, y, z):
        return {"sliding_error": self.error(t, y)}

    def tracking(self) -> Tracking:
        """The leader's tracking error ||p_1 - p_1*(t)||."""
        reference = LeaderReference(self.reference, self.leader, self.n_agents)
        return Tracking(reference, (self.leader,))

    @classmethod
    def compare_params(cls, n_agents, speed):
        """alpha = 1, beta = 3: above the leader's speed per axis, the sliding condition
        (formationkit's choice for ``formationkit compare``)."""
        return {"alpha": 1.0, "beta": 3.0}

    @classmethod
    def build(cls, problem, params, sensor, plant):
        """The sliding-mode law (3.8)-(3.11) on the problem's acyclic MPF.

        Follower i's constraint edges are those to its leaders of
        :func:`formationkit.graphs.mpf_roles`, in label order. Raises GraphError if the
        graph is not an acyclic MPF, FormationError on ``sensing.edges`` when a follower
        does not sense one of its leaders.
        """
        spec = problem.spec
        roles = mpf_roles(spec.edges, dim=spec.dim, n=spec.n)
        edges = [(i, j) for i, leaders in sorted(roles.followers.items()) for j in leaders]
        desired = np.array([spec.relative(i, j) for i, j in edges]).reshape(len(edges), spec.dim)
        return cls(sensor, edges, desired, roles.leader, problem.motion.reference, params)
