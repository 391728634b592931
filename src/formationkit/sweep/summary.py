"""Reading a sweep store, and its summary: ``DIR/summary.csv``, one row per run.

The columns are the run, its seed, its varied values in the sweep file's ``[vary]`` order (a
value with several numbers gives one column per number, ``law.gains[0]``, ...), the metrics,
and the failure: ``failed`` (``true``/``false``), and for a run that failed its
``fail_time``, ``fail_variable`` and ``fail_agent`` (empty cells for a run that did not).
"""

from __future__ import annotations

import csv
import io
from pathlib import Path

import numpy as np
import xarray as xr

from formationkit.atomic import atomic_target
from formationkit.sweep.execute import FAILURES, METRICS

STORE = "sweep.zarr"
BLOCK = 1 << 16
"""Rows converted at a time when writing the summary (its memory stays bounded)."""


def open_sweep(path: str | Path, load: bool = True) -> xr.Dataset:
    """A sweep store (``DIR`` or ``DIR/sweep.zarr``) as an xarray Dataset.

    ``load=True`` reads it into memory; ``load=False`` leaves every variable on
    disk until used (a store with trajectories may be larger than memory).
    """
    path = Path(path)
    if path.name != STORE and (path / STORE).exists():
        path = path / STORE
    ds = xr.open_zarr(str(path), consolidated=False, zarr_format=3, chunks=None)
    return ds.load() if load else ds


def per_run_table(ds: xr.Dataset) -> xr.Dataset:
    """The coordinates, metrics and failures of every run, in memory (no trajectories)."""
    names = [*METRICS, *FAILURES]
    coords = {name: ds[name] for name in ds.coords if "run" in ds[name].dims}
    return ds[names].assign_coords(coords).load()


def _columns(ds: xr.Dataset) -> dict[str, np.ndarray]:
    columns: dict[str, np.ndarray] = {"run": ds["run"].values}
    varied = [n for n in ds.coords if n not in ("run", "seed") and "run" in ds[n].dims]
    order = list(ds.attrs.get("varied", varied))  # the sweep file's [vary] order
    for name in ["seed", *order, *(n for n in varied if n not in order)]:
        values = ds[name].values
        if values.ndim == 1:
            columns[name] = values
        else:
            flat = values.reshape(values.shape[0], -1)
            for j, index in enumerate(np.ndindex(values.shape[1:])):
                columns[f"{name}[{','.join(map(str, index))}]"] = flat[:, j]
    for name in (*METRICS, *FAILURES):
        columns[name] = ds[name].values
    return columns


def _write_rows(f, ds: xr.Dataset) -> None:
    columns = _columns(ds)
    writer = csv.writer(f, lineterminator="\n")
    writer.writerow(columns)
    n = len(columns["run"])
    for start in range(0, n, BLOCK):
        block = {k: v[start : start + BLOCK].tolist() for k, v in columns.items()}
        failed = block["failed"]
        for name in FAILURES:
            if name != "failed":  # a run that did not fail has no failure time, variable, agent
                block[name] = [v if bad else "" for v, bad in zip(block[name], failed, strict=True)]
        writer.writerows([_cell(v) for v in row] for row in zip(*block.values(), strict=True))


def summary_csv(ds: xr.Dataset) -> str:
    """One row per run: the run, its seed and swept values, its metrics and failure."""
    buf = io.StringIO()
    _write_rows(buf, ds)
    return buf.getvalue()


def _cell(value) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        return repr(value)
    return str(value)


def write_summary(out: str | Path, ds: xr.Dataset) -> Path:
    """``out/summary.csv`` from :func:`per_run_table`, written atomically, row block by block."""
    path = Path(out) / "summary.csv"
    with atomic_target(path) as tmp, open(tmp, "w", newline="", encoding="utf-8") as f:
        _write_rows(f, ds)
    return path
