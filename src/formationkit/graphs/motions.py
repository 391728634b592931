"""Infinitesimal motions of a framework: the trivial ones and a basis of its flexes.

An infinitesimal motion of a realisation ``p`` is a velocity assignment ``q`` (one vector per
agent) with ``R(p) q = 0``: to first order no constraint length changes (thesis section
2.1.2, the Rigidity Matrix Theorem). The trivial motions, translations and rotations of the
whole formation, are always among them; a framework is infinitesimally rigid exactly when
there are no others. A non-rigid formation's other motions, its *flexes*, say how it can
deform without any agent noticing a change of its distances: what ``formationkit graph``
shows for a graph that is not rigid.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from scipy.linalg import null_space

from formationkit.errors import GraphError
from formationkit.graphs.formation import as_edge_list, as_positions, num_agents
from formationkit.graphs.rigidity import rigidity_matrix

__all__ = ["nontrivial_flexes", "trivial_motions"]


def trivial_motions(positions: Any) -> np.ndarray:
    """An orthonormal basis of the translations and rotations of ``positions``, ``(k, N, d)``.

    ``d`` translations and ``d(d-1)/2`` rotations (the skew matrices ``E_ab`` applied to
    every agent's position); ``k`` is smaller when the agents are affinely degenerate (all on
    a line in 3D, or one point), where some rotations move nothing.
    """
    p = as_positions(positions)
    n, d = p.shape
    vectors = []
    for a in range(d):
        t = np.zeros((n, d))
        t[:, a] = 1.0
        vectors.append(t.reshape(-1))
    centred = p - p.mean(axis=0)
    for a in range(d):
        for b in range(a + 1, d):
            w = np.zeros((n, d))
            w[:, a], w[:, b] = -centred[:, b], centred[:, a]
            vectors.append(w.reshape(-1))
    basis = _orthonormal(np.array(vectors).T)
    return basis.T.reshape(-1, n, d)


def _orthonormal(columns: np.ndarray, tol: float = 1e-9) -> np.ndarray:
    """An orthonormal basis (as columns) of the span of ``columns``."""
    if columns.size == 0:
        return columns
    u, s, _ = np.linalg.svd(columns, full_matrices=False)
    keep = s > tol * max(1.0, s[0]) if s.size else np.zeros(0, bool)
    return u[:, keep]


def nontrivial_flexes(edges: Any, positions: Any, tol: float = 1e-9) -> np.ndarray:
    """An orthonormal basis of the flexes of a realisation, ``(k, N, d)``; ``k = 0`` if rigid.

    The flexes are the infinitesimal motions (the null space of ``R(p)``) orthogonal to the
    trivial ones; ``k`` is the number of independent ways the framework deforms. Rows of a
    flex are agents 1..N. ``tol`` is the relative singular-value threshold of the null space.

    Raises GraphError for an edge outside the positions' agents or a ``tol`` not in (0, 1).
    """
    if not (isinstance(tol, float | int) and 0 < tol < 1):
        raise GraphError(f"tol: must be a number in (0, 1), got {tol!r}")
    p = as_positions(positions)
    n, d = p.shape
    num_agents(as_edge_list(edges), n)
    r = rigidity_matrix(edges, p)
    scale = max(1.0, float(np.abs(r).max(initial=0.0)))
    motions = null_space(r / scale, rcond=tol) if r.size else np.eye(n * d)
    trivial = trivial_motions(p).reshape(-1, n * d).T
    rest = motions - trivial @ (trivial.T @ motions)
    flexes = _orthonormal(rest, tol=1e-7)
    return flexes.T.reshape(-1, n, d)
