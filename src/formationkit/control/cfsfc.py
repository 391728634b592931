"""Combined formation shape and flocking control (CFSFC), thesis section 3.3.2, eqs. (3.3)-(3.5).

Double integrators (2.2) on two graphs over agents ``1..N``:

* the *flocking graph* G_f, directed: an edge ``(i, j)`` means agent i senses the velocity v_j.
  The leader's links are one-way towards the leader (the follower senses v_1, the leader senses
  nothing); links between followers are both ways;
* the *shape graph* G_sh, undirected and rigid, with desired distances d_ij*.

The leader moves at a constant velocity (p_1' = v_1, v_1' = 0). Follower i applies

    u_i = -k_f sum_{j in N_i^f} (v_i - v_j) + c sum_{j in N_i^sh} (d_ij*^2 - d_ij^2) (p_i - p_j),

which, stacked over the followers with v_r, p_r relative to the leader (3.3), is (3.4):
v_r' = -k_f (L_bar (x) I) v_r - grad V(p_r), with L_bar the Laplacian of G_f without the
leader's row and column, and the potential

    V(p) = (c / 4) sum_{ij in E_sh} (d_ij^2 - d_ij*^2)^2,

invariant to translation, rotation and reflection and zero exactly on the shape's realisations.
Since d(d_ij^2)/dp_i = 2 (p_i - p_j), dV/dp_i = c sum_j (d_ij^2 - d_ij*^2)(p_i - p_j):
``shape_gain`` c = 4 with ``flocking_gain`` k_f = 1 is the thesis's three-agent law (3.5) term
by term.

Along any solution, E = 1/2 sum_i ||v_i - v_1||^2 + V satisfies
E' = -k_f v_r^T (L_bar (x) I) v_r. When follower links are two-way, L_bar is the follower
Laplacian plus a 0/1 diagonal (the agents sensing v_1) and so symmetric; it is positive definite
iff every follower has a path to the leader, and then E never increases. One-way follower
links (possible with :class:`CFSFCLaw`, not through :class:`CFSFCParams`) keep L_bar positive
stable but not symmetric, and E can grow.

V vanishes on every realisation with the right distances, not only on the shape and its rigid
motions: on a minimally rigid G_sh (not globally rigid) the formation may settle on a flip of
the shape, as henneberg_mpf(10, seed=11) does from a 0.1 perturbation (tests/test_cfsfc.py).
"""

from __future__ import annotations

from collections.abc import Iterable
from typing import Annotated

import equinox as eqx
import jax
import jax.numpy as jnp
import networkx as nx
import numpy as np
from pydantic import AfterValidator, BaseModel, ConfigDict, Field

from formationkit.control.law import Law, Tracking
from formationkit.control.problems import FormationProblem
from formationkit.control.setup import LeaderReference, sensed_edge
from formationkit.dynamics.plant import ACCELERATION
from formationkit.errors import FormationError
from formationkit.graphs import is_rigid
from formationkit.measurements import Measurements
from formationkit.variables import Variable


def _undirected(edges: Iterable) -> list[tuple[int, int]]:
    """Distinct undirected pairs ``(min, max)`` in first-seen order."""
    out, seen = [], set()
    for i, j in edges:
        pair = (min(int(i), int(j)), max(int(i), int(j)))
        if pair not in seen:
            seen.add(pair)
            out.append(pair)
    return out


def flocking_graph(
    links: Iterable, n_agents: int, leader: int = 1, field: str = "law.flocking_edges"
):
    """Directed flocking edges of G_f (section 3.3.2) from undirected links.

    A link that touches the leader becomes the one-way edge ``(i, leader)``
    (follower i senses v_leader); a link between followers becomes both edges
    ``(i, j)`` and ``(j, i)``. The links are those of :class:`CFSFCParams` (agents
    >= 1, no loop); FormationError (on ``field``) for a link beyond agent N.
    Whether every follower reaches the leader is :class:`CFSFCLaw`'s check
    (:func:`check_reaches_leader`).

    Returns
    -------
    list of (int, int)
        Sorted directed edges ``(i, j)``: agent i senses v_j.
    """
    edges = set()
    for k, link in enumerate(links):
        i, j = (int(a) for a in link)
        if max(i, j) > n_agents:
            raise FormationError(
                f"({i}, {j}) is not a link between two of agents 1..{n_agents}",
                field=f"{field}[{k}]",
            )
        if leader in (i, j):
            edges.add((j if i == leader else i, leader))
        else:
            edges |= {(i, j), (j, i)}
    return sorted(edges)


