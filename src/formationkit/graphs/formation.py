"""Formation graphs over agents ``1..N`` (thesis section 2.1.1).

A directed constraint edge ``(i, j)`` means that agent ``i`` keeps its distance
to agent ``j``: ``i`` follows ``j``, so the out-degree ``d_i^+`` of ``i`` counts
its leaders. The helpers here turn the inputs every graph function accepts (a
plain list of integer pairs, or a NetworkX ``Graph``/``DiGraph`` whose nodes are
``1..N``) into validated edge lists and position arrays; all graph bookkeeping
(degrees, cycles, strong connectivity) is delegated to NetworkX.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from typing import Any

import networkx as nx
import numpy as np

from formationkit.errors import GraphError

__all__ = ["FormationGraph", "as_edge_list", "num_agents", "as_positions"]

Edge = tuple[int, int]
EdgesLike = Iterable[Any] | nx.Graph


def _as_label(value: Any, where: str) -> int:
    """Return ``value`` as a Python int, or raise ``GraphError`` naming ``where``."""
    if isinstance(value, bool) or not isinstance(value, int | np.integer):
        raise GraphError(f"{where}: agent labels must be integers, got {value!r}")
    return int(value)


def _check_n(n: Any) -> int:
    if isinstance(n, bool) or not isinstance(n, int | np.integer):
        raise GraphError(f"n: the number of agents must be an integer, got {n!r}")
    n = int(n)
    if n < 1:
        raise GraphError(f"n: the number of agents must be >= 1, got {n}")
    return n


def check_dim(dim: Any, allowed: tuple[int, ...] | None = None) -> int:
    """``dim`` as an int, or ``GraphError`` if not a positive integer (in ``allowed``)."""
    if isinstance(dim, bool) or not isinstance(dim, int | np.integer) or dim < 1:
        raise GraphError(f"dim: must be a positive integer, got {dim!r}")
    if allowed is not None and int(dim) not in allowed:
        raise GraphError(f"dim: must be one of {allowed}, got {dim}")
    return int(dim)


def as_edge_list(edges_or_graph: EdgesLike) -> list[Edge]:
    """Return the edges of a formation graph as a list of integer pairs.

    Parameters
    ----------
    edges_or_graph:
        An iterable of pairs ``(i, j)`` (directed constraint edges, ``i``
        follows ``j``; thesis section 2.1.1) or a NetworkX ``Graph`` /
        ``DiGraph``. The given order is kept and duplicates are not removed.

    Returns
    -------
    list of tuple of int
        The edges, in order.

    Raises
    ------
    GraphError
        If an item is not a pair of integers or is a self-loop ``(i, i)``.
    """
    if isinstance(edges_or_graph, nx.Graph):
        raw = list(edges_or_graph.edges())
    elif isinstance(edges_or_graph, str | bytes) or not isinstance(edges_or_graph, Iterable):
        raise GraphError(
            f"edges: expected a list of (i, j) pairs or a networkx graph, got {edges_or_graph!r}"
        )
    else:
        raw = list(edges_or_graph)
    out: list[Edge] = []
    for k, e in enumerate(raw):
        try:
            i, j = e
        except (TypeError, ValueError):
            raise GraphError(f"edges[{k}]: expected a pair (i, j), got {e!r}") from None
        i = _as_label(i, f"edges[{k}]")
        j = _as_label(j, f"edges[{k}]")
        if i == j:
            raise GraphError(f"edges[{k}]: self-loop ({i}, {j}) is not a constraint")
        out.append((i, j))
    return out


def num_agents(edges: EdgesLike, n: int | None = None) -> int:
    """Return the number of agents ``N`` of a formation graph over agents ``1..N``.

    Parameters
    ----------
    edges:
        Edge list or NetworkX graph. For a NetworkX graph its nodes must be
        exactly ``1..N`` (isolated agents included) and ``N`` is their number.
    n:
        The number of agents, if known. Every label must then lie in ``1..n``.
        Without it, ``N`` is the largest label in the edge list.

    Returns
    -------
    int
        ``N``.

    Raises
    ------
    GraphError
        On a label outside ``1..N``, an empty edge list without ``n``, or
        ``n < 1``.
    """
    if isinstance(edges, nx.Graph):
        nodes = list(edges.nodes())
        labels = [_as_label(v, "graph node") for v in nodes]
        size = len(labels) if n is None else _check_n(n)
        if set(labels) - set(range(1, size + 1)):
            bad = sorted(set(labels) - set(range(1, size + 1)))[0]
            raise GraphError(f"graph node {bad}: agents must be labelled 1..{size}")
        if n is None and size == 0:
            raise GraphError("edges: the graph has no nodes; a formation needs >= 1 agent")
        as_edge_list(edges)  # rejects self-loops
        return size
    pairs = as_edge_list(edges)
    labels = {v for e in pairs for v in e}
    if n is None:
        if not labels:
            raise GraphError("n: cannot infer the number of agents from an empty edge list")
        size = max(labels)
    else:
        size = _check_n(n)
    for k, (i, j) in enumerate(pairs):
        for v in (i, j):
            if not 1 <= v <= size:
                raise GraphError(f"edges[{k}]: agent {v} in ({i}, {j}) is not in 1..{size}")
    return size


def materialise(edges: EdgesLike) -> list[Edge] | nx.Graph:
    """A NetworkX graph as is, any other iterable (even a generator) as a checked list."""
    return edges if isinstance(edges, nx.Graph) else as_edge_list(edges)


def undirected_pairs(edges: EdgesLike, n: int | None) -> tuple[int, list[tuple[int, int]]]:
    """``(N, bars)``: distinct undirected edges as 0-based sorted pairs, first-seen order."""
    edges = materialise(edges)
    size = num_agents(edges, n)
    seen: dict[tuple[int, int], None] = {}
    for i, j in as_edge_list(edges):
        seen.setdefault((min(i, j) - 1, max(i, j) - 1), None)
    return size, list(seen)


def as_positions(positions: Any, n: int | None = None, dim: int | None = None) -> np.ndarray:
    """Return positions as a finite float array of shape ``(N, d)``.

    Parameters
    ----------
    positions:
        An ``(N, d)`` array-like whose row ``k`` is agent ``k + 1``, or a mapping
        ``agent -> vector`` with keys exactly ``1..N``.
    n, dim:
        Expected number of agents / dimension, if known.

    Raises
    ------
    GraphError
        On a wrong shape, non-finite entries or bad mapping keys.
    """
    if isinstance(positions, Mapping):
        keys = [_as_label(k, "positions") for k in positions]
        size = len(keys)
        if sorted(keys) != list(range(1, size + 1)):
            raise GraphError(f"positions: mapping keys must be 1..{size}, got {sorted(keys)}")
        try:
            arr = np.array([np.asarray(positions[k], dtype=float) for k in range(1, size + 1)])
        except (TypeError, ValueError):
            raise GraphError("positions: mapping values must be equal-length vectors") from None
    else:
        try:
            arr = np.asarray(positions, dtype=float)
        except (TypeError, ValueError):
            raise GraphError(f"positions: expected an (N, d) array, got {positions!r}") from None
    if arr.ndim != 2 or arr.shape[0] < 1 or arr.shape[1] < 1:
        raise GraphError(f"positions: expected shape (N, d), got shape {arr.shape}")
    if n is not None and arr.shape[0] != n:
        raise GraphError(f"positions: expected {n} rows (one per agent), got {arr.shape[0]}")
    if dim is not None and arr.shape[1] != dim:
        raise GraphError(f"positions: expected {dim} columns (dim), got {arr.shape[1]}")
    if not np.all(np.isfinite(arr)):
        row = int(np.argwhere(~np.isfinite(arr))[0, 0])
        raise GraphError(f"positions: agent {row + 1} has a non-finite position {arr[row]}")
    return arr


def digraph_of(edges: EdgesLike, n: int | None = None) -> nx.DiGraph:
    """Directed constraint graph on nodes ``1..N``; an undirected NetworkX graph
    stands for mutual constraints, so each of its edges becomes both directions."""
    edges = materialise(edges)
    size = num_agents(edges, n)
    g = nx.DiGraph()
    g.add_nodes_from(range(1, size + 1))
    pairs = as_edge_list(edges)
    g.add_edges_from(pairs)
    if isinstance(edges, nx.Graph) and not edges.is_directed():
        g.add_edges_from((j, i) for i, j in pairs)
    return g


@dataclass(frozen=True, eq=False)
class FormationGraph:
    """Directed constraint graph ``G_c`` of a formation over agents ``1..N``.

    Thesis section 2.1.1: edge ``(i, j)`` is a one-way constraint of agent
    ``i`` towards agent ``j``; in/out-degrees, degrees of freedom, cycles,
    balance and strong connectivity are as defined there (strong connectivity
    in the usual sense: a directed path between every ordered pair of agents).

    Parameters
    ----------
    edges:
        Edge list or NetworkX graph (an undirected graph means mutual
        constraints, i.e. both directions). Duplicate edges are dropped, the
        first occurrence's order is kept; equality ignores the order.
    n:
        Number of agents; inferred from the labels (or the graph's nodes) if
        omitted.
    """

    edges: tuple[Edge, ...]
    n: int | None = None
    _digraph: nx.DiGraph = field(init=False, repr=False, compare=False, hash=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "edges", materialise(self.edges))
        g = digraph_of(self.edges, self.n)
        seen: dict[Edge, None] = {}
        if isinstance(self.edges, nx.Graph) and not self.edges.is_directed():
            pairs = [e for i, j in as_edge_list(self.edges) for e in ((i, j), (j, i))]
        else:
            pairs = as_edge_list(self.edges)
        for e in pairs:
            seen.setdefault(e, None)
        object.__setattr__(self, "edges", tuple(seen))
        object.__setattr__(self, "n", g.number_of_nodes())
        object.__setattr__(self, "_digraph", g)

    def __eq__(self, other: object) -> bool:
        """Same number of agents and the same set of directed edges (order ignored)."""
        if not isinstance(other, FormationGraph):
            return NotImplemented
        return self.n == other.n and set(self.edges) == set(other.edges)

    def __hash__(self) -> int:
        return hash((self.n, frozenset(self.edges)))

    @property
    def digraph(self) -> nx.DiGraph:
        """A copy of the constraint graph as a NetworkX ``DiGraph`` on ``1..N``."""
        return self._digraph.copy()

    def _check_agent(self, i: int) -> int:
        i = _as_label(i, "agent")
        if not 1 <= i <= self.n:
            raise GraphError(f"agent: {i} is not in 1..{self.n}")
        return i

    def out_degree(self, i: int) -> int:
        """Out-degree ``d_i^+`` of agent ``i``: its number of leaders (section 2.1.1)."""
        return int(self._digraph.out_degree(self._check_agent(i)))

    def in_degree(self, i: int) -> int:
        """In-degree ``d_i^-`` of agent ``i``: how many agents follow it (section 2.1.1)."""
        return int(self._digraph.in_degree(self._check_agent(i)))

    def leaders(self, i: int) -> tuple[int, ...]:
        """The agents ``j`` with ``(i, j)`` in the constraint graph, sorted."""
        return tuple(sorted(self._digraph.successors(self._check_agent(i))))

    def dof(self, i: int, dim: int = 2) -> int:
        """Degrees of freedom of agent ``i``: ``max(dim - d_i^+, 0)`` (section 2.1.1)."""
        return max(check_dim(dim) - self.out_degree(i), 0)

    def cycles(self) -> list[list[int]]:
        """Directed cycles (``nx.simple_cycles``), each starting at its smallest agent, sorted."""
        out = []
        for c in nx.simple_cycles(self._digraph):
            k = c.index(min(c))
            out.append(c[k:] + c[:k])
        return sorted(out, key=lambda c: (len(c), c))

    def is_acyclic(self) -> bool:
        """Whether the constraint graph has no directed cycle (``nx.is_directed_acyclic_graph``)."""
        return bool(nx.is_directed_acyclic_graph(self._digraph))

    def is_balanced(self) -> bool:
        """Whether ``d_i^+ = d_i^-`` for every agent (section 2.1.1)."""
        g = self._digraph
        return all(g.in_degree(v) == g.out_degree(v) for v in g.nodes)

    def is_strongly_connected(self) -> bool:
        """Whether every agent has a directed path to every other (``nx.is_strongly_connected``)."""
        return bool(nx.is_strongly_connected(self._digraph))

    def sensing_graph(self) -> FormationGraph:
        """Bidirectional supergraph of ``G_c`` (thesis section 3.2): both ``(i, j)`` and ``(j, i)``
        for each constraint edge ``(i, j)``."""
        pairs = [e for i, j in self.edges for e in ((i, j), (j, i))]
        return FormationGraph(pairs, n=self.n)

    def sensing_neighbours(self, i: int) -> tuple[int, ...]:
        """Agents that agent ``i`` senses (its leaders and followers, section 3.2), sorted."""
        i = self._check_agent(i)
        g = self._digraph
        return tuple(sorted(set(g.successors(i)) | set(g.predecessors(i))))
