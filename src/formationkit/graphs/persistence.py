"""Persistence, constraint consistence and acyclic minimally persistent formations.

Thesis section 2.1.3 after Hendrickx, Anderson, Delvenne & Blondel (2007),
"Directed graphs for the analysis of rigidity and persistence in autonomous
agent systems", Int. J. Robust Nonlinear Control 17, and Yu, Hendrickx, Fidan,
Anderson & Blondel (2007), Automatica 43, for ``R^3``. An edge ``(i, j)``
means agent ``i`` keeps its distance to agent ``j``.

A *strict min d-subgraph* keeps, at every vertex of out-degree larger than
``d``, exactly ``d`` of its out-edges (all other edges stay). Hendrickx et
al.: a graph is persistent iff it is rigid and constraint consistent, iff every
strict min d-subgraph is rigid.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass

import networkx as nx

from formationkit.errors import GraphError
from formationkit.graphs.formation import EdgesLike, check_dim, digraph_of
from formationkit.graphs.rigidity import generic_rank, is_rigid, rigidity_rank_target

__all__ = [
    "MPFRoles",
    "is_constraint_consistent",
    "is_persistent",
    "is_minimally_persistent",
    "mpf_roles",
]

DEFAULT_MAX_SUBGRAPHS = 20_000


def _strict_min_subgraphs(g: nx.DiGraph, dim: int, max_subgraphs: int):
    """Yield the edge lists of all strict min ``dim``-subgraphs of ``g``."""
    heavy = [v for v in sorted(g.nodes) if g.out_degree(v) > dim]
    count = math.prod(math.comb(g.out_degree(v), dim) for v in heavy)
    if count > max_subgraphs:
        raise GraphError(
            f"max_subgraphs: the test needs {count} strict min {dim}-subgraphs "
            f"(out-degrees > {dim} at agents {heavy}), more than max_subgraphs={max_subgraphs}"
        )
    fixed = [(u, v) for u, v in g.edges if g.out_degree(u) <= dim]
    choices = [
        [[(v, w) for w in keep] for keep in itertools.combinations(sorted(g.successors(v)), dim)]
        for v in heavy
    ]
    for pick in itertools.product(*choices):
        yield fixed + [e for part in pick for e in part]


def _check_max(max_subgraphs: int) -> int:
    if isinstance(max_subgraphs, bool) or not isinstance(max_subgraphs, int) or max_subgraphs < 1:
        raise GraphError(f"max_subgraphs: must be a positive integer, got {max_subgraphs!r}")
    return max_subgraphs


def is_persistent(
    edges: EdgesLike,
    dim: int = 2,
    *,
    n: int | None = None,
    max_subgraphs: int = DEFAULT_MAX_SUBGRAPHS,
    seed: int | None = 0,
) -> bool:
    """Whether a directed constraint graph is persistent in ``R^dim``.

    Criterion of Hendrickx et al. (2007, 2D) and Yu et al. (2007, any
    dimension): persistent iff every strict min ``dim``-subgraph (out-edges
    removed at each vertex of out-degree ``> dim`` until it has ``dim``) is
    rigid. If no out-degree exceeds ``dim`` the only such subgraph is the graph
    itself and persistence equals rigidity, a single rigidity test. Otherwise
    the number of subgraphs is ``prod_v C(d_v^+, dim)``, exponential in
    general: it is enumerated, stopping at the first flexible one, and a
    ``GraphError`` is raised when it exceeds ``max_subgraphs``. Rigidity is
    decided by :func:`~formationkit.graphs.rigidity.is_rigid` (pebble game in
    2D, exact random rank otherwise).

    Parameters
    ----------
    edges:
        Directed edge list or NetworkX graph (an undirected graph means mutual
        constraints: each edge in both directions).
    dim:
        2 or 3.
    n:
        Number of agents, if some have no edge.
    max_subgraphs:
        Cap on the number of strict min subgraphs to test.
    seed:
        Seed of the randomised rank test (3D).
    """
    dim = check_dim(dim, (2, 3))
    max_subgraphs = _check_max(max_subgraphs)
    g = digraph_of(edges, n)
    size = g.number_of_nodes()
    if not is_rigid(list(g.edges), dim, seed=seed, n=size):
        return False
    if all(g.out_degree(v) <= dim for v in g.nodes):
        return True  # the graph is its only strict min subgraph
    for sub in _strict_min_subgraphs(g, dim, max_subgraphs):
        if not is_rigid(sub, dim, seed=seed, n=size):
            return False
    return True


def is_constraint_consistent(
    edges: EdgesLike,
    dim: int = 2,
    *,
    n: int | None = None,
    max_subgraphs: int = DEFAULT_MAX_SUBGRAPHS,
    seed: int | None = 0,
) -> bool:
    """Whether a directed constraint graph is constraint consistent in ``R^dim``.

    Constraint consistent: near a generic realisation, every position in which
    no agent can satisfy more of its own constraints satisfies all of them
    (Hendrickx et al. 2007; thesis section 2.1.3). An agent that cannot satisfy
    all its constraints still satisfies ``dim`` of them, so the worst cases are
    the strict min ``dim``-subgraphs ``S``; the test returns True iff every
    ``S`` has the generic rigidity rank of the whole graph, i.e. each removed
    out-edge is implied by ``S``.

    * Graphs whose out-degrees are all ``<= dim``: always constraint
      consistent (Hendrickx et al.), answered without any rank computation.
    * Rigid graphs: the test is exact, since then it says that every ``S`` is
      rigid, which is the persistence criterion, and persistent = rigid and
      constraint consistent (Hendrickx et al., Theorem on persistence).
    * Flexible graphs with out-degrees ``> dim``: the same rank criterion is
      applied; we believe it is the natural reading of the literature's
      characterisation but have not proved it, so treat the answer for this
      case as documented, not certified.

    Parameters are as in :func:`is_persistent`.
    """
    dim = check_dim(dim, (2, 3))
    max_subgraphs = _check_max(max_subgraphs)
    g = digraph_of(edges, n)
    size = g.number_of_nodes()
    if all(g.out_degree(v) <= dim for v in g.nodes):
        return True
    full = generic_rank(list(g.edges), dim, seed=seed, n=size)
    for sub in _strict_min_subgraphs(g, dim, max_subgraphs):
        if generic_rank(sub, dim, seed=seed, n=size) < full:
            return False
    return True


def is_minimally_persistent(
    edges: EdgesLike, dim: int = 2, *, n: int | None = None, seed: int | None = 0
) -> bool:
    """Whether a directed constraint graph is minimally persistent in ``R^dim``.

    Minimally persistent: persistent, and no edge can be removed keeping
    persistence (Hendrickx et al. 2007; thesis section 2.1.3). Equivalently
    the graph is minimally rigid (as a directed graph: exactly
    ``dim N - dim(dim+1)/2`` directed edges, no pair ``(i, j)``, ``(j, i)``)
    and no agent has more than ``dim`` leaders: in a minimally rigid graph,
    dropping an out-edge of an agent with out-degree ``> dim`` leaves a
    flexible strict min subgraph, and with all out-degrees ``<= dim``
    persistence equals rigidity.
    """
    dim = check_dim(dim, (2, 3))
    g = digraph_of(edges, n)
    size = g.number_of_nodes()
    if g.number_of_edges() != rigidity_rank_target(size, dim):
        return False
    if any(g.has_edge(j, i) for i, j in g.edges):
        return False
    if any(g.out_degree(v) > dim for v in g.nodes):
        return False
    return is_rigid(list(g.edges), dim, seed=seed, n=size)


@dataclass(frozen=True)
class MPFRoles:
    """Roles in an acyclic minimally persistent formation (thesis section 2.1.3, Fig. 2.3).

    Attributes
    ----------
    dim:
        2 or 3.
    leader:
        The agent with no leader (out-degree 0, ``dim`` DOF).
    first_follower:
        The agent with one leader, the leader itself (``None`` if ``N = 1``).
    second_follower:
        In 3D, the agent with two leaders, the leader and the first follower
        (``None`` in 2D or if ``N < 3``).
    ordinary:
        Ordinary followers: agent -> its ``dim`` leaders (sorted), 0 DOF.
    followers:
        Every agent but the leader -> its leaders (sorted).
    order:
        A topological order, leaders before followers (leader first; the
        smallest label first among the agents available).
    """

    dim: int
    leader: int
    first_follower: int | None
    second_follower: int | None
    ordinary: dict[int, tuple[int, ...]]
    followers: dict[int, tuple[int, ...]]
    order: tuple[int, ...]


def _agents(vs: list[int]) -> str:
    return ", ".join(str(v) for v in vs)


def mpf_roles(edges: EdgesLike, dim: int = 2, *, n: int | None = None) -> MPFRoles:
    """Recognise an acyclic minimally persistent formation and name its agents' roles.

    Thesis section 2.1.3: an acyclic MPF in ``R^2`` has one leader (no
    leader of its own, 2 DOF), one first follower (one leader: the leader,
    1 DOF) and ``N - 2`` ordinary followers with two leaders each (0 DOF),
    ``2N - 3`` edges in all. In ``R^3``: leader (0 leaders), first follower (1:
    the leader), second follower (2: the leader and the first follower) and
    ordinary followers with 3 leaders (``3N - 6`` edges; Yu et al. 2007). Such
    a graph is built by vertex additions (:func:`henneberg_mpf`), so it is
    minimally rigid with out-degrees ``<= dim``, hence minimally persistent.

    Raises
    ------
    GraphError
        Naming the offending agent(s): a cycle, more than ``dim`` leaders, two
        agents without a leader, or a wrong number of leaders for a role.
    """
    dim = check_dim(dim, (2, 3))
    g = digraph_of(edges, n)
    if not nx.is_directed_acyclic_graph(g):  # fast; find_cycle only to name the agents
        cycle = nx.find_cycle(g)
        path = [u for u, _ in cycle]
        raise GraphError(
            f"agents {_agents(path)} form a cycle "
            f"({' -> '.join(str(v) for v in path + path[:1])}); an MPF here must be acyclic"
        )
    for v in sorted(g.nodes):
        if g.out_degree(v) > dim:
            leads = sorted(g.successors(v))
            raise GraphError(
                f"agent {v} has {len(leads)} leaders ({_agents(leads)}); "
                f"an ordinary follower in {dim}D needs exactly {dim}"
            )
    roots = [v for v in sorted(g.nodes) if g.out_degree(v) == 0]
    if len(roots) > 1:
        names = " and ".join(f"agent {v}" for v in roots)
        both = "both " if len(roots) == 2 else ""
        raise GraphError(f"{names} {both}have no leader; an MPF has exactly one leader")
    leader = roots[0]
    order = tuple(nx.lexicographical_topological_sort(g.reverse(copy=False)))
    followers = {v: tuple(sorted(g.successors(v))) for v in order[1:]}
    special: list[int | None] = [None, None]  # first follower, second follower (3D)
    for k, v in enumerate(order[1:dim], start=1):  # the next dim - 1 agents in the order
        want = set(order[:k])
        if len(followers[v]) == k and set(followers[v]) == want:
            special[k - 1] = v
    ordinary: dict[int, tuple[int, ...]] = {}
    for v in order[1:]:
        leads = followers[v]
        if v in special:
            continue
        if len(leads) == dim:
            ordinary[v] = leads
            continue
        role = "first follower" if len(leads) == 1 else "second follower"
        holder = special[len(leads) - 1]
        if holder is not None:
            raise GraphError(
                f"agent {v} has {len(leads)} leader{'s' if len(leads) > 1 else ''} "
                f"({_agents(list(leads))}), but agent {holder} is already the {role}; "
                f"an ordinary follower in {dim}D needs exactly {dim}"
            )
        need = ", ".join(str(u) for u in order[: len(leads)])
        raise GraphError(
            f"agent {v} ({role}) follows {_agents(list(leads))}, not "
            f"{'the leader ' if len(leads) == 1 else 'the leader and first follower '}{need}"
        )
    return MPFRoles(
        dim=dim,
        leader=leader,
        first_follower=special[0],
        second_follower=special[1] if dim == 3 else None,
        ordinary=ordinary,
        followers=followers,
        order=order,
    )
