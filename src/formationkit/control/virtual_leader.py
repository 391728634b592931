"""Virtual-leader formation tracking, thesis section 3.3.1, eq. (3.2), on single integrators (2.1).

Every agent i is handed its own trajectory p_i*(t) = p_v*(t) + r_iv* (3.2)
about a virtual leader v: p_v*(t) is the leader motion's reference
(:attr:`LeaderMotion.reference`) and r_iv* = shape_i - shape_v is agent i's
place in the shape relative to the virtual leader's. The virtual leader sits
where the formation's leader sits in the shape: ``roles.leader`` when the
constraint graph is an acyclic minimally persistent formation (MPF), agent 1
for any other graph (the law itself never uses the graph).

The thesis gives only the trajectories. The tracking law used here is
feed-forward plus proportional feedback,

    v_i = p_i*'(t) + k_i (p_i*(t) - p_i),   k_i > 0,

so the tracking error e_i = p_i* - p_i obeys e_i' = -k_i e_i and decays as
e_i(0) exp(-k_i t). Without the feed-forward (``feedforward=False``) the error
obeys e_i' = p_v*' - k_i e_i: a ramp leaves the steady error p_v*'/k_i, a
sinusoid of frequency w the amplitude |p_v*'| / sqrt(k_i^2 + w^2).

Agent i reads only its own position and the time: no neighbour enters its
command, so the formation is kept only through the tracking, and every
inter-agent distance error obeys |d_ij - d_ij*| <= |e_i| + |e_j|.
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from formationkit.control.law import Law, Tracking
from formationkit.control.problems import FormationProblem
from formationkit.control.setup import FormationSpec, PerAgentGain, per_agent
from formationkit.dynamics.plant import VELOCITY
from formationkit.errors import FormationError, GraphError
from formationkit.measurements import Measurements


def virtual_leader_agent(spec: FormationSpec) -> int:
    """The agent (1-based) whose place in the shape the virtual leader takes.

    ``roles.leader`` of an acyclic MPF; agent 1 when the graph is not one.
    """
    try:
        return spec.roles().leader
    except GraphError:
        return 1


def virtual_leader_offsets(spec: FormationSpec, leader: int | None = None) -> np.ndarray:
    """``(N, dim)`` desired relative positions r_iv* = shape_i - shape_v of eq. (3.2)."""
    v = virtual_leader_agent(spec) if leader is None else int(leader)
    if not 1 <= v <= spec.n:
        raise FormationError(f"agent {v} is not one of 1..{spec.n}", field="leader")
    return spec.shape - spec.shape[v - 1]


class AgentReferences(eqx.Module):
    """All agents' trajectories p_i*(t) = p_v*(t) + r_iv*, eq. (3.2), as one ``(N, dim)`` array.

    Parameters
    ----------
    reference:
        p_v*(t): a callable ``t -> (dim,)`` with a ``velocity(t)`` method
        (e.g. :class:`formationkit.references.Reference`).
    offsets:
        ``(N, dim)`` r_iv*.
    """

    reference: object
    offsets: jax.Array

    def __init__(self, reference, offsets):
        self.reference = reference
        self.offsets = jnp.asarray(offsets, dtype=jnp.float64)

    def __call__(self, t):
        return self.reference(t)[None, :] + self.offsets  # eq. (3.2)

    def velocity(self, t):
        """p_i*'(t) = p_v*'(t) for every agent, ``(N, dim)``."""
        return jnp.broadcast_to(self.reference.velocity(t), self.offsets.shape)


class VirtualLeaderParams(BaseModel):
    """Gains of the virtual-leader tracking law (3.2)."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    gains: PerAgentGain = Field(
        default=1.0,
        description=(
            "k_i > 0: one gain for every agent, or N gains k_1..k_N. The thesis gives none; "
            "the default 1 gives a 1 s error time constant."
        ),
    )
    feedforward: bool = Field(
        default=True,
        description="Add the reference velocity p_i*'(t): the error then decays as exp(-k_i t).",
    )


