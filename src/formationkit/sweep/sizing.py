"""How big a sweep is, said before it is made, and refused when it cannot fit this machine.

Two checks, each a one-line :class:`~formationkit.errors.ScenarioError` naming the field that
makes the sweep big (the one that multiplies the need most) and the numbers:

* before the runs are expanded (:func:`check_plan`, from ``make_plan``): the parent's memory
  for the plan and the summary, ``runs x (RUN_BYTES + ENTRY_BYTES x varied entries per run)``,
  and for the scenarios it builds, ``builds x (BUILD_BYTES + 2 x the base build's arrays)``,
  against the memory available now;
* before the store is made (:func:`check_run`, from ``run_sweep``): the store's bytes on disk
  against the free space at ``--out`` (uncompressed, so an upper bound), and the records of
  the chunks that run at once (one per local worker) against the memory.

The constants were measured on fig3.6 sweeps (the peak memory of planning 10^6 seeds: 0.2 KiB
a run; 10^5 sampled starts of 10 numbers each: 2.2 KiB a run; 2000 builds of fig3.6: 89 KiB
each) and round them up.
"""

from __future__ import annotations

import math
import os
import shutil
from dataclasses import dataclass
from pathlib import Path

import jax
import numpy as np

from formationkit.errors import ScenarioError

RUN_BYTES = 1 << 10
"""Parent memory per run: its place in the plan, its metrics, its row of the summary."""
ENTRY_BYTES = 256
"""Parent memory per number of a run's varied values (coordinates, draws, the summary's cells)."""
BUILD_BYTES = 128 << 10
"""Parent memory per scenario built, besides twice its arrays."""
MEMORY_SHARE = 0.8
"""Share of the available memory a sweep may plan to use."""
STORE_RUN_BYTES = 8 * 9 + 1 + 8 + 4 + 16 + 8 + 8
"""Store bytes per run besides its values and trajectories: metrics, failure, run, seed."""


def available_memory() -> int:
    """Bytes of memory available now (psutil if installed, else the free physical pages)."""
    try:
        import psutil

        return int(psutil.virtual_memory().available)
    except ImportError:  # pragma: no cover
        return os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")


def free_disk(path: str | Path) -> int:
    """Free bytes on the file system that holds ``path`` (or its nearest existing parent)."""
    path = Path(path).absolute()
    while not path.exists() and path != path.parent:
        path = path.parent
    return int(shutil.disk_usage(path).free)


def human(n: float) -> str:
    """``n`` bytes in words: ``512 B``, ``12.0 KiB``, ``1.5 GiB``."""
    for unit in ("B", "KiB", "MiB", "GiB", "TiB"):
        if abs(n) < 1024 or unit == "TiB":
            return f"{n:.0f} {unit}" if unit == "B" else f"{n:.1f} {unit}"
        n /= 1024
    raise AssertionError  # pragma: no cover


def _n(count: int, noun: str) -> str:
    return f"{count:,} {noun}{'s' * (count != 1)}"


def _size(value) -> int:
    """How many numbers ``value`` holds (nested lists, arrays, scalars)."""
    if isinstance(value, (list, tuple)):
        return sum(_size(v) for v in value) or 1
    return max(1, int(np.size(value))) if isinstance(value, np.ndarray) else 1


@dataclass
class Estimate:
    """A sweep's size before its runs are expanded."""

    runs: int
    points: int
    seeds: int
    builds: int  # at most this many distinct scenarios to build
    counts: list[tuple[str, int]]  # (field, count): the factors of the runs
    build_counts: list[tuple[str, int]]  # the factors of the builds
    entries: dict[str, int]  # varied key -> numbers per run
    build_bytes: int

    @property
    def run_bytes(self) -> int:
        return RUN_BYTES + ENTRY_BYTES * sum(self.entries.values())

    @property
    def memory(self) -> int:
        return self.runs * self.run_bytes + self.builds * self.build_bytes

    def describe(self) -> str:
        return (
            f"{_n(self.runs, 'run')} ({_n(self.points, 'point')} x {_n(self.seeds, 'seed')}; "
            f"{_n(self.builds, 'scenario')} to build)"
        )

    def culprit(self) -> str:
        """The field that multiplies the memory most."""
        if self.builds * self.build_bytes > self.runs * self.run_bytes and self.build_counts:
            return max(self.build_counts, key=lambda c: c[1])[0]
        factors = [(f, float(c)) for f, c in self.counts]
        factors += [(f"vary.{k}", 1 + ENTRY_BYTES * e / RUN_BYTES) for k, e in self.entries.items()]
        return max(factors, key=lambda c: c[1])[0]


