"""A sweep's plan: its runs, the loops they need, groups of equal shapes, and chunks.

The plan is a pure function of the sweep file and its base scenario, so every
process that makes it (the parent, a resumed sweep) gets the same runs in the
same order, the same groups and the same chunks.

* Runs: the full product of the varied fields' values (``mode = "product"``) or
  ``samples`` seeded draws (``mode = "sample"``), each with every noise seed;
  seeds vary fastest.
* Loops: each distinct combination of the values of the varied fields other
  than the seed and the start (``initial.positions``, ``initial.velocities``)
  is one scenario, validated and built once; a seed only changes the run's
  noise key, and a start only its initial state.
* Groups: runs whose loops have the same structure and array shapes and the
  same time grid share one compiled batch. Runs are numbered group by group,
  so a chunk is a contiguous range of runs.
"""

from __future__ import annotations

import itertools
import json
from dataclasses import dataclass, field
from pathlib import Path

import jax
import numpy as np

from formationkit.errors import FormationError, ScenarioError
from formationkit.scenarios import resolve
from formationkit.scenarios.schema import apply_overrides, parse_toml, set_field, validate
from formationkit.sweep.spec import Axis, SweepFile, sweep_hash

START_KEYS = ("initial.positions", "initial.velocities")
"""Fields that set a run's initial state without rebuilding its loop."""

MAX_CHUNK_BYTES = 1 << 30
"""Records a chunk may hold in memory; larger chunks are cut to fit (about 1 GiB)."""


@dataclass
class Group:
    """Runs that share one compiled batch: same loop structure, shapes and time grid."""

    runs: range
    loops: list  # distinct built loops of the group
    states0: list  # their initial states
    loop_of: np.ndarray  # per run of the group, index into loops
    run_kwargs: dict
    starts: dict | None = None  # key -> (len(runs), N, dim) when the start is swept
    template_x0: dict | None = None  # the layout of the plant state starts are written into


@dataclass
class Plan:
    """Everything a sweep computes, before anything runs."""

    sweep: SweepFile
    source: str
    base_source: str
    base_text: str
    digest: str
    coords: dict[str, np.ndarray]  # varied key (and "seed") -> values per run, in run order
    labels: list[str]  # one-line description of each run's values
    groups: list[Group]
    chunks: list[tuple[int, int, int]]  # (group, first run, end run), runs in store order
    chunk_size: int
    transient: float
    base_scenario: object = None
    extra: dict = field(default_factory=dict)

    @property
    def n_runs(self) -> int:
        return len(self.labels)


def _base_value(key: str, data: dict, scenario, built):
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


def _points(sweep: SweepFile, bases: dict, source: str) -> list[dict]:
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


def _plain(value):
    """A value as plain Python (lists, floats, ints, strings, bools) for the scenario dict."""
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, np.generic):
        return value.item()
    return value


def _label(values: dict, seed: int) -> str:
    parts = [f"{k}={json.dumps(_plain(v))}" for k, v in values.items()]
    return ", ".join([*parts, f"seed={seed}"])


def _coordinate(key: str, column: list, source: str) -> np.ndarray:
    try:
        arr = np.asarray([_plain(v) for v in column])
    except ValueError:
        arr = None
    if arr is None or arr.dtype == object:
        raise ScenarioError(
            "every value must have the same type and shape", source=source, field=f"vary.{key}"
        )
    if arr.dtype.kind == "U":
        arr = arr.astype(object)
    return arr


