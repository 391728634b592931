"""Cohesive motion as a regulation problem, thesis section 3.4-3.5, eqs. (3.12)-(3.27).

For an acyclic minimally persistent formation (MPF) every agent i has a lumped
state zeta_i (3.12): the leader's tracking error zeta_1 = p_1 - p_1* (3.13);
for every follower i, with j its *chain leader*, the relative-position error
zeta_i = r_ji - r_ji* (3.16)-(3.17), r_ji = p_j - p_i. In the thesis the chain
leader of the first follower 2 is the leader 1 and that of ordinary follower i
is i - 1; on a general acyclic MPF we take, for an ordinary follower, the one
of its leaders that comes last in the topological order (which is i - 1 in the
thesis's numbering). Then zeta' = B u (3.19)-(3.20), the output y of
(3.21)-(3.23) holds what each agent can compute, and u = K zeta (3.24)-(3.25)
gives the closed loop zeta' = BK zeta (3.27), lower block triangular in the
topological order with eigenvalues -k_i, each ``dim`` times.

Eq. (3.14) writes the leader's law with ``- v_1d``; the feed-forward that
cancels the reference motion is ``+ p_1*'`` (the true dynamics are
zeta_1' = v_1 - p_1*'). The thesis's simulation (Figs 3.6-3.7) uses the pure
law (3.24) without it; :class:`RegulationLaw` offers both.
"""

from __future__ import annotations

from collections.abc import Sequence

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from formationkit.control.law import Law, Tracking
from formationkit.control.problems import FormationProblem
from formationkit.control.setup import LeaderReference, PerAgentGain, per_agent, sensed_edge
from formationkit.dynamics.plant import VELOCITY
from formationkit.errors import FormationError
from formationkit.graphs import mpf_roles
from formationkit.measurements import Measurements
from formationkit.variables import Variable


def regulation_chain(edges, dim: int = 2) -> dict[int, int]:
    """Chain leader of each follower of an acyclic MPF: follower -> the agent its zeta refers to.

    The first follower's chain leader is the leader (3.16); an ordinary
    follower's is the one of its leaders latest in the topological order
    (``i - 1`` in the thesis's numbering, (3.17)). Raises ``GraphError`` (from
    :func:`formationkit.graphs.mpf_roles`) when the graph is not an acyclic MPF.
    """
    roles = mpf_roles(edges, dim=dim)
    rank = {agent: k for k, agent in enumerate(roles.order)}
    chain = {}
    for agent in roles.order[1:]:
        leaders = _leaders_of(roles, agent)
        chain[agent] = max(leaders, key=rank.__getitem__)
    return chain


def _leaders_of(roles, agent: int) -> tuple[int, ...]:
    if agent == roles.first_follower:
        return (roles.leader,)
    for name in ("followers", "ordinary"):
        table = getattr(roles, name, None)
        if table and agent in table:
            return tuple(table[agent])
    raise FormationError(f"agent {agent}: not a follower of the formation")


def _chain_array(chain: dict[int, int], n: int) -> np.ndarray:
    out = np.full(n, -1, dtype=int)
    for follower, leader in chain.items():
        out[follower - 1] = leader - 1
    return out


def regulation_input_matrix(chain: dict[int, int], n_agents: int, dim: int = 2) -> np.ndarray:
    """B of eq. (3.20), generalised: zeta_1' = v_1, zeta_i' = v_j - v_i (j: chain leader) (3.19)."""
    b = np.zeros((n_agents, n_agents))
    for i, j in enumerate(_chain_array(chain, n_agents)):
        if j < 0:
            b[i, i] = 1.0
        else:
            b[i, j], b[i, i] = 1.0, -1.0
    return np.kron(b, np.eye(dim))


def regulation_gain(gains: Sequence[float], dim: int = 2, leader: int = 1) -> np.ndarray:
    """K of eq. (3.25): ``-k_1 I`` for the leader, ``k_i I`` for each follower; gains > 0 (3.26)."""
    k = _positive_gains(gains)
    signs = np.ones(len(k))
    signs[leader - 1] = -1.0
    return np.kron(np.diag(signs * k), np.eye(dim))


def regulation_output_matrix(chain: dict[int, int], n_agents: int, dim: int = 2) -> np.ndarray:
    """C with y = C zeta, eqs. (3.21)-(3.23): y_1 = zeta_1, y_FF = zeta_FF, y_i = [zeta_j; zeta_i].

    Leader and first follower get one block each, ordinary followers two (their
    chain leader's and their own), ``4N - 4`` rows in 2D, agents in label order.
    """
    chain_of = _chain_array(chain, n_agents)
    leader = int(np.flatnonzero(chain_of < 0)[0])
    first = [i for i in range(n_agents) if chain_of[i] == leader]
    blocks = []
    for i in range(n_agents):
        rows = [i] if (chain_of[i] < 0 or i in first[:1]) else [int(chain_of[i]), i]
        for r in rows:
            e = np.zeros((1, n_agents))
            e[0, r] = 1.0
            blocks.append(np.kron(e, np.eye(dim)))
    return np.vstack(blocks)


