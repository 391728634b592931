"""The small symmetric eigen-decompositions and inverses of formationkit.linalg against NumPy.

The estimators call them on 2 x 2 (planar) and 3 x 3 blocks in every step; the 2 x 2 closed
form is checked here against LAPACK's ``eigh`` and differentiated at and near a multiple of I.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

import formationkit  # noqa: F401  (float64)
from formationkit.linalg import small_inverse, symmetric_eigh, symmetric_eigvalsh

finite = st.one_of(st.just(0.0), st.floats(1e-100, 1e6), st.floats(-1e6, -1e-100))
"""Entries whose squares stay normal numbers: ``r`` is ``sqrt(x^2 + y^2)`` (:func:`_hypot`)."""


def _symmetric(a):
    return 0.5 * (a + np.swapaxes(a, -1, -2))


@settings(max_examples=300, deadline=None)
@given(arrays(np.float64, (2, 2), elements=finite))
def test_the_2x2_decomposition_is_lapacks(a):
    P = _symmetric(a)
    lam, V = (np.asarray(v) for v in symmetric_eigh(jnp.asarray(P)))
    scale = max(np.max(np.abs(P)), 1e-300)
    np.testing.assert_allclose(lam, np.linalg.eigvalsh(P), rtol=0, atol=1e-15 * scale)
    np.testing.assert_allclose(V.T @ V, np.eye(2), atol=1e-15)
    np.testing.assert_allclose(P @ V, V * lam, rtol=0, atol=1e-15 * scale)
    np.testing.assert_allclose(np.asarray(symmetric_eigvalsh(jnp.asarray(P))), lam, atol=0)


@pytest.mark.parametrize("c", [2.0, -3.0, 0.0])
def test_a_multiple_of_the_identity_keeps_the_axes_and_finite_derivatives(c):
    P = c * jnp.eye(2)
    lam, V = symmetric_eigh(P)
    np.testing.assert_array_equal(np.asarray(lam), [c, c])
    np.testing.assert_array_equal(np.asarray(V), [[0.0, 1.0], [1.0, 0.0]])
    weights = jnp.arange(4.0).reshape(2, 2)
    grad = jax.grad(lambda P: jnp.sum(symmetric_eigh(P)[1] * weights))(P)
    assert np.all(np.isfinite(np.asarray(grad)))


@pytest.mark.parametrize("b", [1e-3, -0.4, 2.0])
def test_the_eigenvector_derivative_is_central_differences(b):
    P0 = jnp.array([[1.3, b], [b, -0.2]])
    direction = jnp.array([[0.3, -0.7], [-0.7, 0.5]])
    weights = jnp.array([[0.2, -1.1], [0.7, 0.4]])

    def f(s):
        lam, V = symmetric_eigh(P0 + s * direction)
        return jnp.sum(V * weights) + jnp.sum(lam * jnp.array([0.3, -0.6]))

    h = 1e-6
    central = (f(h) - f(-h)) / (2 * h)
    np.testing.assert_allclose(float(jax.grad(f)(0.0)), float(central), rtol=1e-7)
    np.testing.assert_allclose(float(jax.jvp(f, (0.0,), (1.0,))[1]), float(central), rtol=1e-7)


def test_a_3x3_goes_to_lapack():
    rng = np.random.default_rng(3)
    P = _symmetric(rng.normal(size=(50, 3, 3)))
    lam, V = (np.asarray(v) for v in symmetric_eigh(jnp.asarray(P)))
    np.testing.assert_allclose(lam, np.linalg.eigvalsh(P), atol=1e-13)
    np.testing.assert_allclose(np.einsum("vab,vbk->vak", P, V), V * lam[:, None, :], atol=1e-13)


@pytest.mark.parametrize("n", [2, 3, 4])
def test_the_small_inverse_is_numpys(n):
    rng = np.random.default_rng(n)
    Q = rng.normal(size=(100, n, n)) + 3 * np.eye(n)
    np.testing.assert_allclose(np.asarray(small_inverse(jnp.asarray(Q))), np.linalg.inv(Q),
                               rtol=1e-12, atol=1e-13)  # fmt: skip
