"""Speed limitations of thesis section 3.6: Lemma 3.6.1 (3.28)-(3.34) and checks of Lemma 3.6.2.

Lemma 3.6.1. For a rigid triangle A1 A2 A3 the two distance constraints give
r_31^T v_3 = r_31^T v_1 and r_32^T v_3 = r_32^T v_2 (3.30), so
v_3^T R v_3 = (r_31^T v_1)^2 + (r_32^T v_2)^2 with R = r_31 r_31^T + r_32 r_32^T
(3.32) and ||v_3||^2 <= (d_13^2 ||v_1||^2 + d_23^2 ||v_2||^2) / lambda_min(R) (3.31).

In 3D the lemma as stated is vacuous: R is 3x3 of rank 2 (a sum of two rank-one
matrices), so det R = 0 and lambda_min(R) = 0 for every triangle; the thesis's
"det(R) != 0 since the agents are not coplanar" cannot hold for three points.
Physically, a rotation about the axis through A1 and A2 keeps v_1 = v_2 = 0
while v_3 != 0 (normal to the triangle's plane): no bound on ||v_3|| in terms
of ||v_1||, ||v_2|| exists. What the two constraints do bound is the in-plane
component P v_3 (P the orthogonal projection onto span(r_31, r_32)), with
lambda_min of R restricted to that plane (:func:`in_plane_speed_bound_v3`,
equal to (3.31) in 2D).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from formationkit.errors import FormationError

_TOL = 1e-12


def _vec(x, field: str, dim: int | None = None) -> np.ndarray:
    v = np.asarray(x, dtype=float)
    if v.ndim != 1 or v.shape[0] not in (2, 3) or (dim is not None and v.shape[0] != dim):
        want = f"({dim},)" if dim else "(2,) or (3,)"
        raise FormationError(f"expected shape {want}, got {v.shape}", field=field)
    if not np.all(np.isfinite(v)):
        raise FormationError(f"must be finite, got {v}", field=field)
    return v


def _triangle(r31, r32, v1, v2):
    a = _vec(r31, "r31")
    b, w1, w2 = (_vec(x, f, a.shape[0]) for x, f in ((r32, "r32"), (v1, "v1"), (v2, "v2")))
    sv = np.linalg.svd(np.stack([a, b], axis=1), compute_uv=False)
    if sv[-1] <= _TOL * max(sv[0], 1e-300):
        raise FormationError(
            "r31, r32: the triangle is degenerate (collinear agents, "
            f"sigma_min/sigma_max = {sv[-1] / max(sv[0], 1e-300):.3g})"
        )
    numerator = (a @ a) * (w1 @ w1) + (b @ b) * (w2 @ w2)  # d_13^2 ||v_1||^2 + d_23^2 ||v_2||^2
    return a, b, numerator, float(sv[-1] ** 2)


def speed_bound_v3(r31, r32, v1, v2) -> float:
    """The bound (3.31) of Lemma 3.6.1 on ||v_3||, as the thesis states it, in 2D and 3D.

    ``sqrt((d_13^2 ||v_1||^2 + d_23^2 ||v_2||^2) / lambda_min(r_31 r_31^T + r_32 r_32^T))``
    with ``r_3j = p_3 - p_j`` and ``d_j3 = ||r_3j||``. In 3D lambda_min(R) = 0
    always (rank 2, see the module docstring) and ``inf`` is returned: the
    bound is vacuous. Use :func:`in_plane_speed_bound_v3` for what the two
    constraints do bound.

    Raises
    ------
    FormationError
        For a degenerate (collinear) triangle or malformed vectors.
    """
    a, b, numerator, _ = _triangle(r31, r32, v1, v2)
    lam = np.linalg.eigvalsh(np.outer(a, a) + np.outer(b, b))
    if lam[0] <= _TOL * lam[-1]:
        return float("inf")
    return float(np.sqrt(numerator / lam[0]))  # eq. (3.31)


def in_plane_speed_bound_v3(r31, r32, v1, v2) -> float:
    """Bound on the in-plane part ||P v_3|| of A3's velocity, the meaningful (3.31) in 3D.

    lambda_min of R = r_31 r_31^T + r_32 r_32^T restricted to the plane
    span(r_31, r_32) is the smallest eigenvalue of the 2x2 Gram matrix
    [r_31 r_32]^T [r_31 r_32]; since r_3j^T v_3 = r_3j^T P v_3, (3.32)-(3.34)
    go through for P v_3 and give
    ``||P v_3|| <= sqrt((d_13^2 ||v_1||^2 + d_23^2 ||v_2||^2) / lambda_plane)``.
    The component of v_3 normal to the plane is not constrained at all. In 2D
    P = I and this is (3.31).
    """
    _, _, numerator, lam_plane = _triangle(r31, r32, v1, v2)
    return float(np.sqrt(numerator / lam_plane))


def in_plane_component(r31, r32, v) -> np.ndarray:
    """P v: the orthogonal projection of ``v`` onto span(r_31, r_32)."""
    m = np.stack([_vec(r31, "r31"), _vec(r32, "r32")], axis=1)
    w = _vec(v, "v", m.shape[0])
    coef, *_ = np.linalg.lstsq(m, w, rcond=None)
    return m @ coef


def rigid_bound_ratio_sup(p1, p2, p3) -> float:
    """sup of ||v_3|| / bound (3.31) over all rigid motions of a 2D triangle.

    A rigid motion is ``v_k = v_T + omega J p_k`` (J the rotation by 90 deg),
    linear in ``q = (v_T, omega)``, so the squared ratio is a generalised
    Rayleigh quotient ``q^T A q / q^T B q`` whose sup is the largest
    generalised eigenvalue. Equal to 1 for an isosceles triangle with apex A3
    and apex angle below 90 deg (rotation about the antipode of A3 on the
    circumcircle); below 1 for a generic triangle.
    """
    from scipy.linalg import eigh

    pts = [_vec(p, f"p{k}", 2) for k, p in enumerate((p1, p2, p3), start=1)]
    r31, r32 = pts[2] - pts[0], pts[2] - pts[1]
    _triangle(r31, r32, np.zeros(2), np.zeros(2))  # rejects collinear triangles
    lam_min = float(np.linalg.eigvalsh(np.outer(r31, r31) + np.outer(r32, r32))[0])
    m = [np.column_stack([np.eye(2), np.array([-p[1], p[0]])]) for p in pts]
    a = lam_min * m[2].T @ m[2]
    b = (r31 @ r31) * m[0].T @ m[0] + (r32 @ r32) * m[1].T @ m[1]
    return float(np.sqrt(max(eigh(a, b, eigvals_only=True)[-1], 0.0)))


@dataclass(frozen=True)
class ClaimCheck:
    """A claim of Lemma 3.6.2 checked on a run: what it says, what was measured, whether it held."""

    claim: str
    statement: str
    measured: str
    value: float
    holds: bool


def _norms(ds, name: str) -> np.ndarray:
    return np.linalg.norm(np.asarray(ds[name].values, dtype=float), axis=-1)


def _stays_after_entry(r: np.ndarray, radius: float) -> bool:
    inside = r <= radius * (1 + 1e-9)
    if not inside.any():
        return False
    return bool(inside[int(np.argmax(inside)) :].all())


def check_lemma_3_6_2(
    ds, vbar_1: float, eps_f: float, *, rel_tol: float = 0.05
) -> list[ClaimCheck]:
    """Claims (i)-(iii) (3.40) of Lemma 3.6.2 on a run of the speed-profile laws (3.37)-(3.39).

    ``ds`` is the dataset of a run of
    :class:`formationkit.control.speed_profile.SpeedProfileLaw` (variables
    ``delta_1f``, ``delta_12``, ``s_1``, ``s_2``). Each claim is checked as
    stated (limits judged at the last record: "-> 0" as ``<= 0.1 eps_f``, "-> vbar_1"
    as within ``rel_tol``) and in the weaker sense the switching function
    allows (the eps_f band ``<= 2 eps_f``; speeds ~ vbar_1 at the end of the
    cruise: the last record with ``||delta_1f|| >= 2 eps_f``, where the leader is
    not yet slowed by gamma, and ``||delta_12|| <= 2 eps_f``).
    """
    n1f, n12 = _norms(ds, "delta_1f"), _norms(ds, "delta_12")
    s1, s2 = np.asarray(ds["s_1"].values), np.asarray(ds["s_2"].values)
    zero, band = 0.1 * eps_f, 2.0 * eps_f
    cruise = (n1f >= band) & (n12 <= band)
    after = n12[int(np.argmax(n12 <= band)) :].max() if (n12 <= band).any() else float("nan")
    out = [
        ClaimCheck(
            "(i)",
            "delta_1f = 0 is globally asymptotically stable: ||delta_1f|| -> 0",
            f"final ||delta_1f|| = {n1f[-1]:.6g} (eps_f = {eps_f:g})",
            float(n1f[-1]),
            bool(n1f[-1] <= zero),
        ),
        ClaimCheck(
            "(i) band",
            "the leader enters the band ||delta_1f|| <= 2 eps_f of p_1f and stays",
            f"final ||delta_1f|| = {n1f[-1]:.6g}, "
            f"stays after entry: {_stays_after_entry(n1f, band)}",
            float(n1f[-1]),
            bool(_stays_after_entry(n1f, band)),
        ),
        ClaimCheck(
            "(ii)",
            "delta_12 = 0 is globally asymptotically stable: ||delta_12|| -> 0",
            f"final ||delta_12|| = {n12[-1]:.6g} (eps_f = {eps_f:g})",
            float(n12[-1]),
            bool(n12[-1] <= zero),
        ),
        ClaimCheck(
            "(ii) band",
            "the follower enters the band ||delta_12|| <= 2 eps_f and stays",
            f"final ||delta_12|| = {n12[-1]:.6g}, max after entry {after:.6g}",
            float(n12[-1]),
            bool(_stays_after_entry(n12, band)),
        ),
        ClaimCheck(
            "(iii)",
            "lim s_1 = lim s_2 = vbar_1 (3.40)",
            f"final s_1 = {s1[-1]:.6g}, s_2 = {s2[-1]:.6g}, vbar_1 = {vbar_1:g}",
            float(max(abs(s1[-1] - vbar_1), abs(s2[-1] - vbar_1)) / vbar_1),
            bool(
                abs(s1[-1] - vbar_1) <= rel_tol * vbar_1
                and abs(s2[-1] - vbar_1) <= rel_tol * vbar_1
            ),
        ),
    ]
    if cruise.any():
        k = int(np.flatnonzero(cruise)[-1])
        dev = float(max(abs(s1[k] - vbar_1), abs(s2[k] - vbar_1)) / vbar_1)
        measured = (
            f"at the end of the cruise (t = {float(ds['time'].values[k]):.4g}): s_1 = {s1[k]:.6g}, "
            f"s_2 = {s2[k]:.6g}, ||delta_12|| = {n12[k]:.6g}"
        )
    else:
        dev, measured = (
            float("inf"),
            "no record with the leader cruising and the follower caught up",
        )
    out.append(
        ClaimCheck(
            "(iii) cruise",
            "s_1, s_2 -> vbar_1 while the leader cruises",
            measured,
            dev,
            bool(dev <= rel_tol),
        )
    )
    return out


def appendix_b_derivatives(ds, vbar_1: float, eps_f: float) -> dict[str, np.ndarray]:
    """V_1 (B.1), V_2 (B.6) and their derivatives along a run: numerical, and by the thesis.

    The Lyapunov functions of the proof of Lemma 3.6.2 (Appendix B) for the
    laws (3.37)-(3.39). (B.2) writes V_1' = delta^T delta' for
    V_1 = (1/2)(delta^T delta)^2, whose derivative is 2 (delta^T delta)
    delta^T delta'; (B.3)-(B.4) also drop the gamma of (3.37). The sign, and
    so V_1' <= 0, survives; but with gamma, V_1' = 0 on the whole ball
    ||delta_1f|| <= eps_f, so LaSalle gives convergence to that ball, not to 0.

    Returns time series (keys): ``V1``, ``V1_dot`` (finite difference of V1),
    ``V1_dot_B2`` (delta^T delta', as (B.2) writes it), ``V1_dot_chain``
    (2 (delta^T delta) delta^T delta', the chain rule), ``V1_dot_B4``
    (-vbar_1 f_12 ||delta_1f||, (B.4)), ``V1_dot_B4_fixed`` (-2 vbar_1 f_12
    gamma ||delta_1f||^3, (B.4) with the chain rule and the gamma it drops);
    ``V2``, ``V2_dot``, ``V2_dot_B7`` ((delta^T delta) delta^T delta', (B.7)).
    delta' is taken from the recorded commands (delta_1f' = v_1, delta_12' = v_1 - v_2).
    """
    t = np.asarray(ds["time"].values, dtype=float)
    u = np.asarray(ds["control"].values, dtype=float)
    leader = int(ds["tracking_error"]["tracked_agent"].values[0]) - 1
    first = 1 - leader
    d1, d12 = np.asarray(ds["delta_1f"].values), np.asarray(ds["delta_12"].values)
    d1dot, d12dot = u[:, leader], u[:, leader] - u[:, first]
    q1, q12 = np.sum(d1 * d1, axis=1), np.sum(d12 * d12, axis=1)
    p1, p12 = np.sum(d1 * d1dot, axis=1), np.sum(d12 * d12dot, axis=1)
    r1, f = np.sqrt(q1), np.asarray(ds["f_12"].values)
    gamma = np.clip((r1 - eps_f) / eps_f, 0.0, 1.0)
    v1, v2 = 0.5 * q1**2, 0.25 * q12**2
    return {
        "time": t,
        "V1": v1,
        "V1_dot": np.gradient(v1, t),
        "V1_dot_B2": p1,
        "V1_dot_chain": 2.0 * q1 * p1,
        "V1_dot_B4": -vbar_1 * f * r1,
        "V1_dot_B4_fixed": -2.0 * vbar_1 * f * gamma * r1**3,
        "V2": v2,
        "V2_dot": np.gradient(v2, t),
        "V2_dot_B7": q12 * p12,
    }
