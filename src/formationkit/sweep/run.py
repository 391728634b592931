"""Run a sweep: plan it, create or resume its store, execute its chunks, summarise.

Chunks run in-process (``workers=0``), on local worker processes (the
default, one per core; they build the plan's scenarios first), or on a Dask
distributed cluster (``scheduler``): dask.distributed schedules them; the
parent writes every result, so the store has one writer. At most
``2 x workers`` chunks are in flight, so memory stays bounded whatever the
number of runs.
"""

from __future__ import annotations

import os
import time
from collections.abc import Callable, Iterable, Iterator
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from contextlib import contextmanager
from dataclasses import dataclass, field
from multiprocessing import get_context
from pathlib import Path

import equinox as eqx
import numpy as np

from formationkit.errors import ScenarioError
from formationkit.sweep.execute import ChunkResult, ChunkTask, make_task, run_chunk
from formationkit.sweep.plan import Plan, make_plan
from formationkit.sweep.sizing import check_run
from formationkit.sweep.spec import load_sweep
from formationkit.sweep.store import (
    create_store,
    identify,
    open_store,
    open_sweep,
    per_run_table,
    prepare,
    write_chunk,
    write_summary,
)


@dataclass
class SweepOutcome:
    """A finished sweep: its plan, every run's coordinates and metrics, and what this call did.

    ``dataset`` holds no trajectories; read them with :func:`open_sweep`.
    """

    plan: Plan
    dataset: object
    store: Path
    summary: Path
    chunks_run: int
    chunks_skipped: int
    seconds: float
    damaged: list = field(default_factory=list)  # what a resume found damaged and recomputed


def trajectory_layouts(plan: Plan) -> tuple[dict, int]:
    """The store layout of each recorded trajectory, and the record stride."""
    from formationkit.sim.trajectory import Trajectory

    variables = plan.sweep.record.variables
    if not variables:
        return {}, 1
    grids = {tuple(g.run_kwargs[k] for k in ("t1", "dt", "save_dt")) for g in plan.groups}
    if len(grids) > 1:
        raise ScenarioError(
            "runs with different time grids cannot share trajectory arrays; "
            "sweep simulation.duration, dt or save_dt without record.variables",
            source=plan.source,
            field="record.variables",
        )
    t1, dt, save_dt = grids.pop()
    save_dt = dt if save_dt is None else save_dt
    every = plan.sweep.record.every or save_dt
    stride = round(every / save_dt)
    if stride < 1 or abs(stride * save_dt - every) > 1e-9 * every:
        raise ScenarioError(
            f"must be a whole multiple of simulation.save_dt = {save_dt}, got {every}",
            source=plan.source,
            field="record.every",
        )
    g = plan.groups[0]
    loop, state0 = g.loops[0], g.states0[0]
    rec = eqx.filter_eval_shape(lambda lp, s: lp.record_with(0.0, s, {}), loop, state0)
    n_save = round(t1 / save_dt)
    times = save_dt * np.arange(n_save + 1)[::stride]
    coords = Trajectory.from_records(loop, times, {}, {}).coords
    dims_of = loop.record_dims()
    layouts = {}
    for name in variables:
        if name not in rec:
            raise ScenarioError(
                f"{name!r} is not recorded by this scenario (recorded: {', '.join(sorted(rec))})",
                source=plan.source,
                field="record.variables",
            )
        dims = ("time", *dims_of.get(name, tuple(f"{name}_dim{k}" for k in range(rec[name].ndim))))
        layouts[name] = {
            "dims": dims,
            "shape": (len(times), *rec[name].shape),
            "coords": {"time": times, **{d: coords[d] for d in dims[1:] if d in coords}},
        }
    return layouts, stride


@contextmanager
def local_pool(workers: int):
    """``workers`` spawned worker processes (None for 0) that die with this process, however it
    ends (:func:`formationkit.workers.arm_worker`), and load the user's plugin files first;
    shut down on leaving, their pending tasks cancelled if it is by an error."""
    if workers == 0:
        yield None
        return
    from formationkit.registry import loaded_plugins
    from formationkit.workers import arm_worker

    pool = ProcessPoolExecutor(
        max_workers=workers,
        mp_context=get_context("spawn"),
        initializer=arm_worker,
        initargs=(os.getpid(), loaded_plugins()),
    )  # a process starts when a task finds none idle
    try:
        yield pool
    finally:
        pool.shutdown(wait=True, cancel_futures=True)