def regulation_state_space(edges, gains=None, dim: int = 2, closed_loop: bool = True):
    """The lumped model as a python-control ``StateSpace`` (needs the ``control`` package).

    Open loop (``closed_loop=False``): zeta' = 0 zeta + B u, y = C zeta
    ((3.19)-(3.23)). Closed loop: zeta' = BK zeta + E w, y = C zeta with the
    reference velocity w = p_1*' entering zeta_1 (E = [-I; 0]), the exogenous
    input the thesis's (3.19) leaves out; (3.27) is its A matrix.
    """
    try:
        import control
    except ImportError as err:  # pragma: no cover - control is a test extra
        raise FormationError("regulation_state_space needs the 'control' package") from err
    chain = regulation_chain(edges, dim=dim)
    n = len(chain) + 1
    b = regulation_input_matrix(chain, n, dim)
    c = regulation_output_matrix(chain, n, dim)
    if not closed_loop:
        return control.ss(np.zeros((n * dim, n * dim)), b, c, np.zeros((c.shape[0], n * dim)))
    if gains is None:
        raise FormationError("gains: the closed loop needs one gain k_i per agent")
    leader = 1 + int(np.flatnonzero(_chain_array(chain, n) < 0)[0])
    bk = b @ regulation_gain(gains, dim, leader)
    e = np.zeros((n * dim, dim))
    e[(leader - 1) * dim : leader * dim] = -np.eye(dim)
    return control.ss(bk, e, c, np.zeros((c.shape[0], dim)))


def _with_row(rows, index: int, row):
    """``rows`` with ``row`` inserted at position ``index`` (static): (M, d) -> (M + 1, d)."""
    return jnp.concatenate([rows[:index], row[None], rows[index:]], axis=0)


def _positive_gains(gains) -> np.ndarray:
    k = np.asarray(gains, dtype=float).reshape(-1)
    for idx, value in enumerate(k):
        if not (np.isfinite(value) and value > 0):
            raise FormationError(f"gains[{idx + 1}]: must be > 0 (3.26), got {value}")
    return k


