"""The sweep plan's builds: compiled initial states, NumPy geometry, builds on a worker pool.

A sweep builds one scenario per distinct point (10^4 for the chapter-5 Monte Carlo), so the
plan computes each law's initial state compiled once per loop structure
(:class:`formationkit.sweep.builds.InitialStates`) and builds slices of points on the
sweep's workers. Neither may change a number: the compiled state is held to the op-by-op
one bit for bit, the plan built on a pool to the plan built in one process, and a refusal
to the same message, with no worker left running (and tests/test_sweep.py kills a sweep's
process alone and sees its workers die with it).
"""

from __future__ import annotations

import textwrap
from concurrent.futures import ProcessPoolExecutor
from multiprocessing import get_context

import jax
import jax.numpy as jnp
import numpy as np
import psutil
import pytest

import formationkit  # noqa: F401  (float64)
from formationkit.control.radical_axis import radical_matrices, radical_pairs
from formationkit.errors import ScenarioError
from formationkit.scenarios import resolve
from formationkit.scenarios.build import build
from formationkit.scenarios.schema import load_scenario, parse_toml, validate
from formationkit.sweep import builds as builds_module
from formationkit.sweep import make_plan, parse_sweep, run_sweep
from formationkit.sweep import plan as plan_module
from formationkit.sweep.execute import numpy_leaves


def _built(name: str):
    source, text = resolve(name)
    return build(validate(parse_toml(text, source), source), source)


def _equal_trees(a, b) -> bool:
    same = jax.tree_util.tree_map(lambda x, y: bool(np.array_equal(x, y)), a, b)
    return jax.tree_util.tree_structure(a) == jax.tree_util.tree_structure(b) and all(
        jax.tree_util.tree_leaves(same)
    )


@pytest.mark.parametrize("name", ["fig5.4", "ch5-3d", "fig4.5", "fig3.6", "fig6.4"])
def test_the_compiled_initial_state_equals_the_op_by_op_one_to_the_bit(name):
    built = _built(name)
    loop, x0 = built.loop, built.state0[0]
    states = builds_module.InitialStates()
    first = states(loop, x0)  # a structure seen once: op by op
    compiled = states(loop, x0)  # seen before: compiled
    assert len(states.seen) == 1
    assert _equal_trees(first, built.state0)
    assert _equal_trees(compiled, built.state0)


def test_a_new_static_setting_is_a_new_structure():
    built = _built("fig5.4")
    states = builds_module.InitialStates()
    states(built.loop, built.state0[0])
    states(_built("fig5.4").loop, built.state0[0])  # equal statics: the same structure
    assert len(states.seen) == 1
    source, text = resolve("fig5.4")
    other = build(load_scenario(text, source, ['law.dither="x / (1 + x)"']), source)
    states(other.loop, other.state0[0])  # the dither gain's text is static
    assert len(states.seen) == 2


@pytest.mark.parametrize("pairing", ["reference", "chain"])
def test_radical_axes_of_numpy_inputs_are_numpy_and_equal_the_jax_ones(pairing):
    rng = np.random.default_rng(3)
    stations = rng.uniform(-10, 10, (4, 3))
    distances = rng.uniform(1, 20, 4)
    e_np, xi_np = radical_pairs(stations, distances, pairing)
    e_jx, xi_jx = radical_pairs(jnp.asarray(stations), jnp.asarray(distances), pairing)
    assert isinstance(e_np, np.ndarray) and isinstance(xi_np, np.ndarray)
    assert isinstance(e_jx, jax.Array)
    np.testing.assert_allclose(e_np, e_jx, rtol=0, atol=1e-14)
    np.testing.assert_allclose(xi_np, xi_jx, rtol=1e-14, atol=1e-13)
    a_np, b_np = radical_matrices(stations, distances, pairing)
    a_jx, b_jx = radical_matrices(jnp.asarray(stations), jnp.asarray(distances), pairing)
    np.testing.assert_allclose(a_np, a_jx, rtol=1e-14)
    np.testing.assert_allclose(b_np, b_jx, rtol=1e-14)
    # (5.7) by hand: A = sum_i e_i e_i^T
    np.testing.assert_allclose(a_np, sum(np.outer(v, v) for v in e_np), rtol=1e-14)