def _axis_count(key: str, axis) -> tuple[str, int]:
    if axis.kind == "values":
        return f"vary.{key}.values", len(axis.values)
    if axis.kind == "range":
        return f"vary.{key}.num", axis.num
    return f"vary.{key}.draws", axis.draws or 1


def _entries(axis, base) -> int:
    if axis.kind == "values":
        return max(_size(v) for v in axis.values)
    if axis.kind == "range":
        return 1
    if axis.shape is not None:
        return math.prod(axis.shape)
    return _size(np.asarray(base)) if base is not None else 1


def estimate(sweep, bases: dict, n_seeds: int, base_built, loop_keys) -> Estimate:
    """The size of ``sweep`` from its file, its base values and the base scenario's build."""
    if sweep.mode == "sample":
        counts = [("samples", sweep.samples)]
        points = sweep.samples
        builds = sweep.samples if loop_keys else 1
        build_counts = counts if loop_keys else []
    else:
        counts = [_axis_count(k, a) for k, a in sweep.vary.items()]
        points = math.prod(c for _, c in counts)
        build_counts = [_axis_count(k, sweep.vary[k]) for k in loop_keys]
        builds = math.prod(c for _, c in build_counts)
    leaves = jax.tree_util.tree_leaves((base_built.loop, base_built.state0))
    arrays = sum(int(getattr(x, "nbytes", 0)) for x in leaves)
    return Estimate(
        runs=points * n_seeds,
        points=points,
        seeds=n_seeds,
        builds=builds,
        counts=[("seeds", n_seeds), *counts],
        build_counts=build_counts,
        entries={k: _entries(a, bases.get(k)) for k, a in sweep.vary.items()},
        build_bytes=BUILD_BYTES + 2 * arrays,
    )


def check_plan(est: Estimate, source: str) -> None:
    """Refuse a sweep whose plan would not fit in the memory available now."""
    need, have = est.memory, available_memory()
    if need > MEMORY_SHARE * have:
        raise ScenarioError(
            f"{est.describe()} need about {human(need)} of memory to plan, and "
            f"{human(have)} is available",
            source=source,
            field=est.culprit(),
        )


@dataclass
class Sizes:
    """What a planned sweep makes: its store on disk and the records of one chunk."""

    runs: int
    chunks: int
    chunk_size: int
    store_bytes: int
    run_store_bytes: int
    chunk_bytes: int

    def line(self, name: str) -> str:
        return (
            f"sweep {name}: {_n(self.runs, 'run')} in {_n(self.chunks, 'chunk')} of up to "
            f"{self.chunk_size:,}; store about {human(self.store_bytes)} "
            f"({human(self.run_store_bytes)} a run), a chunk's records about "
            f"{human(self.chunk_bytes)} in memory"
        )


def check_run(plan, layouts: dict, workers: int, out, new_store: bool) -> Sizes:
    """The sizes of a planned sweep; refuse one whose store or chunks do not fit."""
    coords = {
        k: int(np.prod(v.shape[1:], dtype=int)) * (16 if v.dtype == object else v.itemsize)
        for k, v in plan.coords.items()
    }
    trajectories = {k: 8 * int(np.prod(lay["shape"], dtype=int)) for k, lay in layouts.items()}
    per_run = STORE_RUN_BYTES + sum(coords.values()) + sum(trajectories.values())
    sizes = Sizes(
        runs=plan.n_runs,
        chunks=len(plan.chunks),
        chunk_size=plan.chunk_size,
        store_bytes=plan.n_runs * per_run,
        run_store_bytes=per_run,
        chunk_bytes=plan.chunk_size * plan.run_record_bytes,
    )
    if new_store and sizes.store_bytes > (free := free_disk(out)):
        if sum(trajectories.values()) >= per_run / 2:
            field = "record.variables"
        elif coords and max(coords.values()) >= per_run / 2:
            field = f"vary.{max(coords, key=coords.get)}"
        else:
            field = plan.extra.get("estimate").culprit() if plan.extra.get("estimate") else None
        raise ScenarioError(
            f"the store of {_n(sizes.runs, 'run')} needs about {human(sizes.store_bytes)} "
            f"({human(per_run)} a run), and {human(free)} is free at {out}",
            source=plan.source,
            field=field,
        )
    at_once = max(1, min(workers, sizes.chunks))
    need, have = at_once * sizes.chunk_bytes, available_memory()
    if need > MEMORY_SHARE * have:
        one = sizes.chunk_bytes <= MEMORY_SHARE * have
        raise ScenarioError(
            f"{_n(at_once, 'chunk')} of {_n(plan.chunk_size, 'run')} at once record about "
            f"{human(need)} "
            f"({human(plan.run_record_bytes)} a run), and {human(have)} of memory is available",
            source=plan.source,
            field="--workers" if one and at_once > 1 else "chunk_size",
        )
    return sizes