class VirtualLeaderLaw(Law):
    """Virtual-leader tracking of p_i*(t) = p_v*(t) + r_iv*, eq. (3.2), by single integrators.

    v_i = p_i*'(t) + k_i (p_i*(t) - p_i) (feed-forward plus proportional; the
    thesis gives only the trajectory (3.2)). Agent i reads only its own
    position ``own_position[i]`` and the time.

    Built from a scenario by :meth:`build` (on any constraint graph; one gain or one per
    agent).

    Parameters
    ----------
    sensor:
        Must measure ``own_position``; its edges are not read.
    targets:
        The agents' trajectories (:class:`AgentReferences`); the reference p_v*(t) must
        have the offsets' dimension (else FormationError on ``reference.leader``).
    params:
        The validated :class:`VirtualLeaderParams`: ``gains`` k_1..k_N > 0 or one gain
        for all (another count: FormationError on ``law.gains``), and ``feedforward``
        (add p_i*'(t); without it the error lags a moving reference).
    """

    name = "virtual_leader"
    Params = VirtualLeaderParams
    problem = FormationProblem
    input = VELOCITY
    default_plant = "single_integrator"
    measurements = ("own_position",)
    references = ("trajectory",)
    variables = {}
    figures = ("paths", "tracking_error", "distance_error")

    n_agents: int = eqx.field(static=True)
    gains: jax.Array
    targets: AgentReferences
    feedforward: bool = eqx.field(static=True)

    def __init__(self, sensor, targets: AgentReferences, params: VirtualLeaderParams):
        n = sensor.n_agents
        self.n_agents = n
        if "own_position" not in sensor.kinds:
            raise FormationError("the virtual-leader law needs own_position", field="sensor")
        if targets.offsets.ndim != 2 or targets.offsets.shape[0] != n:
            raise FormationError(
                f"expected shape ({n}, dim), got {tuple(targets.offsets.shape)}",
                field="targets.offsets",
            )
        dim = targets.offsets.shape[1]
        got = np.shape(targets.reference(0.0))
        if got != (dim,):
            raise FormationError(f"expected {dim} components, got {got}", field="reference.leader")
        self.gains = jnp.asarray(per_agent(params.gains, n, "law.gains", f"gains k_1..k_{n}"))
        self.targets = targets
        self.feedforward = params.feedforward

    def reads(self):
        """Every agent's own position, nothing along the edges."""
        return {"own_position": None}

    def error(self, t, y: Measurements):
        """Tracking errors e_i = p_i*(t) - p_i, ``(N, dim)``."""
        return self.targets(t) - y.own_position

    def command(self, t, y, z):
        u = self.gains[:, None] * self.error(t, y)
        if self.feedforward:
            u = u + self.targets.velocity(t)  # v_i = p_i*' + k_i (p_i* - p_i)
        return u

    def tracking(self) -> Tracking:
        """Every agent's tracking error ||p_i - p_i*(t)|| against its trajectory (3.2)."""
        return Tracking(self.targets, tuple(range(1, self.n_agents + 1)))

    @classmethod
    def compare_params(cls, n_agents, speed):
        """Gain 2 /s for every agent, as the other proportional laws, with the feed-forward
        (formationkit's choice for ``formationkit compare``)."""
        return {"gains": [2.0], "feedforward": True}

    @classmethod
    def build(cls, problem, params, sensor, plant):
        """The virtual-leader law (3.2) on the problem's formation: p_v* is the leader's
        reference, in the place of the MPF leader (agent 1 for another graph).

        The sensor's edges are not read. The constructor raises FormationError on
        ``law.gains`` for a gain list of neither 1 nor N entries and on
        ``reference.leader`` for a reference of the wrong dimension.
        """
        spec, motion = problem.spec, problem.motion
        targets = AgentReferences(motion.reference, virtual_leader_offsets(spec))
        return cls(sensor, targets, params)
