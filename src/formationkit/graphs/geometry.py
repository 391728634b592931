"""Circle and sphere intersections, flip ambiguity, realisations of acyclic MPFs.

An ordinary follower of a 2D acyclic MPF must sit at distance ``d_ij`` from
each of its two leaders: at an intersection of two circles, of which there are
generically two, mirror images in the line through the leaders (flip
ambiguity, thesis Fig. 2.1). The hierarchical laws of thesis section 3.6 track
the intersection closest to the agent. In 3D three spheres meet in two mirror
points as well.

Tolerance: with ``s`` the largest of the radii and centre distances, circles
that miss each other by at most ``tol s`` (centre distance beyond ``r1 + r2``
or below ``|r1 - r2|`` by that much) still touch, and two intersection points
closer than ``2 tol s`` (half-chord ``<= tol s``) are returned as one: the
tangent case. Centres closer than ``tol s`` (or, for spheres, collinear within
``tol s``) give no isolated point (none or infinitely many). Three spheres are
the circle where spheres 1 and 2 meet, cut by sphere 3. ``tol = 1e-12`` by
default. Half-chords come from a Heron-type product, accurate also for nearly
tangent circles.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np

from formationkit.errors import GraphError
from formationkit.graphs.formation import as_positions
from formationkit.graphs.persistence import mpf_roles

__all__ = [
    "circle_intersections",
    "closest_circle_intersection",
    "sphere_intersections",
    "closest_sphere_intersection",
    "realize_mpf",
]

_TOL = 1e-12


def _vec(x: Any, dim: int, field: str) -> np.ndarray:
    try:
        v = np.asarray(x, dtype=float)
    except (TypeError, ValueError):
        raise GraphError(f"{field}: expected a vector of {dim} numbers, got {x!r}") from None
    if v.shape != (dim,):
        raise GraphError(f"{field}: expected shape ({dim},), got {v.shape}")
    if not np.all(np.isfinite(v)):
        raise GraphError(f"{field}: must be finite, got {v}")
    return v


def _radius(r: Any, field: str) -> float:
    if isinstance(r, bool) or not isinstance(r, int | float | np.integer | np.floating):
        raise GraphError(f"{field}: expected a number, got {r!r}")
    if not (np.isfinite(r) and r >= 0):
        raise GraphError(f"{field}: must be finite and >= 0, got {r}")
    return float(r)


def _check_tol(tol: Any) -> float:
    if not (isinstance(tol, int | float) and 0 <= tol < 1):
        raise GraphError(f"tol: must be a number in [0, 1), got {tol!r}")
    return float(tol)


def _chord(d: float, r1: float, r2: float, tol: float, s: float) -> tuple[float, float] | None:
    """Chord of two circles with centres ``d > 0`` apart: ``(a, h)`` with ``a`` the signed
    distance of the chord from centre 1 towards centre 2 and ``h >= 0`` its half-length,
    or ``None`` if they miss each other by more than ``tol * s``."""
    apart = d - (r1 + r2)  # > 0: outside each other
    nested = abs(r1 - r2) - d  # > 0: one inside the other
    if apart > tol * s or nested > tol * s:
        return None
    a = ((d - r2) * (d + r2) + r1 * r1) / (2.0 * d)
    # Heron-type product, accurate also for nearly tangent circles; < 0 only within tol
    h2 = (d + r1 + r2) * (-apart) * (d - abs(r1 - r2)) * (d + abs(r1 - r2)) / (4.0 * d * d)
    return a, float(np.sqrt(max(h2, 0.0)))


def _circles(c1, r1, c2, r2, tol) -> tuple[np.ndarray, str]:
    """Intersection points and, if there are none, why."""
    d = float(np.linalg.norm(c2 - c1))
    s = max(r1, r2, d)
    if d <= tol * s or s == 0.0:
        return np.empty((0, 2)), f"the centres coincide (r1={r1}, r2={r2})"
    chord = _chord(d, r1, r2, tol, s)
    if chord is None:
        return np.empty((0, 2)), f"the circles do not meet (r1={r1}, r2={r2}, centre distance {d})"
    a, h = chord
    u = (c2 - c1) / d
    base = c1 + a * u
    if h <= tol * s:  # tangent
        return base[None, :], ""
    perp = np.array([-u[1], u[0]])
    return np.stack([base + h * perp, base - h * perp]), ""


def circle_intersections(
    c1: Any, r1: float, c2: Any, r2: float, *, tol: float = _TOL
) -> np.ndarray:
    """Intersection points of two circles in the plane (flip ambiguity, thesis Fig. 2.1).

    With ``d = |c2 - c1|``, the common chord lies at ``a = (d^2 + r1^2 - r2^2) / (2d)``
    from ``c1`` along ``c2 - c1`` and has half-length ``h = sqrt(r1^2 - a^2)``
    (computed as a product of the four Heron factors).

    Returns
    -------
    ndarray, shape (k, 2)
        ``k = 2`` points (first the one to the left of the direction
        ``c1 -> c2``), ``k = 1`` for tangent circles, ``k = 0`` if they do not
        meet or the centres coincide. See the module docstring for ``tol``.
    """
    a, b = _vec(c1, 2, "c1"), _vec(c2, 2, "c2")
    return _circles(a, _radius(r1, "r1"), b, _radius(r2, "r2"), _check_tol(tol))[0]


def _closest(points: np.ndarray, why: str, point: np.ndarray) -> np.ndarray:
    if points.shape[0] == 0:
        raise GraphError(f"no intersection: {why}")
    k = int(np.argmin(np.linalg.norm(points - point, axis=1)))
    return points[k].copy()


def closest_circle_intersection(
    c1: Any, r1: float, c2: Any, r2: float, point: Any, *, tol: float = _TOL
) -> np.ndarray:
    """The intersection of two circles nearest to ``point`` (thesis Fig. 2.1, section 3.6).

    Resolves the flip ambiguity the way the hierarchical cohesive-motion law
    does: an ordinary follower goes to the admissible position closest to it.

    Raises
    ------
    GraphError
        If the circles do not meet (the message gives the radii and the
        centre distance) or their centres coincide.
    """
    a, b = _vec(c1, 2, "c1"), _vec(c2, 2, "c2")
    pts, why = _circles(a, _radius(r1, "r1"), b, _radius(r2, "r2"), _check_tol(tol))
    return _closest(pts, why, _vec(point, 2, "point"))


def _spheres(c1, r1, c2, r2, c3, r3, tol) -> tuple[np.ndarray, str]:
    d = float(np.linalg.norm(c2 - c1))
    s = max(r1, r2, r3, d, float(np.linalg.norm(c3 - c1)))
    if d <= tol * s or s == 0.0:
        return np.empty((0, 3)), f"centres c1 and c2 coincide (r1={r1}, r2={r2})"
    ex = (c2 - c1) / d
    i = float(ex @ (c3 - c1))
    t = c3 - c1 - i * ex
    j = float(np.linalg.norm(t))
    if j <= tol * s:
        return np.empty((0, 3)), "the three centres are collinear"
    ey = t / j
    ez = np.cross(ex, ey)
    why = (
        f"the spheres do not meet (r1={r1}, r2={r2}, r3={r3}, centre distances "
        f"{d}, {float(np.linalg.norm(c3 - c1))}, {float(np.linalg.norm(c3 - c2))})"
    )
    first = _chord(d, r1, r2, tol, s)  # spheres 1, 2 meet in a circle: plane x, radius rho
    if first is None:
        return np.empty((0, 3)), why
    x, rho = first
    off = abs(x - i)  # sphere 3 cuts that plane in a circle of radius rho3 around c1 + x ex + j ey
    if off - r3 > tol * s:
        return np.empty((0, 3)), why
    rho3 = float(np.sqrt(max((r3 - off) * (r3 + off), 0.0)))
    second = _chord(j, rho, rho3, tol, s)
    if second is None:
        return np.empty((0, 3)), why
    y, z = second
    base = c1 + x * ex + y * ey
    if z <= tol * s:  # tangent
        return base[None, :], ""
    return np.stack([base + z * ez, base - z * ez]), ""


def sphere_intersections(
    c1: Any, r1: float, c2: Any, r2: float, c3: Any, r3: float, *, tol: float = _TOL
) -> np.ndarray:
    """Intersection points of three spheres in ``R^3`` (trilateration; 3D flip ambiguity).

    In the frame ``e_x = (c2 - c1)/d``, ``e_y`` towards ``c3`` in the centres'
    plane, ``e_z = e_x x e_y``, the points are ``c1 + x e_x + y e_y +- z e_z``.

    Returns
    -------
    ndarray, shape (k, 3)
        ``k = 2`` (first the one on the ``+e_z`` side), ``1`` (tangency) or
        ``0`` (no meeting, coincident or collinear centres). See the module
        docstring for ``tol``.
    """
    cs = [_vec(c, 3, f"c{k}") for k, c in enumerate((c1, c2, c3), start=1)]
    rs = [_radius(r, f"r{k}") for k, r in enumerate((r1, r2, r3), start=1)]
    return _spheres(cs[0], rs[0], cs[1], rs[1], cs[2], rs[2], _check_tol(tol))[0]


def closest_sphere_intersection(
    c1: Any, r1: float, c2: Any, r2: float, c3: Any, r3: float, point: Any, *, tol: float = _TOL
) -> np.ndarray:
    """The intersection of three spheres nearest to ``point`` (3D analogue of Fig. 2.1).

    Raises
    ------
    GraphError
        If the spheres have no isolated common point; the message says why
        (radii and centre distances, or degenerate centres).
    """
    cs = [_vec(c, 3, f"c{k}") for k, c in enumerate((c1, c2, c3), start=1)]
    rs = [_radius(r, f"r{k}") for k, r in enumerate((r1, r2, r3), start=1)]
    pts, why = _spheres(cs[0], rs[0], cs[1], rs[1], cs[2], rs[2], _check_tol(tol))
    return _closest(pts, why, _vec(point, 3, "point"))


def _towards(centre: np.ndarray, radius: float, target: np.ndarray, normal=None) -> np.ndarray:
    """Point at ``radius`` from ``centre`` nearest to ``target`` (in the plane normal to
    ``normal`` through ``centre`` if given)."""
    v = target - centre
    if normal is not None:
        v = v - (v @ normal) * normal
    nv = float(np.linalg.norm(v))
    if nv <= 1e-12 * max(radius, 1.0):  # no preferred direction: take any admissible one
        e = np.zeros_like(centre)
        e[int(np.argmin(np.abs(normal))) if normal is not None else 0] = 1.0
        v = e - (e @ normal) * normal if normal is not None else e
        nv = float(np.linalg.norm(v))
    return centre + radius * v / nv


def realize_mpf(edges: Any, lengths: Any, guess: Any, dim: int = 2) -> np.ndarray:
    """Positions of an acyclic MPF meeting every distance constraint, near ``guess``.

    Places the agents in the order of :func:`mpf_roles`: the leader at its
    guess, the first follower at distance ``d_21`` from it towards its guess,
    (3D) the second follower on the circle of admissible points nearest its
    guess, and each ordinary follower at the intersection of its leaders'
    circles (spheres) nearest its guess, resolving flip ambiguity as in thesis
    section 3.6. Useful for initial configurations that satisfy all
    constraints (thesis Assumption 3.2.1).

    Parameters
    ----------
    edges:
        Constraint graph of an acyclic MPF.
    lengths:
        Mapping ``(i, j) -> d_ij > 0`` for every edge (``(j, i)`` also accepted).
    guess:
        ``(N, dim)`` array of approximate positions.
    dim:
        2 or 3.

    Raises
    ------
    GraphError
        If the graph is not an acyclic MPF, a length is missing or invalid, or
        an agent's leaders' circles (spheres) do not meet.
    """
    roles = mpf_roles(edges, dim)
    n = len(roles.order)
    ref = as_positions(guess, n=n, dim=dim)

    def length(i: int, j: int) -> float:
        value = lengths.get((i, j), lengths.get((j, i))) if isinstance(lengths, Mapping) else None
        if value is None:
            raise GraphError(f"lengths: no length for edge ({i}, {j})")
        if isinstance(value, bool) or not (np.isfinite(value) and value > 0):
            raise GraphError(f"lengths[({i}, {j})]: must be finite and > 0, got {value!r}")
        return float(value)

    p = np.zeros((n, dim))
    p[roles.leader - 1] = ref[roles.leader - 1]
    for v in roles.order[1:]:
        leads = roles.followers[v]
        r = [length(v, j) for j in leads]
        c = [p[j - 1] for j in leads]
        try:
            if len(leads) == 1:
                p[v - 1] = _towards(c[0], r[0], ref[v - 1])
            elif dim == 2:
                p[v - 1] = closest_circle_intersection(c[0], r[0], c[1], r[1], ref[v - 1])
            elif len(leads) == 3:
                p[v - 1] = closest_sphere_intersection(
                    c[0], r[0], c[1], r[1], c[2], r[2], ref[v - 1]
                )
            else:  # 3D second follower: a circle of admissible points around the axis c0-c1
                axis = c[1] - c[0]
                d = float(np.linalg.norm(axis))
                pts, why = _circles(np.zeros(2), r[0], np.array([d, 0.0]), r[1], _TOL)
                if pts.shape[0] == 0:
                    raise GraphError(f"no intersection: {why}")
                e = axis / d
                p[v - 1] = _towards(c[0] + pts[0, 0] * e, abs(pts[0, 1]), ref[v - 1], e)
        except GraphError as err:
            raise GraphError(f"agent {v} (leaders {leads}): {err}") from None
    return p