def _local(tasks: Iterable[ChunkTask], pool, workers: int) -> Iterator[ChunkResult]:
    """The chunks' results, run in this process (``pool`` None) or ``2 x workers`` at a time
    on ``pool``."""
    if pool is None:
        for task in tasks:
            yield run_chunk(task)
        return
    pending = set()
    for task in tasks:
        pending.add(pool.submit(run_chunk, task))
        if len(pending) >= 2 * workers:
            done, pending = wait(pending, return_when=FIRST_COMPLETED)
            for future in done:
                yield future.result()
    while pending:
        done, pending = wait(pending, return_when=FIRST_COMPLETED)
        for future in done:
            yield future.result()


def connect(scheduler: str, timeout: float = 10.0):
    """A ``distributed.Client`` of the scheduler at ``scheduler``; one-line error if unreachable."""
    from distributed import Client

    try:
        return Client(scheduler, timeout=timeout)
    except (OSError, TimeoutError, ValueError) as err:
        detail = str(err).splitlines()[0] if str(err) else type(err).__name__
        raise ScenarioError(
            f"cannot reach the Dask scheduler {scheduler!r}: {detail}", field="--scheduler"
        ) from None


def _dask(tasks: Iterable[ChunkTask], client) -> Iterator[ChunkResult]:
    from distributed import as_completed

    from formationkit.registry import load_plugins, loaded_plugins

    try:
        if loaded_plugins():  # the workers need the user's parts to unpickle the chunks
            client.run(load_plugins, loaded_plugins())
        limit = 2 * max(1, len(client.scheduler_info().get("workers", {})))
        tasks = iter(tasks)
        futures = as_completed()
        for task in tasks:
            futures.add(client.submit(run_chunk, task, pure=False))
            if futures.count() >= limit:
                yield next(futures).result()
        for future in futures:
            yield future.result()
    finally:
        client.close()


def run_sweep(
    path: str | Path,
    out: str | Path,
    *,
    workers: int | None = None,
    scheduler: str | None = None,
    progress: Callable[[int, int], None] | None = None,
    quiet: bool = False,
) -> SweepOutcome:
    """Run (or resume) the sweep file ``path`` into ``out/sweep.zarr`` and ``out/summary.csv``.

    Parameters
    ----------
    workers:
        Local worker processes (default: one per core, started only as tasks need them;
        0: everything in this process). They build the plan's scenarios, then run its
        chunks.
    scheduler:
        Address of a Dask distributed scheduler; chunks run on its workers (the plan is
        built in this process).
    progress:
        Called with (runs done, runs in all) after each chunk; default: a rich progress bar.

    Raises
    ------
    ScenarioError
        For a malformed sweep file or base scenario, a value a scenario refuses,
        or a store started by a different sweep; nothing is written then.
    """
    started = time.perf_counter()
    sweep, text, folder = load_sweep(path)
    if workers is not None and workers < 0:
        raise ScenarioError(f"must be >= 0, got {workers}", field="--workers")
    if scheduler is not None and not scheduler.strip():
        raise ScenarioError(
            "give the address of a Dask scheduler (such as tcp://10.0.0.5:8786), got an empty "
            "one; leave --scheduler out to run on local workers",
            field="--scheduler",
        )
    if workers is None:
        workers = os.cpu_count() or 1
    # the workers build the plan's scenarios, then run its chunks; a process starts only
    # when a task finds none idle, so no more start than there are chunks or slices to run
    with local_pool(0 if scheduler else workers) as pool:
        plan = make_plan(sweep, str(path), folder, pool=pool)
        plan.extra["text"] = text
        layouts, stride = trajectory_layouts(plan)
        exists = identify(out, plan)  # a store of another sweep is refused before all else
        sizes = check_run(plan, layouts, 1 if scheduler else workers, out, new_store=not exists)
        client = connect(scheduler) if scheduler else None  # before anything is written
        store = open_store(out, plan, layouts)  # a damaged layout is repaired from the plan
        console = _console(quiet)
        console.print(sizes.line(sweep.name), highlight=False)  # before the store is made
        if store is None:
            create_store(out, plan, layouts)
            store = open_store(out, plan, layouts)
        done, damaged = prepare(store, plan)  # a damaged store loses its summary.csv first
        todo = [c for c in range(len(plan.chunks)) if not done[c]]
        runs_total = plan.n_runs
        runs_done = sum(b - a for (_, a, b), ok in zip(plan.chunks, done, strict=True) if ok)
        if damaged:
            console.print(_damage_note(store.path, damaged, len(todo)), highlight=False)
        tasks = (make_task(plan, c, tuple(layouts), stride) for c in todo)
        results = _dask(tasks, client) if client is not None else _local(tasks, pool, workers)
        report = progress or _rich_progress(runs_total, runs_done, quiet)
        for result in results:
            write_chunk(store, result)
            runs_done += result.count
            report(runs_done, runs_total)
        if progress is None:
            report(None, None)
        store.files.save()
    ds = _table(out, store.path, plan)
    summary = write_summary(out, ds)
    return SweepOutcome(
        plan, ds, Path(out) / "sweep.zarr", summary, len(todo), len(plan.chunks) - len(todo),
        time.perf_counter() - started, damaged,
    )  # fmt: skip


