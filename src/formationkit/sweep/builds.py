"""The scenarios of a sweep's points, built as a scenario file's are: each point's loop values
set into the base scenario's data, validated and built (:func:`build_points`), the law's
initial state compiled for a structure seen twice (:class:`InitialStates`)."""

from __future__ import annotations

import functools
import json
from dataclasses import replace

import equinox as eqx
import jax
import numpy as np

from formationkit.errors import ScenarioError
from formationkit.scenarios.schema import set_field, validate
from formationkit.sweep.execute import numpy_leaves
from formationkit.sweep.points import plain
from formationkit.sweep.sizing import available_memory, human


def brief_value(value, limit: int = 60) -> str:
    """``value`` as JSON, cut to about ``limit`` characters with its count of numbers."""
    text = json.dumps(plain(value))
    if len(text) <= limit:
        return text
    return f"{text[: limit - 20]}... ({np.size(np.asarray(value, dtype=object))} entries)"


@functools.lru_cache(maxsize=64)
def _initial_state_of_arrays(treedef, is_array: tuple, static: tuple):
    """``arrays -> loop.initial_state(x0)`` of a ``(loop, x0)`` whose flattened leaves are
    ``arrays`` where ``is_array``, ``static`` elsewhere (both in leaf order), compiled; one
    function per structure in a process, so a structure compiles once whatever the slices."""

    def initial_state(arrays):
        arrays, statics = iter(arrays), iter(static)
        leaves = [next(arrays) if a else next(statics) for a in is_array]
        loop, x0 = jax.tree_util.tree_unflatten(treedef, leaves)
        return loop.initial_state(x0)

    return jax.jit(initial_state)


class InitialStates:
    """``loop.initial_state(x0)`` for the plan's builds, compiled for a structure seen twice.

    The law's initial state (a localiser's, say) is hundreds of small operations, ~10 ms
    op by op and ~0.2 ms compiled, against ~0.25 s to compile. The loops of a sweep's
    points mostly share one structure (the same non-array leaves and tree), so a
    structure's second build compiles it and every later one reuses it; a structure
    seen once (a sweep of a static setting) runs op by op, as a single run does. The two
    agree to the bit on the built-in laws (tests/test_sweep_builds.py); one is made per slice
    of :data:`formationkit.sweep.plan.BUILD_SLICE` points, so a point's state does not depend
    on what built it. The compiled call takes the array leaves as a flat list (a ``jax.jit``
    of them, keyed by the structure here): 0.12 ms a call on fig5.4's loop, against 0.19 ms
    for ``eqx.filter_jit``.
    """

    def __init__(self):
        self.seen: set = set()

    def __call__(self, loop, x0):
        leaves, treedef = jax.tree_util.tree_flatten((loop, x0))
        is_array = tuple(eqx.is_array(x) for x in leaves)
        static = tuple(x for x, a in zip(leaves, is_array, strict=True) if not a)
        key = (treedef, is_array, static)  # a treedef's hash leaves out static fields: kept whole
        try:
            hash(key)
        except TypeError:  # an unhashable static leaf: a jit could not key it either
            return loop.initial_state(x0)
        if key not in self.seen:
            self.seen.add(key)
            return loop.initial_state(x0)
        compiled = _initial_state_of_arrays(*key)
        return compiled([x for x, a in zip(leaves, is_array, strict=True) if a])


def _build_point(
    point: dict, loop_keys: list, base_data: dict, base_source: str, source: str, initial_state
):
    """The built scenario of one point's loop values; refusals name the point's values."""
    from formationkit.scenarios.build import build

    data = base_data
    for k in loop_keys:
        data = set_field(data, k, plain(point[k]), base_source)
    values = ", ".join(f"{k}={brief_value(point[k])}" for k in loop_keys)
    try:
        built = build(validate(data, base_source), base_source, initial_state=initial_state)
    except ScenarioError as err:
        detail = str(err) if len(str(err)) <= 400 else f"{str(err)[:400]}..."
        raise ScenarioError(f"values {values}: {detail}", source=source) from None
    except MemoryError:
        biggest = max(loop_keys, key=lambda k: np.size(np.asarray(point[k], dtype=object)))
        raise ScenarioError(
            f"building the scenario of values {values} ran out of memory "
            f"({human(available_memory())} available)",
            source=source,
            field=f"vary.{biggest}",
        ) from None
    if not built.run_kwargs["solver"].batches:
        raise ScenarioError(
            "sweeps run fixed steps in batches: use 'rk4' or 'euler', got "
            f"{built.run_kwargs['solver'].name!r}",
            source=source,
            field="simulation.method",
        )
    return built


def build_points(points: list, loop_keys: list, base_data: dict, base_source: str, source: str):
    """The built scenarios (NumPy leaves) of a slice of distinct points' loop values."""
    initial_states = InitialStates()
    built = []
    for point in points:
        b = _build_point(point, loop_keys, base_data, base_source, source, initial_states)
        built.append(replace(b, loop=numpy_leaves(b.loop), state0=numpy_leaves(b.state0)))
    return built
