"""Henneberg constructions (thesis section 2.1.3, Fig. 2.3).

Vertex addition (Henneberg type I) joins a new agent to ``d`` existing ones
and keeps a graph minimally rigid in ``R^d``; edge splitting (type II) removes
an edge ``ij`` and joins a new agent to ``i``, ``j`` and ``d - 1`` others.
Every minimally rigid graph in the plane is built from one edge by these two
moves (Henneberg 1911; Tay & Whiteley 1985). Directing each new agent's edges
out of it builds an acyclic minimally persistent formation (Hendrickx et al.
2007), the construction of Fig. 2.3.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from formationkit.errors import GraphError
from formationkit.graphs.formation import (
    EdgesLike,
    as_edge_list,
    check_dim,
    materialise,
    num_agents,
)
from formationkit.graphs.persistence import MPFRoles, mpf_roles

__all__ = ["HennebergMPF", "henneberg_mpf", "vertex_addition", "edge_split"]


@dataclass(frozen=True, eq=False)
class HennebergMPF:
    """A random acyclic minimally persistent formation and a generic realisation of it.

    Attributes
    ----------
    edges:
        Directed constraint edges ``(i, j)``, agent ``i`` follows ``j``, in
        construction order (agent 2's edge first).
    positions:
        ``(n, dim)`` array, row ``k`` is agent ``k + 1``.
    roles:
        Leader 1, first follower 2, (3D) second follower 3, ordinary followers.
    dim:
        2 or 3.
    """

    edges: list[tuple[int, int]]
    positions: np.ndarray
    roles: MPFRoles
    dim: int

    @property
    def n(self) -> int:
        """Number of agents."""
        return int(self.positions.shape[0])


_BATCH = 32  # candidate positions drawn at once for one new agent
_BATCHES = 200  # batches per agent before the construction starts again
_RESTARTS = 100


def _first_good(x: np.ndarray, leaders: np.ndarray, min_dist: float, min_spread: float) -> int:
    """Index of the first candidate row of ``x`` that is at least ``min_dist`` from each
    leader and whose unit vectors to the leaders have smallest singular value
    ``>= min_spread`` (always true for a single leader); -1 if none."""
    u = leaders[None, :, :] - x[:, None, :]  # (batch, leaders, dim)
    dist = np.linalg.norm(u, axis=2)
    ok = dist.min(axis=1) >= min_dist
    if leaders.shape[0] > 1 and ok.any():
        s = np.linalg.svd(u[ok] / dist[ok][:, :, None], compute_uv=False)[:, -1]
        ok[np.flatnonzero(ok)] = s >= min_spread
    hits = np.flatnonzero(ok)
    return int(hits[0]) if hits.size else -1


def henneberg_mpf(
    n: int,
    dim: int = 2,
    seed: int | np.random.Generator | None = None,
    *,
    box: float | None = None,
    min_spread: float = 0.5,
) -> HennebergMPF:
    """Random acyclic minimally persistent formation by vertex additions (thesis Fig. 2.3).

    Agent 1 is the leader and agent 2 the first follower (edge ``(2, 1)``).
    In 3D agent 3 is the second follower with leaders 1 and 2. Every later
    agent ``k`` picks ``dim`` distinct leaders uniformly among agents
    ``1..k-1`` and gets the out-edges ``(k, j)``: a Henneberg vertex addition,
    so the graph stays minimally rigid with out-degrees ``<= dim``, i.e.
    minimally persistent and acyclic.

    Positions are uniform in the box ``[0, box]^dim`` (default side
    ``n ** (1 / dim)``: about one agent per unit area/volume). A drawn position
    is kept only if it is at least ``0.05 * box / n**(1/dim)`` from each leader
    and the unit vectors from it to its leaders have smallest singular value
    ``>= min_spread`` (2D: the two leader directions are at least about 41
    degrees from parallel; 3D: far from coplanar); candidates are drawn 32 at
    a time and the leaders are redrawn when none of a batch qualifies. After
    20 failed batches candidates are also drawn near the leaders (Gaussian
    around their centroid, inside the box), and after 200 the construction
    starts again from agent 1 (forced leaders can make a position impossible,
    e.g. agent 4 in 3D over a flat triangle 1, 2, 3). This keeps each new
    agent's rows of the rigidity matrix well conditioned, so the realisation is
    infinitesimally rigid with a comfortable margin even for ``n = 1000``
    (uniform positions without the check give ``sigma_min / sigma_max``
    around ``1e-10`` there). Runs in ``O(n)``.

    Parameters
    ----------
    n:
        Number of agents, ``>= 2``.
    dim:
        2 or 3.
    seed:
        Seed or NumPy ``Generator``; the same seed gives the same formation.
    box:
        Side of the box positions are drawn in.
    min_spread:
        Conditioning threshold in ``(0, 1)`` described above.
    """
    if isinstance(n, bool) or not isinstance(n, int | np.integer) or n < 2:
        raise GraphError(
            f"n: a formation built from leader and first follower needs n >= 2, got {n!r}"
        )
    n = int(n)
    dim = check_dim(dim, (2, 3))
    if not (isinstance(min_spread, float | int) and 0 < min_spread < 1):
        raise GraphError(f"min_spread: must be in (0, 1), got {min_spread!r}")
    side = float(n ** (1.0 / dim)) if box is None else box
    if not (isinstance(side, float | int) and np.isfinite(side) and side > 0):
        raise GraphError(f"box: must be a positive finite number, got {box!r}")
    rng = seed if isinstance(seed, np.random.Generator) else np.random.default_rng(seed)
    min_dist = 0.05 * side / n ** (1.0 / dim)
    for _ in range(_RESTARTS):
        built = _build(rng, n, dim, side, min_dist, min_spread)
        if built is not None:
            edges, pos = built
            return HennebergMPF(
                edges=edges, positions=pos, roles=mpf_roles(edges, dim, n=n), dim=dim
            )
    raise GraphError(  # pragma: no cover - needs an absurd min_spread
        f"min_spread: no well-conditioned realisation found with min_spread={min_spread}"
    )


def _build(rng, n, dim, side, min_dist, min_spread):
    """One attempt at the construction; ``None`` if some agent finds no admissible position
    (possible when its leaders are forced, e.g. agent 4 in 3D on a flat triangle)."""
    pos = np.empty((n, dim))
    pos[0] = rng.uniform(0.0, side, dim)
    edges: list[tuple[int, int]] = []
    for k in range(1, n):  # 0-based index of the new agent, label k + 1
        m = min(k, dim)
        for batch in range(_BATCHES):
            if m == k:
                lead = np.arange(k)
            else:
                lead = rng.choice(k, size=m, replace=False) if k < 64 else _distinct(rng, k, m)
            if batch < _BATCHES // 10:
                cand = rng.uniform(0.0, side, (_BATCH, dim))
            else:  # uniform draws keep failing: also try near the leaders
                centre = pos[lead].mean(axis=0)
                spread = max(float(np.linalg.norm(pos[lead] - centre, axis=1).mean()), min_dist)
                cand = centre + rng.normal(scale=spread, size=(_BATCH, dim))
                cand = cand[np.all((cand >= 0.0) & (cand <= side), axis=1)]
                if cand.shape[0] == 0:
                    continue
            hit = _first_good(cand, pos[lead], min_dist, min_spread)
            if hit >= 0:
                pos[k] = cand[hit]
                break
        else:
            return None
        edges.extend((k + 1, int(j) + 1) for j in sorted(lead))
    return edges, pos


def _distinct(rng: np.random.Generator, k: int, m: int) -> np.ndarray:
    """``m`` distinct integers uniform in ``0..k-1`` by rejection (fast for ``m << k``)."""
    while True:
        draw = rng.integers(0, k, size=m)
        if len(set(draw.tolist())) == m:
            return draw


def _existing(agents: Any, size: int, field: str) -> list[int]:
    try:
        vs = [int(v) for v in agents]
    except (TypeError, ValueError):
        raise GraphError(f"{field}: expected a list of agents, got {agents!r}") from None
    if len(set(vs)) != len(vs) or any(not 1 <= v <= size for v in vs):
        raise GraphError(f"{field}: need distinct agents in 1..{size}, got {vs}")
    return vs


def vertex_addition(
    edges: EdgesLike, leaders: Any, *, n: int | None = None
) -> list[tuple[int, int]]:
    """Henneberg vertex addition (type I): new agent ``N + 1`` with out-edges to ``leaders``.

    With ``d`` distinct leaders it keeps minimal rigidity in ``R^d`` (and
    minimal persistence, as in thesis Fig. 2.3). Returns the new edge list.
    """
    edges = materialise(edges)
    size = num_agents(edges, n)
    new = size + 1
    return as_edge_list(edges) + [(new, j) for j in _existing(leaders, size, "leaders")]


def edge_split(
    edges: EdgesLike, edge: tuple[int, int], others: Any, *, n: int | None = None
) -> list[tuple[int, int]]:
    """Henneberg edge split (type II): remove ``edge = (i, j)`` and add agent ``N + 1``
    with out-edges to ``i``, ``j`` and each of ``others`` (1 agent in 2D, 2 in 3D).

    Keeps minimal rigidity in ``R^d`` for ``d - 1`` distinct ``others``
    different from ``i`` and ``j`` (Tay & Whiteley 1985). The new agent has
    ``d + 1`` leaders, so the result is not persistent as given.
    """
    edges = materialise(edges)
    size = num_agents(edges, n)
    pairs = as_edge_list(edges)
    try:
        i, j = (int(v) for v in edge)
    except (TypeError, ValueError):
        raise GraphError(f"edge: expected a pair (i, j), got {edge!r}") from None
    kept = [e for e in pairs if e not in ((i, j), (j, i))]
    if len(kept) == len(pairs):
        raise GraphError(f"edge: ({i}, {j}) is not an edge of the graph")
    rest = _existing(others, size, "others")
    if i in rest or j in rest:
        raise GraphError(f"others: must not contain the split edge's ends {i}, {j}, got {rest}")
    new = size + 1
    return kept + [(new, i), (new, j)] + [(new, v) for v in rest]
