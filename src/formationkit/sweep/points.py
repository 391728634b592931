"""The points of a sweep: every combination (or seeded draw) of its varied values.

A point is one value per varied field, before seeds. Draws come from NumPy
generators seeded by ``(seed, axis number)``, so a sweep file always gives the
same points, in the same order: the full product of the axes in ``"product"``
mode (the last axis fastest), ``samples`` independent draws in ``"sample"`` mode.
"""

from __future__ import annotations

import itertools

import numpy as np

from formationkit.errors import ScenarioError
from formationkit.sweep.spec import Axis, SweepFile


def base_value(key: str, data: dict, scenario, built):
    """The base scenario's value of ``key``: from the file, the law's defaults, or the build."""
    node = data
    for part in key.split("."):
        if isinstance(node, dict) and part in node:
            node = node[part]
        else:
            node = None
            break
    if node is not None:
        return node
    if key == "initial.positions":
        return np.asarray(built.state0[0]["position"])
    if key == "initial.velocities" and "velocity" in built.state0[0]:
        return np.asarray(built.state0[0]["velocity"])
    head, _, rest = key.partition(".")
    if head == "law" and rest and "." not in rest:
        from formationkit.scenarios.build import law_params

        params = law_params(scenario)[1].model_dump()
        if rest in params:
            return params[rest]
    dumped = scenario.model_dump()
    for part in key.split("."):
        if not isinstance(dumped, dict) or part not in dumped:
            return None
        dumped = dumped[part]
    return dumped


def _draw(axis: Axis, base, rng, count: int, key: str, source: str) -> list:
    """``count`` random values of a random axis."""
    if axis.kind == "perturb":
        if base is None:
            raise ScenarioError(
                "perturb needs a base value, and the base scenario has none",
                source=source,
                field=f"vary.{key}",
            )
        try:
            center = np.asarray(base, dtype=float)
        except (TypeError, ValueError):
            raise ScenarioError(
                f"perturb needs a numeric base value, got {base!r}",
                source=source,
                field=f"vary.{key}",
            ) from None
        return [center + rng.normal(0.0, axis.perturb, center.shape) for _ in range(count)]
    shape = (
        tuple(axis.shape) if axis.shape is not None else np.shape(base) if base is not None else ()
    )
    if axis.kind == "uniform":
        return [rng.uniform(*axis.uniform, size=shape) for _ in range(count)]
    return [rng.normal(*axis.normal, size=shape) for _ in range(count)]


def _grid(axis: Axis) -> list:
    if axis.kind == "values":
        return list(axis.values)
    low, high = axis.range
    return list(np.geomspace(low, high, axis.num) if axis.log else np.linspace(low, high, axis.num))


def _sample_one(axis: Axis, base, rng, key: str, source: str):
    if axis.kind == "values":
        return axis.values[int(rng.integers(len(axis.values)))]
    if axis.kind == "range":
        low, high = axis.range
        if axis.log:
            return float(np.exp(rng.uniform(np.log(low), np.log(high))))
        return float(rng.uniform(low, high))
    return _draw(axis, base, rng, 1, key, source)[0]


def points(sweep: SweepFile, bases: dict, source: str) -> list[dict]:
    """The varied values of every point (a run before seeds), in the sweep's order."""
    keys = list(sweep.vary)
    rngs = [np.random.default_rng([sweep.seed, k]) for k in range(len(keys))]
    if sweep.mode == "sample":
        return [
            {
                key: _sample_one(sweep.vary[key], bases[key], rngs[k], key, source)
                for k, key in enumerate(keys)
            }
            for _ in range(sweep.samples)
        ]
    columns = []
    for k, key in enumerate(keys):
        axis = sweep.vary[key]
        if axis.random:
            columns.append(_draw(axis, bases[key], rngs[k], axis.draws or 1, key, source))
        else:
            columns.append(_grid(axis))
    return [dict(zip(keys, combo, strict=True)) for combo in itertools.product(*columns)]


def plain(value):
    """A value as plain Python (lists, floats, ints, strings, bools) for the scenario dict."""
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, np.generic):
        return value.item()
    return value
