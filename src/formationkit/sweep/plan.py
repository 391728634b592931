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
  noise key, and a start only its initial state. The scenarios are built
  :data:`BUILD_SLICE` at a time, in this process or on a pool's workers, with
  the same results either way.
* Groups: runs whose loops have the same structure and array shapes and the
  same time grid share one compiled batch. Runs are numbered group by group,
  so a chunk is a contiguous range of runs.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import equinox as eqx
import jax
import numpy as np

from formationkit.errors import FormationError, ScenarioError
from formationkit.scenarios import resolve
from formationkit.scenarios.schema import apply_overrides, parse_toml, validate
from formationkit.sweep.builds import brief_value, build_points
from formationkit.sweep.points import base_value, plain
from formationkit.sweep.points import points as expand
from formationkit.sweep.sizing import available_memory, check_plan, estimate, human
from formationkit.sweep.spec import SEED_MAX, SweepFile, sweep_hash

START_KEYS = ("initial.positions", "initial.velocities")
"""Fields that set a run's initial state without rebuilding its loop."""

BUILD_SLICE = 256
"""Distinct points built together, in this process or on one worker of a pool (a slice's
first build of a loop structure computes its initial state op by op, the others compiled:
:class:`InitialStates`); a pool builds slices side by side."""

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
    groups: list[Group]
    chunks: list[tuple[int, int, int]]  # (group, first run, end run), runs in store order
    chunk_size: int
    transient: float
    base_scenario: object = None
    run_record_bytes: int = 0  # one run's records in memory, the largest of the groups'
    extra: dict = field(default_factory=dict)

    @property
    def n_runs(self) -> int:
        return len(self.coords["seed"])

    def label(self, run: int) -> str:
        """A one-line description of run ``run``'s values and seed."""
        values = {k: v[run] for k, v in self.coords.items() if k != "seed"}
        return _label(values, int(self.coords["seed"][run]))


def _label(values: dict, seed: int) -> str:
    parts = [f"{k}={brief_value(v)}" for k, v in values.items()]
    return ", ".join([*parts, f"seed={seed}"])


def _seeds(sweep: SweepFile, scenario, source: str) -> list[int]:
    if sweep.seeds is None:
        if scenario.seed > SEED_MAX:
            raise ScenarioError(
                f"the base scenario's seed {scenario.seed} is past {SEED_MAX}; give seeds",
                source=source,
                field="seeds",
            )
        return [scenario.seed]
    if isinstance(sweep.seeds, int):
        return list(range(sweep.seeds))
    return list(sweep.seeds)


def _coordinate(key: str, column: list, source: str) -> np.ndarray:
    try:
        same = column and all(isinstance(v, np.ndarray) for v in column)
        if same and len({(v.shape, v.dtype) for v in column}) == 1:
            arr = np.stack(column)  # draws: no detour through Python lists
        else:
            arr = np.asarray([plain(v) for v in column])
    except ValueError:
        arr = None
    if arr is None or arr.dtype == object:
        raise ScenarioError(
            "every value must have the same type and shape", source=source, field=f"vary.{key}"
        )
    if arr.dtype.kind == "U":
        arr = arr.astype(object)
    return arr


