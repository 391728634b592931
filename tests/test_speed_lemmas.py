"""Lemma 3.6.1 (3.28)-(3.34), Lemma 3.6.2 and Appendix B, checked on rigid motions and runs."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st
from scipy.optimize import brentq

import formationkit  # noqa: F401  (float64)
from formationkit.analysis.speed import (
    appendix_b_derivatives,
    check_lemma_3_6_2,
    in_plane_component,
    in_plane_speed_bound_v3,
    rigid_bound_ratio_sup,
    speed_bound_v3,
)
from formationkit.control import speed_profile as S
from formationkit.control.problems import FormationProblem
from formationkit.control.setup import FormationSpec, InitialState, LeaderMotion
from formationkit.errors import FormationError
from formationkit.references import Reference
from formationkit.scenarios.build import compose
from formationkit.sim import simulate

J = np.array([[0.0, -1.0], [1.0, 0.0]])
coord = st.floats(-10, 10, allow_nan=False)
point2 = st.tuples(coord, coord).map(np.array)


def area(p1, p2, p3) -> float:
    a, b = p2 - p1, p3 - p1
    return 0.5 * abs(a[0] * b[1] - a[1] * b[0])


# --- Lemma 3.6.1 -------------------------------------------------------------------------


@settings(max_examples=300, deadline=None)
@given(p1=point2, p2=point2, p3=point2, vt=point2, omega=st.floats(-5, 5))
def test_bound_holds_for_rigid_motions_in_2d(p1, p2, p3, vt, omega):
    scale = max(np.linalg.norm(p2 - p1), np.linalg.norm(p3 - p1), np.linalg.norm(p3 - p2))
    assume(scale > 1e-3 and area(p1, p2, p3) > 1e-3 * scale**2)
    v1, v2, v3 = (vt + omega * J @ p for p in (p1, p2, p3))  # v_k = v_T + omega x p_k
    r31, r32 = p3 - p1, p3 - p2
    np.testing.assert_allclose(
        [r31 @ v3, r32 @ v3], [r31 @ v1, r32 @ v2], atol=1e-9 * (1 + scale**2)
    )  # (3.30)
    bound = speed_bound_v3(r31, r32, v1, v2)
    assert np.linalg.norm(v3) <= bound * (1 + 1e-9) + 1e-12
    assert bound == pytest.approx(in_plane_speed_bound_v3(r31, r32, v1, v2), rel=1e-9)


def circumcentre(a, b, c):
    m = 2 * np.array([b - a, c - a])
    return np.linalg.solve(m, np.array([b @ b - a @ a, c @ c - a @ a]))


@pytest.mark.parametrize("height", [1.5, 2.5, 10.0])
def test_equality_for_an_acute_isosceles_triangle(height):
    # apex A3 above the base A1 A2 (apex angle < 90 deg for height > 1); rotating about the
    # antipode C of A3 on the circumcircle makes v1 || r31, v2 || r32 (Thales) and v3 tangent at
    # A3, which is the eigenvector of lambda_min(R): both inequalities of the proof are tight
    p1, p2, p3 = np.array([-1.0, 0.0]), np.array([1.0, 0.0]), np.array([0.0, height])
    c = 2 * circumcentre(p1, p2, p3) - p3
    v1, v2, v3 = (0.7 * J @ (p - c) for p in (p1, p2, p3))
    ratio = np.linalg.norm(v3) / speed_bound_v3(p3 - p1, p3 - p2, v1, v2)
    assert ratio == pytest.approx(1.0, abs=1e-9)
    assert rigid_bound_ratio_sup(p1, p2, p3) == pytest.approx(1.0, abs=1e-9)


def test_sup_of_the_ratio_is_below_one_otherwise():
    # obtuse apex (height 0.5, 127 deg): sup = 0.5 exactly; scalene triangles: < 1
    assert rigid_bound_ratio_sup([-1, 0], [1, 0], [0, 0.5]) == pytest.approx(0.5, abs=1e-9)
    rng = np.random.default_rng(5)
    sups = [rigid_bound_ratio_sup(*rng.normal(size=(3, 2))) for _ in range(200)]
    assert max(sups) <= 1 + 1e-9 and min(sups) < 0.5
    # the sup is a sup: random rigid motions of one triangle approach it from below
    p = rng.normal(size=(3, 2))
    sup = rigid_bound_ratio_sup(*p)
    q = rng.normal(size=(20000, 3))
    v = [q[:, :2] + q[:, 2:] * (J @ pk)[None, :] for pk in p]
    ratios = [
        np.linalg.norm(v[2][k]) / speed_bound_v3(p[2] - p[0], p[2] - p[1], v[0][k], v[1][k])
        for k in range(0, 20000, 10)
    ]
    assert max(ratios) <= sup * (1 + 1e-9) and max(ratios) > 0.95 * sup


def test_collinear_triangles_are_refused():
    with pytest.raises(FormationError, match=r"^r31, r32: the triangle is degenerate"):
        speed_bound_v3([1.0, 1.0], [2.0, 2.0], [1, 0], [0, 1])
    with pytest.raises(FormationError, match=r"^r31, r32: the triangle is degenerate"):
        in_plane_speed_bound_v3([1.0, 0, 0], [-3.0, 0, 0], [1, 0, 0], [0, 1, 0])
    with pytest.raises(FormationError, match=r"^v2: expected shape \(2,\)"):
        speed_bound_v3([1.0, 0], [0, 1.0], [1, 0], [0, 1, 0])


def test_in_3d_the_thesis_bound_is_vacuous():
    rng = np.random.default_rng(2)
    p1, p2, p3 = rng.normal(size=(3, 3))
    r31, r32 = p3 - p1, p3 - p2
    lam = np.linalg.eigvalsh(np.outer(r31, r31) + np.outer(r32, r32))
    assert abs(lam[0]) < 1e-12 * lam[-1]  # rank 2: det R = 0 for every triangle in R^3
    # rotation about the axis through A1 and A2: v1 = v2 = 0 but v3 != 0, normal to the plane
    omega = (p2 - p1) / np.linalg.norm(p2 - p1)
    v1, v2, v3 = (np.cross(omega, p - p1) for p in (p1, p2, p3))
    np.testing.assert_allclose([v1, v2], 0.0, atol=1e-15)
    assert np.linalg.norm(v3) > 0.1
    assert speed_bound_v3(r31, r32, v1, v2) == float("inf")
    # what the constraints do bound is the in-plane part, here 0 <= 0
    np.testing.assert_allclose(in_plane_component(r31, r32, v3), 0.0, atol=1e-12)
    assert in_plane_speed_bound_v3(r31, r32, v1, v2) < 1e-14  # v1, v2 = 0 up to rounding


@settings(max_examples=200, deadline=None)
@given(
    pts=st.lists(st.tuples(coord, coord, coord).map(np.array), min_size=3, max_size=3),
    vt=st.tuples(coord, coord, coord).map(np.array),
    omega=st.tuples(coord, coord, coord).map(np.array),
)
def test_in_plane_bound_holds_for_rigid_motions_in_3d(pts, vt, omega):
    p1, p2, p3 = pts
    r31, r32 = p3 - p1, p3 - p2
    scale = max(np.linalg.norm(r31), np.linalg.norm(r32), 1e-300)
    assume(np.linalg.norm(np.cross(r31, r32)) > 1e-3 * scale**2)
    v1, v2, v3 = (vt + np.cross(omega, p) for p in (p1, p2, p3))
    pv3 = in_plane_component(r31, r32, v3)
    assert np.linalg.norm(pv3) <= in_plane_speed_bound_v3(r31, r32, v1, v2) * (1 + 1e-9) + 1e-9


# --- Lemma 3.6.2 and Appendix B --------------------------------------------------------------

VBAR, ALPHA, SIGMA, EPS = 1.0, 0.1, 1.0, 0.05
SHAPE = np.array([[0.0, 0.0], [-1.0, 0.0]])


@pytest.fixture(scope="module")
def runs():
    spec = FormationSpec(((2, 1),), SHAPE)
    motion = LeaderMotion(Reference.from_strings(["0", "0"]), final_point=np.array([30.0, 0.0]))
    params = S.SpeedProfileLaw.Params(vbar_1=VBAR, alpha_2=ALPHA, sigma=SIGMA, eps_f=EPS)
    out = {}
    for name, p0 in (("far", np.array([[0.0, 0.0], [-3.0, -2.0]])), ("shape", SHAPE)):
        problem = FormationProblem(spec, motion, InitialState(p0))
        loop, s0 = compose(S.SpeedProfileLaw, problem, params)
        out[name] = simulate(loop, s0, 45.0, 0.005, save_dt=0.02).to_dataset()
    return out


def cruise_lag() -> float:
    """||delta_12|| where the follower keeps pace with the cruising leader: s_2 = s_1."""
    f = lambda r: np.exp(-(r**2) / (2 * SIGMA**2))  # noqa: E731
    return brentq(
        lambda r: (VBAR + (1 - f(r)) * ALPHA) * (r - EPS) / EPS - VBAR * f(r), EPS, 2 * EPS
    )


@pytest.mark.parametrize("start", ["far", "shape"])
def test_lemma_3_6_2_claims(runs, start):
    checks = {c.claim: c for c in check_lemma_3_6_2(runs[start], VBAR, EPS)}
    # (i), (ii) hold only in the band sense: gamma stops both agents at eps_f, not at 0
    assert not checks["(i)"].holds and checks["(i) band"].holds
    assert checks["(i)"].value == pytest.approx(EPS, rel=1e-6)
    assert not checks["(ii)"].holds and checks["(ii) band"].holds
    assert checks["(ii)"].value == pytest.approx(EPS, rel=1e-6)
    # (iii) fails: both speeds end at 0, not vbar_1 (the leader must stop at p1f, (i))
    assert not checks["(iii)"].holds and checks["(iii)"].value == pytest.approx(1.0, abs=1e-9)
    # until the leader slows down both speeds are vbar_1 f_12(r*) = 0.99504 vbar_1
    assert checks["(iii) cruise"].holds
    assert checks["(iii) cruise"].value == pytest.approx(
        1 - np.exp(-(cruise_lag() ** 2) / 2), rel=1e-4
    )


def test_follower_settles_at_the_cruise_lag_not_at_zero(runs):
    for ds in runs.values():
        n12 = np.linalg.norm(ds["delta_12"].values, axis=1)
        t = ds["time"].values
        during = (t > 20) & (np.linalg.norm(ds["delta_1f"].values, axis=1) > 2 * EPS)
        np.testing.assert_allclose(n12[during], cruise_lag(), rtol=1e-6)  # 0.0997 < 2 eps_f
        np.testing.assert_allclose(ds["s_1"].values[during], ds["s_2"].values[during], rtol=1e-6)
    # started in the shape (delta_12 = 0) the follower is pulled out of it: 0 is no equilibrium
    # while the leader moves, and V_2 of (B.6) grows from 0, against (B.10) V_2' <= 0
    b = appendix_b_derivatives(runs["shape"], VBAR, EPS)
    assert (
        b["V2"][0] == 0.0
        and b["V2_dot_B7"].max() > 1e-6
        and b["V2"].max() > 0.9 * cruise_lag() ** 4 / 4
    )


def test_appendix_b_v1_derivative(runs):
    b = appendix_b_derivatives(runs["far"], VBAR, EPS)
    r = np.sqrt(np.sqrt(2 * b["V1"]))
    smooth = r > 1.0
    smooth[[0, -1]] = False  # np.gradient is one-sided (first order) at the ends
    # the chain rule 2 (delta^T delta) delta^T delta' and (B.4) with it and with gamma match the run
    np.testing.assert_allclose(b["V1_dot"][smooth], b["V1_dot_chain"][smooth], rtol=1e-3)
    np.testing.assert_allclose(b["V1_dot_chain"], b["V1_dot_B4_fixed"], rtol=1e-9, atol=1e-12)
    # (B.2) as printed is the derivative of (1/2) ||delta||^2, off by the factor 2 ||delta||^2
    ratio = b["V1_dot"][smooth] / b["V1_dot_B2"][smooth]
    np.testing.assert_allclose(ratio, 2 * r[smooth] ** 2, rtol=1e-3)
    assert ratio.min() > 2.0
    # (B.7) for V_2 = (1/4) ||delta_12||^4 is right
    big = np.sqrt(np.sqrt(4 * b["V2"])) > 0.5
    big[[0, -1]] = False
    np.testing.assert_allclose(b["V2_dot"][big], b["V2_dot_B7"][big], rtol=1e-3)
