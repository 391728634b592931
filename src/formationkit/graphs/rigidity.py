"""Rigidity of formation graphs (thesis section 2.1.2).

* The rigidity matrix ``R(p)`` of a realisation and infinitesimal rigidity
  (Asimow & Roth 1978; the Rigidity Matrix Theorem of the thesis's ref. [1]).
* Generic rigidity: in 2D by Laman's theorem (Laman 1970) decided with the
  (2,3) pebble game of Jacobs & Hendrickson (1997), in
  :mod:`~formationkit.graphs.pebble_game`; in any dimension by the rank of ``R``
  at seeded random realisations (Gluck 1975: generic rigidity is a property of
  the graph).
* Minimal rigidity: rigid with exactly ``dN - d(d+1)/2`` edges (``2N - 3`` in
  2D, ``3N - 6`` in 3D) for ``N >= d``.

Edge directions are ignored here, and ``(i, j)``/``(j, i)`` count as one bar.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from formationkit.errors import GraphError
from formationkit.graphs.formation import (
    EdgesLike,
    as_edge_list,
    as_positions,
    check_dim,
    num_agents,
    undirected_pairs,
)
from formationkit.graphs.pebble_game import pebble_game_rank, pebble_rank

__all__ = [
    "rigidity_matrix",
    "rigidity_rank_target",
    "is_infinitesimally_rigid",
    "pebble_game_rank",
    "generic_rank",
    "is_rigid",
    "is_minimally_rigid",
]

_PRIMES = (8388593, 8388587, 8388581)  # the three largest primes below 2**23
_PANEL = 64  # columns per elimination panel: 64 * prime**2 < 2**53 keeps float64 exact


def rigidity_rank_target(n: int, dim: int) -> int:
    """Rank of the rigidity matrix of an infinitesimally rigid realisation of ``n`` points.

    ``dim * n - dim (dim + 1) / 2`` when ``n >= dim`` and ``n (n - 1) / 2``
    (the complete graph on points in general position) when ``n < dim``; the
    two formulas agree at ``n = dim`` and ``n = dim + 1``. This is the standard
    convention (Asimow & Roth 1978): a realisation is infinitesimally rigid iff
    its only infinitesimal motions are the trivial ones of its affine span.
    """
    dim = check_dim(dim)
    if isinstance(n, bool) or not isinstance(n, int | np.integer) or n < 0:
        raise GraphError(f"n: must be a non-negative integer, got {n!r}")
    if n >= dim:
        return dim * n - dim * (dim + 1) // 2
    return n * (n - 1) // 2


def _rigidity_matrix(n: int, bars: list[tuple[int, int]], p: np.ndarray) -> np.ndarray:
    d = p.shape[1]
    r = np.zeros((len(bars), n * d))
    if bars:
        b = np.asarray(bars)
        rows = np.arange(len(bars))
        diff = p[b[:, 0]] - p[b[:, 1]]
        for k in range(d):
            r[rows, b[:, 0] * d + k] = diff[:, k]
            r[rows, b[:, 1] * d + k] = -diff[:, k]
    return r


def rigidity_matrix(edges: EdgesLike, positions: Any) -> np.ndarray:
    """Rigidity matrix ``R(p)`` of a realisation (thesis section 2.1.2, Rigidity Matrix Theorem).

    Row ``k`` belongs to the ``k``-th given edge ``(i, j)`` and holds
    ``(p_i - p_j)^T`` in agent ``i``'s ``d`` columns and ``(p_j - p_i)^T`` in
    agent ``j``'s; ``R(p) dp = 0`` are the first-order conditions for all edge
    lengths to stay constant. Columns are in agent order (agent 1 first).
    Directions and duplicates are kept as given (one row per listed edge).

    Parameters
    ----------
    edges:
        Edge list or NetworkX graph over agents ``1..N``.
    positions:
        ``(N, d)`` array (row ``k`` is agent ``k + 1``) or mapping agent -> vector.

    Returns
    -------
    ndarray, shape (m, N * d)
    """
    p = as_positions(positions)
    n = p.shape[0]
    pairs = as_edge_list(edges)
    num_agents(pairs, n)
    return _rigidity_matrix(n, [(i - 1, j - 1) for i, j in pairs], p)


def is_infinitesimally_rigid(edges: EdgesLike, positions: Any, tol: float = 1e-9) -> bool:
    """Whether a realisation is infinitesimally rigid (Asimow & Roth 1978).

    True iff ``rank R(p) = rigidity_rank_target(N, d)``, i.e. ``dN - d(d+1)/2``
    for ``N >= d`` and ``N(N-1)/2`` for ``N < d`` (see
    :func:`rigidity_rank_target`); a single agent is infinitesimally rigid.
    The rank counts singular values above ``tol`` times the largest one, so
    the test is invariant under scaling and rigid motions of the realisation.

    Parameters
    ----------
    edges:
        Edge list or NetworkX graph over agents ``1..N`` (directions ignored).
    positions:
        ``(N, d)`` array or mapping agent -> vector.
    tol:
        Relative singular-value threshold, ``0 < tol < 1``.
    """
    if not (isinstance(tol, float | int) and 0 < tol < 1):
        raise GraphError(f"tol: must be a number in (0, 1), got {tol!r}")
    p = as_positions(positions)
    n, bars = undirected_pairs(edges, p.shape[0])
    target = rigidity_rank_target(n, p.shape[1])
    if target == 0:
        return True
    if len(bars) < target:
        return False
    s = np.linalg.svd(_rigidity_matrix(n, bars, p), compute_uv=False)
    rank = int(np.sum(s > tol * s[0])) if s.size and s[0] > 0 else 0
    return rank == target


def _peel(n: int, bars: list[tuple[int, int]], dim: int) -> tuple[int, int, list[tuple[int, int]]]:
    """Remove vertices of degree ``<= dim`` while there are any.

    A vertex joined to ``k <= dim`` others adds exactly ``k`` to the generic
    rank (its ``k`` rows are independent in its own columns: the 0-extension
    lemma), so ``rank(G) = peeled + rank(core)``. Returns
    ``(peeled, core size, core bars re-indexed 0..)``.
    """
    adj: list[set[int]] = [set() for _ in range(n)]
    for u, v in bars:
        adj[u].add(v)
        adj[v].add(u)
    gone = [False] * n
    stack = [v for v in range(n) if len(adj[v]) <= dim]
    peeled = 0
    while stack:
        v = stack.pop()
        if gone[v] or len(adj[v]) > dim:
            continue
        gone[v] = True
        peeled += len(adj[v])
        for u in adj[v]:
            adj[u].discard(v)
            if not gone[u] and len(adj[u]) <= dim:
                stack.append(u)
        adj[v].clear()
    keep = [v for v in range(n) if not gone[v]]
    index = {v: k for k, v in enumerate(keep)}
    core = [(index[u], index[v]) for u in keep for v in adj[u] if u < v]
    return peeled, len(keep), core


def _rank_mod_p(a: np.ndarray, prime: int, stop_at: int) -> int:
    """Exact rank over GF(prime) of a matrix with integer entries in ``[0, prime)``.

    Blocked Gaussian elimination with row pivoting in float64: with
    ``prime < 2**23`` and panels of 64 columns every product and every sum of
    64 products stays below ``2**53``, so the arithmetic is exact.
    """
    pf = float(prime)
    rank = 0
    while a.shape[0] and a.shape[1] and rank < stop_at:
        b = min(_PANEL, a.shape[1])
        w = a[:, :b].copy()
        rest = a[:, b:]
        active = np.ones(a.shape[0], dtype=bool)
        mult = np.zeros((a.shape[0], b))
        pivots: list[int] = []
        inverses: list[int] = []
        for j in range(b):
            col = w[:, j]
            cand = np.flatnonzero(active & (col != 0))
            if cand.size == 0:
                continue
            i = int(cand[0])
            inv = pow(int(col[i]), prime - 2, prime)
            w[i] = np.mod(w[i] * inv, pf)
            active[i] = False
            others = np.flatnonzero(active & (col != 0))
            f = w[others, j].copy()
            w[others] = np.mod(w[others] - f[:, None] * w[i], pf)
            mult[others, len(pivots)] = f
            pivots.append(i)
            inverses.append(inv)
        k = len(pivots)
        rank += k
        remaining = np.flatnonzero(active)
        if k == 0 or rest.shape[1] == 0:
            a = rest[remaining]
            continue
        u = np.empty((k, rest.shape[1]))
        for t, i in enumerate(pivots):  # pivot rows' trailing parts: U = L11^-1 A12
            v = rest[i] - mult[i, :t] @ u[:t] if t else rest[i]
            u[t] = np.mod(np.mod(v, pf) * inverses[t], pf)
        a = np.mod(rest[remaining] - mult[remaining, :k] @ u, pf)  # trailing update
    return min(rank, stop_at)


def _random_rank(
    n: int, bars: list[tuple[int, int]], dim: int, rng: np.random.Generator, trials: int
) -> int:
    """Generic rank: peel low-degree vertices, then the exact rank of ``R(p)`` modulo a
    prime at random integer points, the largest over ``trials`` draws (one prime each)."""
    peeled, size, core = _peel(n, bars, dim)
    cap = min(len(core), rigidity_rank_target(size, dim)) if size else 0
    best = 0
    for t in range(trials if cap else 0):
        prime = _PRIMES[t % len(_PRIMES)]
        p = rng.integers(0, prime, size=(size, dim)).astype(float)
        r = np.mod(_rigidity_matrix(size, core, p), float(prime))
        best = max(best, _rank_mod_p(r, prime, cap))
        if best >= cap:
            break
    return peeled + best


def _method(method: str, dim: int) -> str:
    if method not in ("auto", "pebble", "random"):
        raise GraphError(f"method: must be 'auto', 'pebble' or 'random', got {method!r}")
    if method == "auto":
        return "pebble" if dim == 2 else "random"
    if method == "pebble" and dim != 2:
        raise GraphError(f"method: 'pebble' decides rigidity in 2D only, got dim={dim}")
    return method


def _check_trials(trials: Any) -> int:
    if isinstance(trials, bool) or not isinstance(trials, int | np.integer) or trials < 1:
        raise GraphError(f"trials: must be a positive integer, got {trials!r}")
    return int(trials)


def generic_rank(
    edges: EdgesLike,
    dim: int = 2,
    method: str = "auto",
    seed: int | None = 0,
    *,
    n: int | None = None,
    trials: int = 3,
) -> int:
    """Rank of the rigidity matrix at a generic realisation in ``R^dim``.

    Same methods and parameters as :func:`is_rigid`: ``"pebble"`` (2D, exact)
    or ``"random"`` (exact rank modulo a prime at random integer points, after
    peeling vertices of degree ``<= dim``; may under-estimate with the
    probability bounded there).
    """
    dim = check_dim(dim)
    how = _method(method, dim)
    size, bars = undirected_pairs(edges, n)
    if how == "pebble":
        return pebble_rank(size, bars)
    return _random_rank(size, bars, dim, np.random.default_rng(seed), _check_trials(trials))


def is_rigid(
    edges: EdgesLike,
    dim: int = 2,
    method: str = "auto",
    seed: int | None = 0,
    *,
    n: int | None = None,
    trials: int = 3,
) -> bool:
    """Whether a graph is generically rigid in ``R^dim`` (thesis section 2.1.2).

    The graph is rigid iff the rigidity matrix has rank
    ``rigidity_rank_target(N, dim)`` at a generic realisation.

    * ``"pebble"`` (2D only): Laman's theorem decided by the (2,3) pebble game
      (Jacobs & Hendrickson 1997); exact and combinatorial.
    * ``"random"`` (any dimension): vertices of degree ``<= dim`` are peeled
      off (each adds exactly its degree to the generic rank), then the rank of
      ``R(p)`` of the rest is computed exactly over GF(q), ``q`` a prime just
      below ``2**23`` (another one per trial), at a seeded point with integer
      coordinates uniform in ``{0, ..., q-1}``. That rank never exceeds the
      generic one, so "rigid" is always right. For a rigid graph some
      ``r x r`` minor of ``R`` (``r`` the target rank) is a non-zero
      polynomial of degree ``r``; by the Schwartz-Zippel lemma a draw misses
      full rank with probability ``<= r / q``, so ``P(false "flexible") <=
      (r / q)**trials`` (about ``5e-11`` for ``r = 3000``, 3 trials), unless
      that minor vanishes identically modulo every prime used (not excluded
      formally: all its integer coefficients would have to be multiples of
      them). Exact arithmetic avoids the ill-conditioning of ``R`` at random
      points of large graphs, where a floating-point rank is unreliable.
    * ``"auto"``: ``"pebble"`` in 2D, ``"random"`` otherwise.

    Directions are ignored and ``(i, j)``/``(j, i)`` count once. A single agent
    is rigid.

    Parameters
    ----------
    edges:
        Edge list or NetworkX graph over agents ``1..N``.
    dim, method:
        Dimension (positive integer); ``"auto"``, ``"pebble"`` or ``"random"``.
    seed, trials:
        Seed of the NumPy generator and number of draws for ``"random"``.
    n:
        Number of agents, if some have no edge (else inferred from the labels).
    """
    dim = check_dim(dim)
    size, bars = undirected_pairs(edges, n)
    return _rigid(size, bars, dim, _method(method, dim), seed, _check_trials(trials))


def _rigid(size, bars, dim, how, seed, trials) -> bool:
    target = rigidity_rank_target(size, dim)
    if len(bars) < target:
        return False
    if target == 0:
        return True
    if how == "pebble":
        return pebble_rank(size, bars, stop_at=target) == target
    return _random_rank(size, bars, dim, np.random.default_rng(seed), trials) == target


def is_minimally_rigid(
    edges: EdgesLike,
    dim: int = 2,
    method: str = "auto",
    seed: int | None = 0,
    *,
    n: int | None = None,
    trials: int = 3,
) -> bool:
    """Whether a graph is minimally rigid in ``R^dim`` (thesis section 2.1.2).

    Rigid (see :func:`is_rigid`) with exactly ``rigidity_rank_target(N, dim)``
    distinct undirected edges: ``2N - 3`` in 2D and ``3N - 6`` in 3D for
    ``N >= dim``, and the complete graph ``N(N-1)/2`` for smaller ``N``. Then
    removing any edge makes the graph flexible (Laman 1970 in 2D).
    """
    dim = check_dim(dim)
    how, trials = _method(method, dim), _check_trials(trials)
    size, bars = undirected_pairs(edges, n)
    if len(bars) != rigidity_rank_target(size, dim):
        return False
    return _rigid(size, bars, dim, how, seed, trials)
