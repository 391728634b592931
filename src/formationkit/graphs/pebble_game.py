"""The (2,3) pebble game: the generic rank of the 2D rigidity matroid (thesis section 2.1.2).

Jacobs & Hendrickson (1997); by Laman's theorem (Laman 1970) it decides generic
rigidity in the plane (:func:`~formationkit.graphs.rigidity.is_rigid`,
``method="pebble"``). Edge directions are ignored, and ``(i, j)``/``(j, i)`` count
as one bar.
"""

from __future__ import annotations

from formationkit.graphs.formation import EdgesLike, undirected_pairs

__all__ = ["pebble_game_rank"]


def pebble_game_rank(edges: EdgesLike, n: int | None = None) -> int:
    """Generic rank of the 2D rigidity matroid by the (2,3) pebble game.

    Jacobs & Hendrickson (1997): every agent holds two pebbles; a bar is
    accepted (independent) iff four pebbles can be gathered on its ends by
    reversing paths of the pebble digraph, and then one pebble covers it. The
    number of accepted bars is the size of a largest (2,3)-sparse ("Laman")
    subgraph, which by Laman's theorem is the rank of ``R(p)`` at a generic
    ``p`` in the plane. Runs in ``O(N |E|)``.
    ``n`` gives the number of agents if some have no edge.
    """
    size, bars = undirected_pairs(edges, n)
    return pebble_rank(size, bars)


def pebble_rank(n: int, bars: list[tuple[int, int]], stop_at: int | None = None) -> int:
    """Rank of the (2, 3) pebble game on ``n`` nodes and 0-based ``bars``, stopping early at
    ``stop_at`` independent bars if given."""
    pebbles = [2] * n
    out: list[set[int]] = [set() for _ in range(n)]  # u -> v: bar uv covered by a pebble of u
    mark = [0] * n
    stamp = 0
    parent = [0] * n

    def fetch(u: int, hold: int) -> bool:
        """Move one free pebble to ``u`` from a vertex reachable from it (not ``u``, ``hold``)."""
        nonlocal stamp
        stamp += 1
        mark[u] = stamp
        stack = [u]
        while stack:
            x = stack.pop()
            for y in out[x]:
                if mark[y] == stamp:
                    continue
                mark[y] = stamp
                parent[y] = x
                if y != hold and pebbles[y] > 0:
                    pebbles[y] -= 1
                    pebbles[u] += 1
                    z = y
                    while z != u:  # reverse the path u -> ... -> y
                        w = parent[z]
                        out[w].remove(z)
                        out[z].add(w)
                        z = w
                    return True
                stack.append(y)
        return False

    rank = 0
    for u, v in bars:
        while pebbles[u] < 2 and fetch(u, v):
            pass
        while pebbles[v] < 2 and fetch(v, u):
            pass
        if pebbles[u] == 2 and pebbles[v] == 2:
            pebbles[u] -= 1
            out[u].add(v)
            rank += 1
            if stop_at is not None and rank >= stop_at:
                break
    return rank
