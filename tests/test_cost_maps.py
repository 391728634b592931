"""Where the known-station gradient laws end (section 5.2): (5.6) everywhere at p_A*, (5.9) not.

A coarse grid of starts around the thesis's stations; the critical points the non-convex
flow ends at are classified by the Hessian of (5.1) (jax.hessian), checked here against a
finite-difference Hessian, and the time-rescaled flow's ends against scipy's root finder.
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy.optimize import root

from formationkit.analysis.cost_maps import critical_points, end_map, grid, hessian_eigenvalues
from formationkit.analysis.experiments_ch5 import INSIDE, OUTSIDE, STATIONS, WEIGHTS
from formationkit.control.radical_axis import distances_to

STARTS = grid([-20.0, -20.0], [30.0, 30.0], 9)


@pytest.mark.parametrize("target", [INSIDE, OUTSIDE])
def test_the_convex_law_ends_at_the_target_from_every_start(target):
    m = end_map("convex", STATIONS, target, STARTS)
    assert m.reached().all()
    assert m.miss.max() < 1e-9


@pytest.mark.parametrize("target", [INSIDE, OUTSIDE])
def test_equal_weights_reach_the_target_here(target):
    """A finding: for the thesis's stations and equal weights, (5.9) has no false minimum."""
    m = end_map("nonconvex", STATIONS, target, STARTS)
    assert m.reached().all()


def test_unequal_weights_give_a_false_minimum_outside_only():
    inside = end_map("nonconvex", STATIONS, INSIDE, STARTS, weights=WEIGHTS)
    assert inside.reached().all()
    outside = end_map("nonconvex", STATIONS, OUTSIDE, STARTS, weights=WEIGHTS)
    assert 0 < (~outside.reached()).sum() < len(STARTS)
    points = critical_points(outside.ends, outside.miss)
    assert len(points) == 1
    p = points[0]
    np.testing.assert_allclose(p, [12.716, 1.867], atol=2e-3)
    assert outside.speed[~outside.reached()].max() < 1e-6  # at rest: a critical point
    # the same point as the root of the gradient (5.9), by scipy
    s = np.asarray(STATIONS)
    d2 = distances_to(OUTSIDE, s) ** 2
    w = np.asarray(WEIGHTS)

    def gradient(q):
        return (w * (((q - s) ** 2).sum(1) - d2)) @ (q - s)

    found = root(gradient, p + 0.3, tol=1e-13)
    assert found.success
    np.testing.assert_allclose(found.x, p, atol=1e-6)
    # a minimum: the Hessian of (5.1) is positive definite, and agrees with finite differences
    eig = hessian_eigenvalues(p, STATIONS, OUTSIDE, WEIGHTS)
    assert eig.min() > 0
    h = 1e-5
    fd = np.stack(
        [(gradient(p + h * e) - gradient(p - h * e)) / (2 * h) for e in np.eye(2)], axis=1
    )
    np.testing.assert_allclose(np.linalg.eigvalsh(0.5 * (fd + fd.T)), eig, rtol=1e-6)
