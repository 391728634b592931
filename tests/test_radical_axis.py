"""Station keeping with known stations, thesis 5.2: Lemma 5.2.1, Corollary 5.2.1, (5.6), (5.9).

Expected values come from the geometry itself: the target a layout is built around, the
thesis's printed distances, and jax.grad of the costs as written in (5.1) and (5.2).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

import formationkit  # noqa: F401  (float64)
from formationkit.control import radical_axis as ra
from formationkit.errors import FormationError

coordinate = st.floats(-20, 20, allow_nan=False, allow_subnormal=False)


@st.composite
def layouts(draw):
    dim = draw(st.sampled_from([2, 3]))
    n = draw(st.integers(dim + 1, dim + 3))
    stations = np.array(draw(st.lists(st.lists(coordinate, min_size=dim, max_size=dim),
                                      min_size=n, max_size=n)))  # fmt: skip
    assume(ra.layout_quality(stations) > 0.05)
    assume(
        np.min([np.linalg.norm(a - b) for i, a in enumerate(stations) for b in stations[:i]]) > 0.5
    )
    target = np.array(
        draw(st.lists(st.floats(-60, 60, allow_nan=False), min_size=dim, max_size=dim))
    )
    return stations, target


@settings(max_examples=60, deadline=None)
@given(layouts())
def test_target_is_A_inverse_b_for_every_pairing(layout):
    """Lemma 5.2.1 / Corollary 5.2.1: p_A* = A^-1 b, whichever station is the reference."""
    stations, target = layout
    d = ra.distances_to(target, stations)
    found = [ra.target_point(stations, d, "reference", ref) for ref in range(len(stations))]
    found.append(ra.target_point(stations, d, "chain"))
    for point in found:
        np.testing.assert_allclose(point, target, rtol=0, atol=1e-9)
    # the target lies on every radical axis (plane), (5.5), and is the zero of the cost (5.2)
    e, xi = ra.radical_pairs(stations, d)
    np.testing.assert_allclose(
        np.sum((target - np.asarray(xi)) * np.asarray(e), axis=1), 0, atol=1e-8
    )
    assert (
        float(ra.radical_cost(jnp.asarray(target), stations, d))
        < 1e-14 * (1 + np.abs(target).max()) ** 4
    )


# Compiled once a shape (two dimensions, three station counts) instead of dispatched op by op
# on every example, which was most of the time of the test below.
radical_law = jax.jit(ra.radical_gradient_law)
radical_gradient = jax.jit(jax.grad(ra.radical_cost))
radical_hessian = jax.jit(jax.hessian(ra.radical_cost))
nonconvex_law = jax.jit(ra.nonconvex_gradient_law)
nonconvex_gradient = jax.jit(jax.grad(ra.nonconvex_cost))


@settings(max_examples=30, deadline=None)
@given(layouts(), st.lists(st.floats(-50, 50, allow_nan=False), min_size=3, max_size=3))
def test_gradient_laws_are_minus_the_gradients_of_their_costs(layout, where):
    stations, target = layout
    d = ra.distances_to(target, stations)
    p = jnp.asarray(where[: stations.shape[1]])
    np.testing.assert_allclose(
        radical_law(p, stations, d),
        -radical_gradient(p, stations, d),
        rtol=1e-10,
        atol=1e-8,
    )  # (5.6) from (5.2)
    weights = np.linspace(0.5, 2.0, len(stations))
    np.testing.assert_allclose(
        nonconvex_law(p, stations, d, weights),
        -nonconvex_gradient(p, stations, d, weights),
        rtol=1e-10,
        atol=1e-6,
    )  # (5.9) from (5.1)
    # (5.2) is a convex quadratic: its Hessian is A = E E^T of (5.7), positive definite
    a, b = ra.radical_matrices(stations, d)
    np.testing.assert_allclose(radical_hessian(p, stations, d), a, rtol=1e-10, atol=1e-9)
    assert np.linalg.eigvalsh(np.asarray(a)).min() > 0
    # so (5.6) converges to p_A* from every start: p(t) - p_A* = expm(-A t)(p(0) - p_A*)
    np.testing.assert_allclose(-np.asarray(a) @ target + np.asarray(b), 0, atol=1e-8)


def test_the_thesis_case_1_distances():
    """Section 5.5, Case 1: stations [2,0], [10,0], [6,6], target [8,2]."""
    stations = np.array([[2.0, 0.0], [10.0, 0.0], [6.0, 6.0]])
    d = ra.distances_to([8.0, 2.0], stations)
    np.testing.assert_allclose(d, [6.3246, 2.8284, 4.4721], atol=5e-5)  # as printed
    np.testing.assert_allclose(ra.target_point(stations, d), [8.0, 2.0], atol=1e-12)


@pytest.mark.parametrize(
    ("stations", "distances", "match"),
    [
        ([[0, 0], [1, 1], [2, 2]], [1, 1, 1], r"stations: stations 1, 2, 3 are collinear"),
        ([[0, 0, 0], [1, 0, 0], [0, 1, 0], [1, 1, 0]], [1, 1, 1, 1],
         r"stations 1, 2, 3, 4 are coplanar"),
        ([[0, 0], [1, 0], [1, 0], [0, 1]], [1, 1, 1, 1], r"stations 2 and 3 are at one point"),
        ([[0, 0], [1, 0]], [1, 1], r"need more than 2 stations in 2D"),
        ([[0, 0], [1, 0], [0, 1]], [1, 1], r"distances: need one distance per station \(3\)"),
        ([[0, 0], [1, 0], [0, 1]], [1, -1, 1], r"distances\[1\]: must be a finite distance >= 0"),
        ([[0, 0], [4, 0], [0, 4]], [1, 1, 1],
         r"no point is at these distances from stations .*triangle inequality fails for "
         r"stations 1 and 2"),
        ([[0, 0], [1, 0], [0, np.nan]], [1, 1, 1], r"every coordinate must be finite"),
    ],
)  # fmt: skip
def test_bad_layouts_and_distances_are_refused_naming_them(stations, distances, match):
    with pytest.raises(FormationError, match=match) as info:
        ra.target_point(stations, distances)
    assert "\n" not in str(info.value)


def test_pairing_is_checked():
    with pytest.raises(FormationError, match="pairing: must be one of"):
        ra.target_point([[0, 0], [1, 0], [0, 1]], [1, 1, 1], pairing="star")