# A Monte Carlo in small: 7 layouts, so with slices of 2 points a pool builds 4 slices.
SAMPLED = """
    name = "sampled"
    base = "fig5.4"
    set = ["simulation.duration=2"]
    mode = "sample"
    samples = 7
    seed = 11
    chunk_size = 3

    [vary]
    "world.stations" = { uniform = [-10.0, 10.0] }
    "law.target_points" = { uniform = [-15.0, 15.0] }
    "initial.positions" = { uniform = [-30.0, 30.0] }
"""


def _spawned_pool():
    return ProcessPoolExecutor(max_workers=2, mp_context=get_context("spawn"))


def _workers():
    """This process's children but multiprocessing's resource tracker (one per parent, for
    its life)."""
    found = []
    for child in psutil.Process().children(recursive=True):
        try:
            if "resource_tracker" not in " ".join(child.cmdline()):
                found.append(child)
        except psutil.NoSuchProcess:
            pass
    return found


def _children_gone() -> bool:
    psutil.wait_procs(_workers(), timeout=10)
    return not _workers()


@pytest.mark.slow
def test_a_plan_built_on_a_pool_equals_the_plan_built_here(monkeypatch):
    monkeypatch.setattr(plan_module, "BUILD_SLICE", 2)
    sweep = parse_sweep(textwrap.dedent(SAMPLED), "s.toml")
    here = make_plan(sweep, "s.toml")
    with _spawned_pool() as pool:
        pooled = make_plan(sweep, "s.toml", pool=pool)
    assert _children_gone()
    assert here.chunks == pooled.chunks and len(here.groups) == len(pooled.groups) == 1
    for key in here.coords:
        np.testing.assert_array_equal(here.coords[key], pooled.coords[key])
    a, b = here.groups[0], pooled.groups[0]
    assert len(a.loops) == len(b.loops) == 7
    np.testing.assert_array_equal(a.loop_of, b.loop_of)
    assert _equal_trees(a.loops, b.loops)
    assert _equal_trees(a.states0, b.states0)
    # point 5, second of its slice (a compiled state), is its own scenario built alone
    one = _built_point(here.coords["world.stations"][5], here.coords["law.target_points"][5])
    assert _equal_trees(a.loops[a.loop_of[5]], numpy_leaves(one.loop))
    assert _equal_trees(a.states0[a.loop_of[5]], numpy_leaves(one.state0))


def _built_point(stations, target):
    from formationkit.scenarios.schema import apply_overrides

    source, text = resolve("fig5.4")
    data = parse_toml(text, source)
    data = apply_overrides(data, ["simulation.duration=2"], source)
    data["world"]["stations"] = np.asarray(stations).tolist()
    data["law"]["target_points"] = np.asarray(target).tolist()
    return build(validate(data, source), source)


REFUSED = """
    name = "refused"
    base = "fig5.4"
    set = ["simulation.duration=2"]
    chunk_size = 2

    [vary]
    "world.stations" = { values = [
        [[-5.0, 0.0], [5.0, 0.0], [0.0, 6.0]],
        [[-4.0, 0.0], [5.0, 0.0], [0.0, 6.0]],
        [[-3.0, 0.0], [5.0, 0.0], [0.0, 6.0]],
        [[-2.0, 0.0], [5.0, 0.0], [0.0, 6.0]],
        [[0.0, 0.0], [1.0, 0.0], [2.0, 0.0]],
        [[-1.0, 0.0], [5.0, 0.0], [0.0, 6.0]],
    ] }
"""


@pytest.mark.slow
def test_a_refusal_on_a_pool_is_the_one_built_here_and_no_worker_is_left(tmp_path, monkeypatch):
    monkeypatch.setattr(plan_module, "BUILD_SLICE", 2)
    path = tmp_path / "refused.toml"
    path.write_text(textwrap.dedent(REFUSED))
    messages = []
    for workers in (0, 2):
        with pytest.raises(ScenarioError) as info:
            run_sweep(path, tmp_path / f"out{workers}", workers=workers, quiet=True)
        messages.append(str(info.value))
        assert not (tmp_path / f"out{workers}").exists()
    assert messages[0] == messages[1]
    assert "world.stations=[[0.0, 0.0], [1.0, 0.0], [2.0, 0.0]]" in messages[0]
    assert "\n" not in messages[0]
    assert _children_gone()