class RegulationParams(BaseModel):
    """The regulation law u = K zeta (3.24)-(3.26), with the corrected (3.14) feed-forward."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    gains: PerAgentGain = Field(
        description="k_1..k_N (1/s) of K in u = K zeta (3.24), one per agent or one for all, "
        "each > 0 (3.26); section 3.5.2 has [10, 6, 8, 10, 12] for its five agents.",
    )
    leader_feedforward: bool = Field(
        False,
        description="Add p_1*'(t) to the leader's command, the corrected (3.14); the thesis's "
        "simulation runs the pure law (3.24), without it.",
    )


class RegulationLaw(Law):
    """Regulation law u = K zeta, eqs. (3.24)-(3.26), on an acyclic MPF of single integrators.

    The leader reads its own position (GPS) and the time; follower i reads the
    relative position r_ij to its chain leader j along its sensing edge (i, j)
    and applies v_i = k_i zeta_i with zeta_i = r_ji - r_ji* = -r_ij - r_ji*.

    Built from a scenario by :meth:`build` (on an acyclic MPF; one gain per agent).

    Parameters
    ----------
    sensor:
        The sensor whose edges the law reads; must contain (i, j) for every
        follower i and chain leader j, with ``relative_position`` enabled.
    chain:
        Follower -> chain leader (see :func:`regulation_chain`).
    params:
        The validated :class:`RegulationParams`: its ``gains`` k_1..k_N (> 0 (3.26), one
        per agent of the sensor, else FormationError on ``law.gains``) and
        ``leader_feedforward``.
    desired_relative:
        ``(N, dim)``: row i is r_ji* = p_j* - p_i* for follower i (row of the leader unused).
    reference:
        The leader's reference p_1*(t): a callable ``t -> (dim,)`` with a
        ``velocity(t)`` method (e.g. :class:`formationkit.references.Reference`).
    """

    name = "regulation"
    Params = RegulationParams
    problem = FormationProblem
    input = VELOCITY
    default_plant = "single_integrator"
    measurements = ("own_position", "relative_position")
    references = ("trajectory",)
    variables = {
        "zeta": Variable(
            ("agent", "axis"),
            "m",
            "lumped error state zeta of the regulation model (3.13), (3.16)-(3.17)",
            error=True,
        )
    }
    figures = ("paths", "zeta", "distance_error")

    n_agents: int = eqx.field(static=True)
    gains: jax.Array
    desired_relative: jax.Array
    reference: object
    leader_index: int = eqx.field(static=True)
    chain: tuple[int, ...] = eqx.field(static=True)
    edge_of: tuple[int, ...] = eqx.field(static=True)
    leader_feedforward: bool = eqx.field(static=True)

    def __init__(
        self,
        sensor,
        chain: dict[int, int],
        params: RegulationParams,
        desired_relative,
        reference,
    ):
        n = sensor.n_agents
        self.n_agents = n
        self.gains = jnp.asarray(per_agent(params.gains, n, "law.gains", f"gains k_1..k_{n}"))
        chain_of = _chain_array(chain, n)
        leaders = np.flatnonzero(chain_of < 0)
        if len(leaders) != 1:
            raise FormationError(f"chain: exactly one agent must lead, got {list(leaders + 1)}")
        self.leader_index = int(leaders[0])
        if "relative_position" not in sensor.kinds or "own_position" not in sensor.kinds:
            raise FormationError(
                "the regulation law needs own_position and relative_position", field="sensor"
            )
        self.edge_of = tuple(
            0 if j < 0 else sensed_edge(sensor, i + 1, int(j) + 1, "chain leader")
            for i, j in enumerate(chain_of)
        )
        self.chain = tuple(int(j) for j in chain_of)
        rel = jnp.asarray(desired_relative, dtype=jnp.float64)
        if rel.ndim != 2 or rel.shape[0] != n:
            raise FormationError(
                f"desired_relative: expected shape ({n}, dim), got {tuple(rel.shape)}"
            )
        self.desired_relative = rel
        self.reference = reference
        self.leader_feedforward = params.leader_feedforward

    @property
    def leader(self) -> int:
        """The leader, 1-based (the agent whose zeta is its tracking error (3.13))."""
        return self.leader_index + 1

    def followers(self) -> np.ndarray:
        """Zero-based followers, in label order."""
        return np.array([i for i in range(self.n_agents) if i != self.leader_index], dtype=np.int64)

    def reads(self):
        """The leader's own position; each follower's relative position to its chain leader."""
        edges = np.asarray(self.edge_of)[self.followers()]
        return {"own_position": [self.leader_index], "relative_position": edges}

    def zeta(self, t, y: Measurements):
        """The lumped state (3.13), (3.16)-(3.17), ``(N, dim)``, from each agent's own readings."""
        followers = self.followers()
        r_ij = y.take("relative_position", np.asarray(self.edge_of)[followers])
        follower_zeta = -r_ij - self.desired_relative[followers]  # zeta_i = r_ji - r_ji*
        leader_zeta = y.take("own_position", self.leader_index) - self.reference(t)  # eq. (3.13)
        return _with_row(follower_zeta, self.leader_index, leader_zeta)

    def command(self, t, y, z):
        zeta = self.zeta(t, y)
        sign = np.ones((self.n_agents, 1))
        sign[self.leader_index] = -1.0  # K = diag(-k_1 I, k_2 I, ..., k_N I), eq. (3.25)
        u = sign * self.gains[:, None] * zeta  # eq. (3.24): u = K zeta
        if self.leader_feedforward:
            u = u.at[self.leader_index].add(self.reference.velocity(t))
        return u

    def record(self, t, y, z):
        return {"zeta": self.zeta(t, y)}

    def tracking(self) -> Tracking:
        """The leader's tracking error ||p_1 - p_1*(t)||."""
        reference = LeaderReference(self.reference, self.leader, self.n_agents)
        return Tracking(reference, (self.leader,))

    @classmethod
    def compare_params(cls, n_agents, speed):
        """Gain 2 /s for every agent (formationkit's choice for ``formationkit compare``)."""
        return {"gains": [2.0] * n_agents}

    @classmethod
    def build(cls, problem, params, sensor, plant):
        """The regulation law (3.24) on the problem's acyclic MPF.

        Raises GraphError for a graph that is not an acyclic MPF; the constructor raises
        FormationError on ``law.gains`` for a list of the wrong length and on
        ``sensing.edges`` when a follower does not sense its chain leader.
        """
        spec = problem.spec
        chain = regulation_chain(spec.edges, dim=spec.dim)
        desired_relative = np.zeros((spec.n, spec.dim))
        for follower, leader in chain.items():
            desired_relative[follower - 1] = spec.relative(leader, follower)  # r_ji* = p_j* - p_i*
        return cls(sensor, chain, params, desired_relative, problem.motion.reference)
