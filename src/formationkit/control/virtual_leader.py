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

from typing import Annotated

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from formationkit.control.setup import FormationSpec, InitialState, LeaderMotion, formation_loop
from formationkit.errors import FormationError, GraphError
from formationkit.sensing import Measurements, Sensor
from formationkit.sim.system import Law

PLANT = "single_integrator"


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
        raise FormationError(f"leader: agent {v} is not one of 1..{spec.n}")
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


def _gains(gains, n: int, field: str = "gains") -> np.ndarray:
    k = np.asarray(gains, dtype=float).reshape(-1)
    if k.shape[0] == 1:
        k = np.full(n, k[0])
    if k.shape != (n,):
        raise FormationError(f"{field}: need 1 or {n} gains k_1..k_{n}, got {k.shape[0]}")
    for idx, value in enumerate(k):
        if not (np.isfinite(value) and value > 0):
            raise FormationError(f"{field}[{idx + 1}]: must be > 0, got {value}")
    return k


class VirtualLeaderLaw(Law):
    """Virtual-leader tracking of p_i*(t) = p_v*(t) + r_iv*, eq. (3.2), by single integrators.

    v_i = p_i*'(t) + k_i (p_i*(t) - p_i) (feed-forward plus proportional; the
    thesis gives only the trajectory (3.2)). Agent i reads only its own
    position ``own_position[i]`` and the time.

    Parameters
    ----------
    sensor:
        Must measure ``own_position``; its edges are not read.
    targets:
        The agents' trajectories (:class:`AgentReferences`).
    gains:
        k_1..k_N > 0, or one gain for all.
    feedforward:
        Add p_i*'(t) (default True). Without it the error lags a moving reference.
    """

    gains: jax.Array
    targets: AgentReferences
    feedforward: bool = eqx.field(static=True)

    def __init__(self, sensor: Sensor, targets: AgentReferences, gains, feedforward: bool = True):
        n = sensor.n_agents
        self.n_agents = n
        if "own_position" not in sensor.kinds:
            raise FormationError("sensor: the virtual-leader law needs own_position")
        if targets.offsets.ndim != 2 or targets.offsets.shape[0] != n:
            raise FormationError(
                f"targets.offsets: expected shape ({n}, dim), got {tuple(targets.offsets.shape)}"
            )
        self.gains = jnp.asarray(_gains(gains, n))
        self.targets = targets
        self.feedforward = bool(feedforward)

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


class Params(BaseModel):
    """Gains of the virtual-leader tracking law (3.2)."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    gains: list[Annotated[float, Field(gt=0, allow_inf_nan=False)]] = Field(
        default=[1.0],
        min_length=1,
        description=(
            "k_i > 0: one gain for every agent, or N gains k_1..k_N. The thesis gives none; "
            "the default 1 gives a 1 s error time constant."
        ),
    )
    feedforward: bool = Field(
        default=True,
        description="Add the reference velocity p_i*'(t): the error then decays as exp(-k_i t).",
    )


def build_loop(spec: FormationSpec, motion: LeaderMotion, params: Params, initial: InitialState):
    """The virtual-leader loop on ``spec``: single integrators that each read their own position.

    The sensor carries the bidirectional sensing graph of section 3.2 but only
    ``own_position`` is measured. Records ``distance_error`` on the constraint
    edges and every agent's ``tracking_error`` ``||p_i - p_i*||``.
    """
    from formationkit.dynamics import SingleIntegrator

    gains = _gains(params.gains, spec.n, "law.gains")
    got = np.shape(motion.reference(0.0))
    if got != (spec.dim,):
        raise FormationError(f"motion.reference: expected {spec.dim} components, got {got}")
    targets = AgentReferences(motion.reference, virtual_leader_offsets(spec))
    sensor = Sensor(
        spec.n,
        spec.bidirectional_edges(),
        own_position=True,
        relative_position=False,
        distance=False,
    )
    law = VirtualLeaderLaw(sensor, targets, gains, params.feedforward)
    plant = SingleIntegrator(spec.n, spec.dim)
    loop = formation_loop(spec, plant, sensor, law, targets, tuple(range(1, spec.n + 1)))
    return loop, loop.initial_state(plant.initial_state(initial.positions))
