"""The pieces a law is built on: a formation's spec, the leader's motion, the start.

:class:`FormationSpec` (constraint graph and shape), :class:`LeaderMotion`,
:class:`InitialState` and :class:`LeaderReference`, which the problems of
:mod:`formationkit.control.problems` are made of; :func:`sensed_edge`, with which a
law finds the sensing edges it reads; and :data:`PerAgentGain` with :func:`per_agent`, how
every law takes one value for all agents or one per agent.
"""

from __future__ import annotations

from contextlib import contextmanager
from dataclasses import dataclass, field
from typing import Annotated

import equinox as eqx
import jax.numpy as jnp
import numpy as np
from pydantic import Field

from formationkit.errors import FormationError
from formationkit.graphs import MPFRoles, mpf_roles


@dataclass(frozen=True)
class FormationSpec:
    """A directed constraint graph with its desired shape.

    Parameters
    ----------
    edges:
        Directed constraint edges ``(i, j)``: agent i follows agent j (thesis section 3.2).
    shape:
        ``(N, dim)`` desired positions, defined up to a common translation;
        every desired relative position ``r_ij* = shape_i - shape_j`` and
        distance ``d_ij* = ||r_ij*||`` follows from it.
    """

    edges: tuple[tuple[int, int], ...]
    shape: np.ndarray
    dim: int = field(init=False)

    def __post_init__(self):
        shape = np.asarray(self.shape, dtype=float)
        if shape.ndim != 2 or shape.shape[1] not in (2, 3):
            raise FormationError(f"shape: expected (N, 2) or (N, 3), got {shape.shape}")
        if not np.all(np.isfinite(shape)):
            raise FormationError("shape: every entry must be finite")
        edges = tuple((int(i), int(j)) for i, j in self.edges)
        n = shape.shape[0]
        for i, j in edges:
            if not (1 <= i <= n and 1 <= j <= n) or i == j:
                raise FormationError(
                    f"edges: ({i}, {j}) is not an edge between two of agents 1..{n}"
                )
        object.__setattr__(self, "shape", shape)
        object.__setattr__(self, "edges", edges)
        object.__setattr__(self, "dim", shape.shape[1])

    @property
    def n(self) -> int:
        return self.shape.shape[0]

    def roles(self) -> MPFRoles:
        """Acyclic-MPF roles; ``GraphError`` naming the offending agent otherwise."""
        return mpf_roles(self.edges, dim=self.dim)

    def relative(self, i: int, j: int) -> np.ndarray:
        """``r_ij* = p_i* - p_j*``."""
        return self.shape[i - 1] - self.shape[j - 1]

    def desired_distances(self) -> np.ndarray:
        """``d_ij*`` for each constraint edge, in edge order."""
        return np.array([np.linalg.norm(self.relative(i, j)) for i, j in self.edges])

    def bidirectional_edges(self) -> list[tuple[int, int]]:
        """The sensing graph of section 3.2: both directions of every constraint edge."""
        return sorted({(i, j) for i, j in self.edges} | {(j, i) for i, j in self.edges})


@dataclass(frozen=True)
class LeaderMotion:
    """How the leader moves: a reference p_1*(t) to track, and the final point of go-to laws.

    Tracking laws (virtual leader (3.2), regulation (3.24), sliding mode) follow
    ``reference``; the leader of CFSFC (3.5) moves at ``reference.velocity``
    (constant for a straight-line reference); go-to laws ((3.6), (3.37)) head
    for ``final_point`` (default: ``reference(t_final)``) through ``waypoints``
    first, if any.
    """

    reference: object
    final_point: np.ndarray | None = None
    waypoints: tuple[np.ndarray, ...] = ()

    def goal(self, t_final: float) -> np.ndarray:
        if self.final_point is not None:
            return np.asarray(self.final_point, dtype=float)
        return np.asarray(self.reference(float(t_final)), dtype=float)


@dataclass(frozen=True)
class InitialState:
    """Initial positions ``(N, dim)``, velocities and headings where the plant has them.

    ``velocities`` (double integrators, chains (4.22); default at rest) and ``headings``
    (unicycles, radians; default 0) are ``None`` when the scenario gives none.
    """

    positions: np.ndarray
    velocities: np.ndarray | None = None
    headings: np.ndarray | None = None


class LeaderReference(eqx.Module):
    """p*(t) as an ``(N, dim)`` array with the leader's reference in its row (others unused)."""

    reference: object
    leader: int = eqx.field(static=True)
    n_agents: int = eqx.field(static=True)

    def __call__(self, t):
        p = self.reference(t)
        return jnp.zeros((self.n_agents, p.shape[-1])).at[self.leader - 1].set(p)


@contextmanager
def fields_renamed(mapping: dict[str, str]):
    """Re-raise a component's ``FormationError(detail, field=name)`` under the scenario's name.

    A law's ``build`` wraps the components it builds from scenario values
    so that, e.g., ``beta_set.M2: ...`` reaches the user as ``law.M2: ...``.
    """
    try:
        yield
    except FormationError as err:
        if err.field is None:
            raise
        base, bracket, index = err.field.partition("[")  # "alpha[2]" -> "plant.alpha[2]"
        if base in mapping:
            raise FormationError(err.detail, field=f"{mapping[base]}{bracket}{index}") from None
        raise


def sensed_edge(sensor, i: int, j: int, what: str) -> int:
    """Position of sensing edge ``(i, j)`` (1-based agents) in the sensor's edge order.

    FormationError on ``sensing.edges`` naming both agents and ``what`` agent j is to
    agent i (``"chain leader"``, ``"flocking neighbour"``) when i does not sense j.
    """
    if (i, j) not in sensor.edges:
        raise FormationError(
            f"agent {i} must sense its {what} {j}, but ({i}, {j}) is not a sensing edge",
            field="sensing.edges",
        )
    return sensor.edges.index((i, j))


Gain = Annotated[float, Field(gt=0, allow_inf_nan=False)]
"""A gain: a finite number > 0."""

PerAgentGain = Gain | list[Gain]
"""One gain for every agent, or a list of one per agent (a list of one is one for all)."""


def per_agent(value, n_agents: int, field: str, what: str = "gains") -> np.ndarray:
    """``value`` (a number, or a list of 1 or N numbers) as N values, one per agent.

    Every law that takes a per-agent list takes a single number for all agents the same
    way. FormationError on ``field`` for a list of another length.
    """
    values = np.atleast_1d(np.asarray(value, dtype=float))
    if values.ndim != 1 or values.shape[0] not in (1, n_agents):
        got = values.shape[0] if values.ndim == 1 else values.shape
        raise FormationError(f"need {n_agents} {what} or one for all, got {got}", field=field)
    return np.broadcast_to(values, (n_agents,)).copy()