def check_reaches_leader(
    edges, n_agents: int, leader: int, field: str = "law.flocking_edges"
) -> None:
    """FormationError naming the first follower without a directed path to the leader in G_f."""
    graph = nx.DiGraph()
    graph.add_nodes_from(range(1, n_agents + 1))
    graph.add_edges_from(edges)
    reach = nx.ancestors(graph, leader) | {leader}
    missing = [a for a in range(1, n_agents + 1) if a not in reach]
    if missing:
        raise FormationError(
            f"agent {missing[0]} has no path to the leader {leader} in the flocking graph "
            "(every follower must, directly or via followers, sense the leader's velocity)",
            field=field,
        )


def grounded_laplacian(edges, n_agents: int, leader: int = 1) -> np.ndarray:
    """L_bar of (3.4): the Laplacian L = D_out - A of G_f, leader's row and column deleted.

    ``A[i, j] = 1`` for a flocking edge ``(i, j)`` (i senses v_j); the rows
    are the followers in label order.
    """
    lap = np.zeros((n_agents, n_agents))
    for i, j in edges:
        lap[i - 1, j - 1] -= 1.0
        lap[i - 1, i - 1] += 1.0
    keep = [a for a in range(n_agents) if a != leader - 1]
    return lap[np.ix_(keep, keep)]


def cfsfc_potential(positions, shape_edges, desired_distance, shape_gain=4.0):
    """V = (c/4) sum_{ij in E_sh} (d_ij^2 - d_ij*^2)^2, the potential of (3.4), in JAX.

    ``positions`` is ``(N, dim)`` (absolute or relative to the leader: V only
    sees differences); ``shape_edges`` are undirected pairs, each counted once;
    ``desired_distance`` holds d_ij* in their order.
    """
    p = jnp.asarray(positions)
    i = jnp.array([a - 1 for a, _ in shape_edges])
    j = jnp.array([b - 1 for _, b in shape_edges])
    d2 = jnp.sum((p[i] - p[j]) ** 2, axis=-1)
    return shape_gain / 4.0 * jnp.sum((d2 - jnp.asarray(desired_distance) ** 2) ** 2)


Gain = Annotated[float, Field(gt=0, allow_inf_nan=False)]


def _no_loop(link: tuple[int, int]) -> tuple[int, int]:
    if link[0] == link[1]:
        raise ValueError(f"({link[0]}, {link[1]}) is a loop, not a link between two agents")
    return link


_Agent = Annotated[int, Field(ge=1)]
Link = Annotated[tuple[_Agent, _Agent], AfterValidator(_no_loop)]
"""A link of the flocking graph G_f: two distinct agents, 1-based."""