def make_plan(sweep: SweepFile, source: str, folder: Path | None = None) -> Plan:
    """Expand, validate and build a sweep: every error is raised here, before anything runs.

    Raises
    ------
    ScenarioError
        Naming the sweep file, the field and, for a value a scenario refuses, the
        run's values and the scenario's own message.
    """
    from formationkit.scenarios.build import build

    base_name = sweep.base
    if folder is not None and not Path(base_name).is_absolute():
        candidate = folder / base_name
        if candidate.exists():
            base_name = str(candidate)
    try:
        base_source, base_text = resolve(base_name)
        base_data = apply_overrides(parse_toml(base_text, base_source), sweep.set, base_source)
        scenario = validate(base_data, base_source)
        base_built = build(scenario, base_source)
    except ScenarioError as err:
        raise ScenarioError(f"base: {err}", source=source) from None
    bases = {key: _base_value(key, base_data, scenario, base_built) for key in sweep.vary}
    points = _points(sweep, bases, source)
    if sweep.seeds is None:
        seeds = [scenario.seed]
    elif isinstance(sweep.seeds, int):
        seeds = list(range(sweep.seeds))
    else:
        seeds = list(sweep.seeds)

    # one scenario per distinct combination of the values that change the loop
    loop_keys = [k for k in sweep.vary if k not in START_KEYS]
    built_of: dict[str, int] = {}
    builds: list = []
    point_build = []
    for point in points:
        ident = json.dumps([[k, _plain(point[k])] for k in loop_keys])
        if ident not in built_of:
            data = base_data
            for k in loop_keys:
                data = set_field(data, k, _plain(point[k]), base_source)
            try:
                sc = validate(data, base_source)
                built = build(sc, base_source)
            except ScenarioError as err:
                values = ", ".join(f"{k}={json.dumps(_plain(point[k]))}" for k in loop_keys)
                raise ScenarioError(f"values {values}: {err}", source=source) from None
            if not built.run_kwargs["solver"].batches:
                raise ScenarioError(
                    "sweeps run fixed steps in batches: use 'rk4' or 'euler', got "
                    f"{built.run_kwargs['solver'].name!r}",
                    source=source,
                    field="simulation.method",
                )
            built_of[ident] = len(builds)
            builds.append(built)
        point_build.append(built_of[ident])

    # runs grouped by what they compile to; seeds fastest within a point
    signature_of: dict = {}
    members: list[list[tuple[int, int]]] = []
    for p, b in enumerate(point_build):
        sig = _signature(builds[b])
        if sig not in signature_of:
            signature_of[sig] = len(members)
            members.append([])
        members[signature_of[sig]].extend((p, s) for s in range(len(seeds)))

    order = [run for group in members for run in group]
    columns = {key: [points[p][key] for p, _ in order] for key in sweep.vary}
    coords = {key: _coordinate(key, col, source) for key, col in columns.items()}
    coords["seed"] = np.asarray([seeds[s] for _, s in order], dtype=np.int64)
    labels = [_label(points[p], seeds[s]) for p, s in order]

    groups, start = [], 0
    for group in members:
        used = sorted({point_build[p] for p, _ in group})
        local = {b: k for k, b in enumerate(used)}
        runs = range(start, start + len(group))
        g = Group(
            runs=runs,
            loops=[builds[b].loop for b in used],
            states0=[builds[b].state0 for b in used],
            loop_of=np.asarray([local[point_build[p]] for p, _ in group], dtype=np.int64),
            run_kwargs=dict(builds[used[0]].run_kwargs),
        )
        starts = {k: coords[k][runs.start : runs.stop] for k in START_KEYS if k in sweep.vary}
        if starts:
            g.starts = {k: _check_start(k, v, g, source) for k, v in starts.items()}
            g.template_x0 = _check_initial_state(g, source)
        groups.append(g)
        start = runs.stop

    transient = scenario.outputs.transient if sweep.transient is None else sweep.transient
    chunk_size = _chunk_size(sweep.chunk_size, groups)
    chunks = []
    for k, g in enumerate(groups):
        for a in range(g.runs.start, g.runs.stop, chunk_size):
            chunks.append((k, a, min(a + chunk_size, g.runs.stop)))
    return Plan(
        sweep=sweep,
        source=source,
        base_source=base_source,
        base_text=base_text,
        digest=sweep_hash(sweep, base_text),
        coords=coords,
        labels=labels,
        groups=groups,
        chunks=chunks,
        chunk_size=chunk_size,
        transient=float(transient),
        base_scenario=scenario,
    )


def _signature(built) -> tuple:
    """What decides a compile: loop structure, array shapes, initial-state shapes, time grid."""
    leaves, treedef = jax.tree_util.tree_flatten(built.loop)
    state_leaves, state_def = jax.tree_util.tree_flatten(built.state0)
    shapes = tuple((np.shape(x), str(np.asarray(x).dtype)) for x in leaves)
    state_shapes = tuple(np.shape(x) for x in state_leaves)
    grid = tuple(built.run_kwargs[k] for k in ("t1", "dt", "save_dt", "solver"))
    return (treedef, shapes, state_def, state_shapes, grid)


def _check_start(key: str, values: np.ndarray, group: Group, source: str) -> np.ndarray:
    plant = group.loops[0].plant
    want = (plant.n_agents, plant.dim)
    values = np.asarray(values, dtype=float)
    if values.shape[1:] != want:
        raise ScenarioError(
            f"need {want[0]} vectors of length {want[1]} per run, got shape {values.shape[1:]}",
            source=source,
            field=f"vary.{key}",
        )
    if not np.all(np.isfinite(values)):
        raise ScenarioError("every entry must be finite", source=source, field=f"vary.{key}")
    if key == "initial.velocities" and "velocity" not in group.states0[0][0]:
        raise ScenarioError("the agents have no velocity state", source=source, field=f"vary.{key}")
    return values


def _check_initial_state(group: Group, source: str) -> dict:
    """The layout of the plant state starts are written into (each run's own, of its build, at
    run time); the law's state must follow from it alone (checked on the group's first loop:
    the group's loops share one structure)."""
    loop, state0 = group.loops[0], group.states0[0]
    again = loop.initial_state(state0[0])
    same = jax.tree_util.tree_all(
        jax.tree_util.tree_map(lambda a, b: bool(np.array_equal(a, b)), again, state0)
    )
    if not same:
        raise ScenarioError(
            "this law's initial state does not follow from the plant state alone; "
            "its start cannot be swept",
            source=source,
            field="vary.initial.positions",
        )
    return group.states0[0][0]


def _chunk_size(asked: int, groups: list[Group]) -> int:
    """``asked``, cut so that one chunk's records fit in :data:`MAX_CHUNK_BYTES`."""
    from formationkit.sim.integrate import time_grid

    worst = 1
    for g in groups:
        kw = g.run_kwargs
        n_save, _ = time_grid(0.0, kw["t1"], kw["dt"], kw["save_dt"])
        loop, state0 = g.loops[0], g.states0[0]
        try:
            rec = jax.eval_shape(lambda lp=loop, s=state0: lp.record_with(0.0, s, {}))
        except FormationError:
            continue
        per_record = sum(int(np.prod(x.shape, dtype=int)) for x in jax.tree_util.tree_leaves(rec))
        worst = max(worst, 8 * per_record * (n_save + 1))
    return max(1, min(asked, MAX_CHUNK_BYTES // worst))