def _console(quiet: bool):
    from rich.console import Console

    return Console(stderr=True, quiet=quiet, soft_wrap=True)


def _damage_note(path: Path, damaged: list[str], chunks: int) -> str:
    shown = ", ".join(damaged[:4]) + (f" and {len(damaged) - 4} more" if len(damaged) > 4 else "")
    redo = f"recomputing {chunks} chunk{'s' * (chunks != 1)}" if chunks else "nothing to recompute"
    return f"formationkit: {path}: found {shown}; {redo}"


def _table(out, path: Path, plan: Plan):
    """The per-run table of the finished store; a store that cannot be read is one line."""
    try:
        return per_run_table(open_sweep(out, load=False))
    except Exception as err:  # zarr and xarray raise many kinds on a damaged store
        detail = str(err).splitlines()[0] if str(err) else type(err).__name__
        raise ScenarioError(
            f"{path} cannot be read after the sweep ({detail}); remove it and run again",
            source=plan.source,
        ) from None


def _rich_progress(total: int, done: int, quiet: bool):
    """A rich progress bar on stderr (runs done, runs/s, ETA); closed by calling it with None."""
    from rich.console import Console
    from rich.progress import (
        BarColumn,
        MofNCompleteColumn,
        Progress,
        TextColumn,
        TimeElapsedColumn,
        TimeRemainingColumn,
    )

    console = Console(stderr=True, quiet=quiet)
    bar = Progress(
        TextColumn("sweep"),
        BarColumn(),
        MofNCompleteColumn(),
        TextColumn("runs"),
        TextColumn("{task.fields[rate]}"),
        TimeElapsedColumn(),
        TextColumn("ETA"),
        TimeRemainingColumn(),
        console=console,
    )
    task = bar.add_task("runs", total=total, completed=done, rate="")
    bar.start()
    first, start = done, time.perf_counter()

    def report(now, _total):
        if now is None:
            bar.stop()
            return
        rate = (now - first) / max(time.perf_counter() - start, 1e-9)
        bar.update(task, completed=now, rate=f"{rate:,.0f} runs/s")

    return report


def summary_table(ds):
    """A rich table of the sweep: runs, failures, and each metric's spread over the runs."""
    from rich.table import Table

    from formationkit.sweep.execute import METRICS

    failed = ds["failed"].values
    name = ds.attrs.get("sweep_name", "")
    table = Table(title=f"sweep {name}: {failed.size} runs, {int(failed.sum())} failed")
    for column in ("metric", "min", "median", "mean", "max", "finite runs"):
        table.add_column(column, justify="right" if column != "metric" else "left")
    for name in METRICS:
        values = ds[name].values[~failed]
        values = values[~np.isnan(values)]  # inf stays: a settling time never reached
        if values.size == 0:
            continue
        finite = int(np.isfinite(values).sum())
        with np.errstate(invalid="ignore"):
            stats = (values.min(), np.median(values), values.mean(), values.max())
        table.add_row(name, *(f"{v:.4g}" for v in stats), str(finite))
    if failed.any():
        where = ds["fail_variable"].values[failed]
        names, counts = np.unique(where, return_counts=True)
        for name, count in zip(names, counts, strict=True):
            table.add_row(f"failed: {name}", "", "", "", "", str(count))
    return table


def run_builtin_sweep(name: str, folder):
    """Run the built-in sweep ``formationkit/scenarios/sweeps/NAME.toml`` into ``folder``, afresh,
    quietly and in this process; return the store (:func:`open_sweep`).

    ``make reproduce`` regenerates its experiments with it: a store left by an earlier version
    (whose base scenario has changed, so that it cannot be resumed) is removed first.
    """
    import shutil
    from importlib import resources
    from pathlib import Path

    from formationkit.sweep.store import open_sweep

    if Path(folder).exists():
        shutil.rmtree(folder)
    sweep = resources.files("formationkit.scenarios") / "sweeps" / f"{name}.toml"
    with resources.as_file(sweep) as path:
        run_sweep(path, folder, workers=0, quiet=True, progress=lambda done, total: None)
    return open_sweep(folder)