class CFSFCParams(BaseModel):
    """Gains and graphs of CFSFC (3.4)-(3.5); the defaults are the thesis's (3.5)."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    flocking_gain: Gain = Field(1.0, description="k_f, weight of the alignment sum; (3.5) has 1.")
    shape_gain: Gain = Field(
        4.0,
        description="c in V = (c/4) sum (d_ij^2 - d_ij*^2)^2, so that -dV/dp_i = "
        "c sum (d_ij*^2 - d_ij^2)(p_i - p_j); (3.5) has c = 4.",
    )
    flocking_edges: list[Link] | None = Field(
        None,
        description="Links [i, j] of G_f, i != j: one touching the leader is one-way towards it, "
        "one between followers two-way. Default: the constraint edges of the formation.",
    )
    leader: int = Field(1, ge=1, description="The flocking leader; the thesis takes agent 1.")


VELOCITY_ERROR = Variable(
    ("agent",), "m/s", "velocity mismatch ||v_i - v_1|| with the leader, CFSFC (3.4)-(3.5)", True
)


class CFSFCLaw(Law):
    """CFSFC law for double integrators, eqs. (3.3)-(3.5), computed agent by agent.

    Follower i reads its own velocity, the velocity v_j along each of its
    flocking edges ``(i, j)`` and the relative position r_ij = p_i - p_j along
    each of its shape edges, and applies
    ``u_i = -k_f sum_f (v_i - v_j) + c sum_sh (d_ij*^2 - ||r_ij||^2) r_ij``;
    the leader's command is 0 (v_1' = 0). Stacked, this is (3.4) with
    V = (c/4) sum (d_ij^2 - d_ij*^2)^2; c = 4, k_f = 1 is (3.5).

    Built from a scenario by :meth:`build`; the leader starts at p_1*'(0) and keeps it.

    Parameters
    ----------
    sensor:
        Must hold every flocking edge and both directions of every shape edge out of a
        follower, and measure ``own_velocity``, ``neighbour_velocity``, ``relative_position``.
    flocking_edges:
        Directed edges ``(i, j)`` of G_f, i senses v_j (see :func:`flocking_graph`), along
        which every follower reaches the leader; edges out of the leader are refused (both
        on ``law.flocking_edges``); one-way follower edges are accepted (the thesis's are two-way).
    shape_edges:
        Undirected pairs of G_sh; ``desired_distance`` holds their d_ij* > 0 (else
        FormationError on ``formation.shape``).
    params:
        The validated :class:`CFSFCParams`: the gains k_f > 0 and c > 0 and the flocking
        ``leader``, 1-based (thesis: agent 1; beyond N: FormationError on ``law.leader``).
        Its ``flocking_edges`` are not read: :meth:`build` makes the edges above of them.
    reference:
        The leader's p_1*(t), with a ``velocity(t)`` method, or ``None`` (no tracking
        error recorded; the leader's initial velocity is the one given).
    """

    name = "cfsfc"
    Params = CFSFCParams
    problem = FormationProblem
    input = ACCELERATION
    default_plant = "double_integrator"
    measurements = ("own_velocity", "relative_position", "neighbour_velocity")
    references = ("constant_velocity",)
    variables = {"velocity_error": VELOCITY_ERROR}
    figures = ("paths", "distance_error", "velocity_error", "velocities")

    n_agents: int = eqx.field(static=True)
    flocking_gain: jax.Array
    shape_gain: jax.Array
    desired_sq: jax.Array
    reference: object
    leader: int = eqx.field(static=True)
    flock_idx: tuple[int, ...] = eqx.field(static=True)
    shape_idx: tuple[int, ...] = eqx.field(static=True)
    shape_of: tuple[int, ...] = eqx.field(static=True)
    sources: tuple[int, ...] = eqx.field(static=True)

    def __init__(
        self,
        sensor,
        flocking_edges,
        shape_edges,
        desired_distance,
        params: CFSFCParams,
        reference=None,
    ):
        n = sensor.n_agents
        self.n_agents = n
        if params.leader > n:
            raise FormationError(
                f"must be one of agents 1..{n}, got {params.leader}", field="law.leader"
            )
        self.leader = params.leader
        needed = ("own_velocity", "neighbour_velocity", "relative_position")
        missing = [k for k in needed if k not in sensor.kinds]
        if missing:
            raise FormationError(
                f"CFSFC needs {', '.join(needed)}; {', '.join(missing)} disabled", field="sensor"
            )
        self.flocking_gain = jnp.asarray(float(params.flocking_gain))
        self.shape_gain = jnp.asarray(float(params.shape_gain))
        flock = sorted({(int(i), int(j)) for i, j in flocking_edges})
        for i, j in flock:
            if i == self.leader:
                raise FormationError(
                    f"({i}, {j}) leaves the leader, whose command is 0; leader links point to it",
                    field="law.flocking_edges",
                )
        check_reaches_leader(flock, n, self.leader, "law.flocking_edges")
        pairs = _undirected(shape_edges)
        dstar = np.asarray(desired_distance, dtype=float).reshape(-1)
        if dstar.shape != (len(pairs),):
            raise FormationError(
                f"desired_distance: need one d_ij* per shape edge ({len(pairs)}), "
                f"got {dstar.shape[0]}"
            )
        bad = np.flatnonzero(~(np.isfinite(dstar) & (dstar > 0)))
        if bad.size:
            (a, b), value = pairs[bad[0]], dstar[bad[0]]
            message = f"agents {a} and {b} coincide, so d_{a}{b}* = 0"
            if value != 0:
                message = f"d_{a}{b}* must be > 0, got {value:g}"
            raise FormationError(message, field="formation.shape")
        self.flock_idx = tuple(sensed_edge(sensor, i, j, "flocking neighbour") for i, j in flock)
        shape_idx, shape_of = [], []
        for k, (a, b) in enumerate(pairs):
            for i, j in ((a, b), (b, a)):
                if i != self.leader:
                    shape_idx.append(sensed_edge(sensor, i, j, "shape neighbour"))
                    shape_of.append(k)
        self.shape_idx, self.shape_of = tuple(shape_idx), tuple(shape_of)
        self.desired_sq = jnp.asarray(dstar**2)
        self.sources = tuple(int(s) for s in sensor.source)
        self.reference = reference

    @property
    def leader_index(self) -> int:
        """The leader, 0-based."""
        return self.leader - 1

    def reads(self):
        """Own velocities, neighbours' on flocking edges, relative positions on shape edges."""
        return {
            "own_velocity": None,  # all: the recorded velocity error compares with the leader's
            "neighbour_velocity": list(self.flock_idx),
            "relative_position": list(self.shape_idx),
        }

    def command(self, t, y: Measurements, z):
        src = np.asarray(self.sources)
        fl, sh = np.asarray(self.flock_idx, dtype=int), np.asarray(self.shape_idx, dtype=int)
        n = self.n_agents
        # velocity alignment along each agent's flocking edges: own velocity minus the neighbour's
        mismatch = y.take("own_velocity", src[fl]) - y.take("neighbour_velocity", fl)
        align = jax.ops.segment_sum(mismatch, src[fl], num_segments=n)
        r = y.take("relative_position", sh)  # r_ij = p_i - p_j along agent i's shape edges
        dstar_sq = self.desired_sq[np.asarray(self.shape_of, dtype=int)]
        push = jax.ops.segment_sum(
            (dstar_sq - jnp.sum(r**2, axis=-1))[:, None] * r, src[sh], num_segments=n
        )
        return -self.flocking_gain * align + self.shape_gain * push  # eq. (3.5) (stacked: (3.4))

    def record(self, t, y, z):
        v = y.own_velocity
        return {"velocity_error": jnp.linalg.norm(v - v[self.leader_index], axis=-1)}

    def tracking(self) -> Tracking | None:
        """The leader's tracking error ||p_1 - p_1*(t)|| (none without a reference)."""
        if self.reference is None:
            return None
        reference = LeaderReference(self.reference, self.leader, self.n_agents)
        return Tracking(reference, (self.leader,))

    def initial_plant_state(self, plant, initial) -> dict:
        """The scenario's start with the leader's velocity replaced by p_1*'(0) (u_1 = 0 keeps it).

        Followers start with ``initial.velocities`` (default at rest); FormationError on
        the ``initial`` field of the wrong shape.
        """
        n, dim = self.n_agents, plant.dim
        positions = np.asarray(initial.positions, dtype=float)
        if positions.shape != (n, dim) or not np.all(np.isfinite(positions)):
            raise FormationError(
                f"expected finite ({n}, {dim}), got {positions.shape}", field="initial.positions"
            )
        if initial.velocities is None:
            velocities = np.zeros((n, dim))
        else:
            velocities = np.array(initial.velocities, dtype=float)
            if velocities.shape != (n, dim) or not np.all(np.isfinite(velocities)):
                raise FormationError(
                    f"expected finite ({n}, {dim}) for {n} agents in {dim}D, "
                    f"got {velocities.shape}",
                    field="initial.velocities",
                )
        if self.reference is not None:
            v1 = np.asarray(self.reference.velocity(0.0), dtype=float).reshape(-1)
            if v1.shape != (dim,):
                raise FormationError(
                    f"the velocity at t = 0 has shape {v1.shape}, expected ({dim},)",
                    field="reference.leader",
                )
            velocities[self.leader_index] = v1
        return plant.initial_state(positions, velocities)

    @classmethod
    def compare_params(cls, n_agents, speed):
        """The (3.5) gains k_f = 1, c = 4 (the defaults), G_f from the constraint edges."""
        return {}

    @classmethod
    def build(cls, problem, params, sensor, plant):
        """CFSFC (3.4)-(3.5) on the problem's formation: G_sh and G_f from its constraint edges.

        G_sh (undirected, d_ij* from the shape) must be rigid; G_f comes from
        ``flocking_edges`` or the same edges (:func:`flocking_graph`; Fig. 3.4 for three
        agents). The sensor must hold every flocking edge and both directions of every
        shape edge out of a follower, as the default sensing graph does for the default G_f.
        FormationError on ``formation.edges`` (G_sh not rigid) and ``law.flocking_edges`` (a
        link beyond agent N); the constructor's on ``law.leader``, ``law.flocking_edges``
        (a follower that does not reach the leader), ``formation.shape`` (coinciding agents)
        and ``sensing.edges``.
        """
        spec = problem.spec
        n, dim, leader = spec.n, spec.dim, params.leader
        shape_edges = _undirected(spec.edges)
        if not is_rigid(shape_edges, dim=dim, n=n):
            raise FormationError(
                f"the shape graph G_sh (the constraint edges, undirected) is not rigid in "
                f"{dim}D, so the distances d_ij* do not fix the shape; CFSFC needs a rigid G_sh "
                "besides the flocking graph G_f",
                field="formation.edges",
            )
        links = spec.edges if params.flocking_edges is None else params.flocking_edges
        flock = flocking_graph(links, n, leader, "law.flocking_edges")
        desired = np.array([np.linalg.norm(spec.relative(i, j)) for i, j in shape_edges])
        return cls(sensor, flock, shape_edges, desired, params, problem.motion.reference)