def make_plan(sweep: SweepFile, source: str, folder: Path | None = None, pool=None) -> Plan:
    """Expand, validate and build a sweep: every error is raised here, before anything runs.

    ``pool``: a :class:`concurrent.futures.Executor` whose workers build the points'
    scenarios, :data:`BUILD_SLICE` at a time (default: this process); the plan is the same.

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
    except MemoryError:
        raise ScenarioError(
            f"building the base scenario ran out of memory ({human(available_memory())} available)",
            source=source,
            field="base",
        ) from None
    bases = {key: base_value(key, base_data, scenario, base_built) for key in sweep.vary}
    seeds = _seeds(sweep, scenario, source)
    loop_keys = [k for k in sweep.vary if k not in START_KEYS]
    size = estimate(sweep, bases, len(seeds), base_built, loop_keys)
    check_plan(size, source)  # before a single run is expanded
    points = expand(sweep, bases, source)

    # one scenario per distinct combination of the values that change the loop
    built_of: dict[str, int] = {}
    distinct: list = []
    point_build = []
    for point in points:
        ident = json.dumps([[k, plain(point[k])] for k in loop_keys])
        if ident not in built_of:
            built_of[ident] = len(distinct)
            distinct.append({k: point[k] for k in loop_keys})
        point_build.append(built_of[ident])
    slices = [distinct[a : a + BUILD_SLICE] for a in range(0, len(distinct), BUILD_SLICE)]
    context = (loop_keys, base_data, base_source, source)
    if pool is None or len(slices) < 2:
        built_slices = (build_points(s, *context) for s in slices)
    else:  # in slice order: the first refusal raised is the serial build's
        built_slices = pool.map(build_points, slices, *([c] * len(slices) for c in context))
    builds = [b for built in built_slices for b in built]

    # points grouped by what they compile to; each point runs with every seed, seeds fastest
    signatures = [_signature(b) for b in builds]
    signature_of: dict = {}
    members: list[list[int]] = []
    for p, b in enumerate(point_build):
        if signatures[b] not in signature_of:
            signature_of[signatures[b]] = len(members)
            members.append([])
        members[signature_of[signatures[b]]].append(p)

    n_seeds = len(seeds)
    order = [p for group in members for p in group]
    coords = {
        key: np.repeat(_coordinate(key, [points[p][key] for p in order], source), n_seeds, axis=0)
        for key in sweep.vary
    }
    coords["seed"] = np.tile(np.asarray(seeds, dtype=np.int64), len(order))

    groups, start = [], 0
    for group in members:
        used = sorted({point_build[p] for p in group})
        local = {b: k for k, b in enumerate(used)}
        runs = range(start, start + len(group) * n_seeds)
        loop_of = np.asarray([local[point_build[p]] for p in group], dtype=np.int64)
        g = Group(
            runs=runs,
            loops=[builds[b].loop for b in used],
            states0=[builds[b].state0 for b in used],
            loop_of=np.repeat(loop_of, n_seeds),
            run_kwargs=dict(builds[used[0]].run_kwargs),
        )
        starts = {k: coords[k][runs.start : runs.stop] for k in START_KEYS if k in sweep.vary}
        if starts:
            g.starts = {k: _check_start(k, v, g, source) for k, v in starts.items()}
            g.template_x0 = _check_initial_state(g, source)
        groups.append(g)
        start = runs.stop

    transient = scenario.outputs.transient if sweep.transient is None else sweep.transient
    chunk_size, run_record_bytes = _chunk_size(sweep.chunk_size, groups)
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
        groups=groups,
        chunks=chunks,
        chunk_size=chunk_size,
        transient=float(transient),
        base_scenario=scenario,
        run_record_bytes=run_record_bytes,
        extra={"estimate": size},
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


def _chunk_size(asked: int, groups: list[Group]) -> tuple[int, int]:
    """``asked``, cut so that one chunk's records fit in :data:`MAX_CHUNK_BYTES`, and the
    bytes of one run's records (the largest of the groups')."""
    from formationkit.sim.integrate import time_grid

    worst = 1
    for g in groups:
        kw = g.run_kwargs
        n_save, _ = time_grid(0.0, kw["t1"], kw["dt"], kw["save_dt"])
        loop, state0 = g.loops[0], g.states0[0]
        try:
            rec = eqx.filter_eval_shape(lambda lp, s: lp.record_with(0.0, s, {}), loop, state0)
        except FormationError:
            continue
        per_record = sum(int(np.prod(x.shape, dtype=int)) for x in jax.tree_util.tree_leaves(rec))
        worst = max(worst, 8 * per_record * (n_save + 1))
    return max(1, min(asked, MAX_CHUNK_BYTES // worst)), worst
