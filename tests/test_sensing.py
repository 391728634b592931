"""Sensor: what each agent measures along its sensing edges, and the noise on it."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

import formationkit  # noqa: F401  (float64)
from formationkit.errors import FormationError
from formationkit.sensing import Sensor

finite = st.floats(-1e3, 1e3, allow_nan=False, allow_subnormal=False)  # XLA flushes subnormals
ALL = dict(
    own_position=True,
    own_velocity=True,
    relative_position=True,
    distance=True,
    neighbour_velocity=True,
)


@st.composite
def sensing_setups(draw):
    # few distinct shapes (E = 6 edges of 5 agents, or both edges of 2), so eager dispatch caches
    n = draw(st.sampled_from([2, 5]))
    dim = draw(st.integers(1, 3))
    pairs = [(i, j) for i in range(1, n + 1) for j in range(1, n + 1) if i != j]
    size = min(6, len(pairs))
    edges = draw(st.lists(st.sampled_from(pairs), min_size=size, max_size=size, unique=True))
    p = draw(arrays(np.float64, (n, dim), elements=finite))
    v = draw(arrays(np.float64, (n, dim), elements=finite))
    return n, edges, p, v


@settings(max_examples=25, deadline=None)
@given(sensing_setups())
def test_measurements_follow_thesis_convention(setup):
    n, edges, p, v = setup
    sensor = Sensor(n, edges, **ALL)
    y = sensor.measure(
        0.0, {"position": jnp.asarray(p), "velocity": jnp.asarray(v)}, jax.random.PRNGKey(0)
    )
    assert y.relative_position.shape == (len(edges), p.shape[1])
    for e, (i, j) in enumerate(edges):
        r = p[i - 1] - p[j - 1]  # r_ij = p_i - p_j
        np.testing.assert_allclose(y.relative_position[e], r, rtol=0, atol=1e-12)
        np.testing.assert_allclose(y.distance[e], np.sqrt(np.sum(r**2)), rtol=1e-14, atol=1e-12)
        np.testing.assert_array_equal(y.neighbour_velocity[e], v[j - 1])
    np.testing.assert_array_equal(y.own_position, p)
    np.testing.assert_array_equal(y.own_velocity, v)
    assert list(sensor.source) == [i - 1 for i, _ in edges]
    assert list(sensor.target) == [j - 1 for _, j in edges]
    for a in range(1, n + 1):
        assert sensor.neighbours(a) == tuple(j for i, j in edges if i == a)
    i, j = edges[-1]
    assert sensor.edge_index(i, j) == len(edges) - 1


def test_disabled_measurements_are_none():
    sensor = Sensor(3, [(1, 2)], own_position=False, distance=False)
    y = sensor.measure(0.0, {"position": jnp.ones((3, 2))}, jax.random.PRNGKey(0))
    assert y.own_position is None and y.distance is None and y.own_velocity is None
    assert y.neighbour_velocity is None
    np.testing.assert_array_equal(y.relative_position, np.zeros((1, 2)))
    assert not sensor.noisy


def test_edge_index_of_missing_edge():
    with pytest.raises(FormationError, match="agent 2 does not sense agent 1"):
        Sensor(3, [(1, 2)]).edge_index(2, 1)


def test_velocity_measurement_needs_velocity_state():
    sensor = Sensor(2, [(1, 2)], neighbour_velocity=True)
    with pytest.raises(FormationError, match="neighbour_velocity"):
        sensor.measure(0.0, {"position": jnp.zeros((2, 2))}, jax.random.PRNGKey(0))


NOISE = {
    "own_position": 0.3,
    "own_velocity": 0.05,
    "relative_position": 0.1,
    "distance": 0.02,
    "neighbour_velocity": 0.2,
}


def test_noise_std_mean_independence_and_keys():
    n, samples = 4, 20000
    edges = [(1, 2), (2, 3), (3, 4), (4, 1), (2, 1)]
    sensor = Sensor(n, edges, **ALL, noise=NOISE)
    clean_sensor = Sensor(n, edges, **ALL)
    rng = np.random.default_rng(0)
    x = {
        "position": jnp.asarray(rng.normal(size=(n, 2)) * 5),
        "velocity": jnp.asarray(rng.normal(size=(n, 2))),
    }
    truth = clean_sensor.measure(0.0, x, jax.random.PRNGKey(0))
    keys = jax.vmap(jax.random.PRNGKey)(jnp.arange(samples))
    ys = jax.jit(jax.vmap(lambda k: sensor.measure(0.0, x, k)))(keys)
    errors = {}
    for name, std in NOISE.items():
        err = np.asarray(getattr(ys, name)) - np.asarray(getattr(truth, name))[None]
        errors[name] = err.reshape(samples, -1)
        measured = err.std()
        print(name, "std set", std, "measured", measured)
        assert abs(measured - std) < 0.02 * std, (name, measured)
        assert abs(err.mean()) < 4 * std / np.sqrt(err.size)
        # each entry has its own draw: entries are uncorrelated
        c = np.corrcoef(errors[name][:, 0], errors[name][:, 1])[0, 1]
        assert abs(c) < 0.05
    # kinds are drawn independently of each other (distance noise is not the norm of r noise)
    c = np.corrcoef(errors["own_position"][:, 0], errors["relative_position"][:, 0])[0, 1]
    assert abs(c) < 0.05
    c = np.corrcoef(errors["relative_position"][:, 0], errors["distance"][:, 0])[0, 1]
    assert abs(c) < 0.05
    # same key, same sample; another key, another sample
    k = jax.random.PRNGKey(7)
    a, b = sensor.measure(1.0, x, k), sensor.measure(1.0, x, k)
    for name in NOISE:
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name))
    c = sensor.measure(1.0, x, jax.random.PRNGKey(8))
    assert np.abs(np.asarray(a.own_position) - np.asarray(c.own_position)).max() > 1e-3
    assert sensor.noisy


def test_partial_noise_leaves_other_kinds_exact():
    sensor = Sensor(3, [(1, 2), (3, 1)], noise={"distance": 0.5})
    x = {"position": jnp.asarray(np.arange(6.0).reshape(3, 2))}
    y = sensor.measure(0.0, x, jax.random.PRNGKey(1))
    np.testing.assert_array_equal(y.relative_position, np.array([[-2.0, -2.0], [4.0, 4.0]]))
    np.testing.assert_array_equal(y.own_position, np.asarray(x["position"]))
    assert np.abs(np.asarray(y.distance) - np.sqrt(8.0) * np.array([1, 2])).max() > 1e-6


@pytest.mark.parametrize(
    ("edges", "match"),
    [
        ([(1, 4)], r"sensing edges\[0\]: agent 4 is not one of 1..3"),
        ([(1, 2), (0, 1)], r"sensing edges\[1\]: agent 0 is not one of 1..3"),
        ([(2, 2)], r"sensing edges\[0\]: an agent cannot sense itself"),
        ([(1, 2), (2, 3), (1, 2)], r"sensing edges: an edge is listed twice"),
        ([(1, 2, 3)], r"sensing edges\[0\]: expected a pair"),
        ([1], r"sensing edges\[0\]: expected a pair"),
        ([("a", 2)], r"sensing edges\[0\]: expected a pair"),
        ([(1.5, 2)], r"sensing edges\[0\]: expected a pair"),
        (["12"], r"sensing edges\[0\]: expected a pair"),
    ],
)
def test_invalid_edges(edges, match):
    with pytest.raises(FormationError, match=match) as info:
        Sensor(3, edges)
    assert "\n" not in str(info.value)


@pytest.mark.parametrize(
    ("noise", "match"),
    [
        ({"sonar": 0.1}, r"noise\.sonar: unknown measurement 'sonar'"),
        ({"distance": -0.1}, r"noise\.distance: must be a finite number >= 0, got -0.1"),
        ({"own_position": float("nan")}, r"noise\.own_position: must be a finite number"),
        ({"own_position": float("inf")}, r"noise\.own_position: must be a finite number"),
        ({"own_position": "loud"}, r"noise\.own_position: must be a finite number"),
        ({"own_position": [0.1, 0.2]}, r"noise\.own_position: must be a finite number"),
    ],
)
def test_invalid_noise(noise, match):
    with pytest.raises(FormationError, match=match) as info:
        Sensor(3, [(1, 2)], noise=noise)
    assert "\n" not in str(info.value)
