"""The sweep's Zarr store: one ``run`` dimension, written chunk by chunk, committed once.

``DIR/sweep.zarr`` is created whole (every array, its coordinates and the
sweep's attributes) under a temporary name and renamed into place, so it
exists complete or not at all. A chunk's runs are written into their rows of
every array, then the chunk's flag in ``chunk_committed`` (one Zarr chunk per
flag) is set: a flag is set only once its rows are on disk, and a resumed
sweep recomputes every chunk whose flag is not set. Only one process, the
sweep's parent, writes; each Zarr chunk file is written atomically by Zarr.

Read a store with :func:`open_sweep` (xarray): coordinates ``run``, ``seed``
and one per varied field, named by its key (``law.gains``).
"""

from __future__ import annotations

import csv
import io
import shutil
import tempfile
from pathlib import Path

import numpy as np
import xarray as xr
import zarr

from formationkit.atomic import write_text
from formationkit.errors import ScenarioError
from formationkit.sweep.execute import METRICS

STORE = "sweep.zarr"
FORMAT = 1
"""Version of the store layout, in the attribute ``formationkit_sweep``."""

METRIC_UNITS = {
    "final_shape_error": "m",
    "peak_shape_error": "m",
    "rms_shape_error": "m",
    "shape_settling_time": "s",
    "final_tracking_error": "m",
    "peak_tracking_error": "m",
    "rms_tracking_error": "m",
    "tracking_settling_time": "s",
    "effort": "m^2/s for single integrators (integral of sum_i ||u_i||^2 dt)",
    "fail_time": "s",
}


def store_path(out: str | Path) -> Path:
    return Path(out) / STORE


def _coord_dims(key: str, values: np.ndarray) -> tuple[str, ...]:
    if key in ("initial.positions", "initial.velocities"):
        return ("run", "agent", "axis")
    return ("run", *(f"{key}_dim{j}" for j in range(values.ndim - 1)))


def _create_array(group, name, shape, chunks, dtype, dims, fill, attrs=None):
    arr = group.create_array(
        name,
        shape=shape,
        chunks=chunks,
        dtype=dtype,
        fill_value=fill,
        dimension_names=list(dims),
    )
    if attrs:
        arr.attrs.update(attrs)
    return arr


def _fill(dtype) -> object:
    dtype = np.dtype(dtype)
    if dtype.kind == "f":
        return np.nan
    if dtype.kind == "b":
        return False
    return 0


def create_store(out: str | Path, plan, trajectories: dict) -> Path:
    """Create ``out/sweep.zarr`` for ``plan`` atomically; ``trajectories``: name -> layout.

    Each layout is ``{"dims": (...), "shape": (...), "coords": {dim: labels}, "time": times}``
    (dims and shape after the run axis).
    """
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    for stale in out.glob(f".{STORE}.tmp-*"):  # left by a sweep killed while creating its store
        shutil.rmtree(stale, ignore_errors=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{STORE}.tmp-", dir=out))
    try:
        _write_layout(tmp, plan, trajectories)
        tmp.rename(out / STORE)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return out / STORE


def _write_layout(path: Path, plan, trajectories: dict) -> None:
    n, size = plan.n_runs, plan.chunk_size
    root = zarr.open_group(str(path), mode="w", zarr_format=3)
    coord_names = ["seed", *plan.sweep.vary]
    run = _create_array(root, "run", (n,), (max(n, 1),), "int64", ("run",), 0)
    run[:] = np.arange(n)
    extra_coords: dict[str, np.ndarray] = {}
    for name, values in plan.coords.items():
        dims = _coord_dims(name, values)
        dtype = str if values.dtype == object else values.dtype
        arr = _create_array(
            root,
            name,
            values.shape,
            (size, *values.shape[1:]),
            dtype,
            dims,
            "" if dtype is str else 0,
        )
        arr[...] = values
        if dims[1:] == ("agent", "axis"):
            extra_coords["agent"] = np.arange(1, values.shape[1] + 1)
            extra_coords["axis"] = np.array(["x", "y", "z"][: values.shape[2]], dtype=object)
    coords_attr = " ".join(coord_names)
    for name in METRICS:
        attrs = {"coordinates": coords_attr, "units": METRIC_UNITS.get(name, "")}
        _create_array(root, name, (n,), (size,), "float64", ("run",), np.nan, attrs)
    failures = {
        "failed": ("bool", False),
        "fail_time": ("float64", np.nan),
        "fail_variable": (str, ""),
        "fail_agent": ("int32", 0),
    }
    for name, (dtype, fill) in failures.items():
        attrs = {"coordinates": coords_attr}
        if name in METRIC_UNITS:
            attrs["units"] = METRIC_UNITS[name]
        _create_array(root, name, (n,), (size,), dtype, ("run",), fill, attrs)
    for name, layout in trajectories.items():
        shape = (n, *layout["shape"])
        per_run = int(np.prod(layout["shape"], dtype=int)) * 8
        runs_per_chunk = max(1, min(size, (64 << 20) // max(per_run, 1)))
        _create_array(
            root, name, shape, (runs_per_chunk, *layout["shape"]), "float64",
            ("run", *layout["dims"]), np.nan, {"coordinates": coords_attr},
        )  # fmt: skip
        for dim, labels in layout["coords"].items():
            extra_coords.setdefault(dim, np.asarray(labels))
    for dim, labels in extra_coords.items():
        labels = np.asarray(labels)
        dtype = str if labels.dtype.kind in "OU" else labels.dtype
        arr = _create_array(
            root, dim, labels.shape, labels.shape, dtype, (dim,), "" if dtype is str else 0
        )
        arr[...] = labels.astype(object) if dtype is str else labels
    chunks = np.asarray([(a, b) for _, a, b in plan.chunks], dtype=np.int64).reshape(-1, 2)
    c = _create_array(
        root, "chunk_runs", chunks.shape, chunks.shape, "int64", ("chunk", "bound"), 0
    )
    c[...] = chunks
    _create_array(root, "chunk_committed", (len(plan.chunks),), (1,), "uint8", ("chunk",), 0)
    root.attrs.update(
        {
            "formationkit_sweep": FORMAT,
            "formationkit_version": _version(),
            "sweep_name": plan.sweep.name,
            "sweep_source": plan.source,
            "sweep_hash": plan.digest,
            "sweep_file": plan.extra.get("text", ""),
            "base_source": plan.base_source,
            "base_scenario": plan.base_text,
            "mode": plan.sweep.mode,
            "n_runs": n,
            "n_chunks": len(plan.chunks),
            "chunk_size": size,
            "tolerance": plan.sweep.tolerance,
            "transient": plan.transient,
        }
    )


def _version() -> str:
    from formationkit import __version__

    return __version__


def open_store(out: str | Path, plan):
    """The existing store of ``out`` for ``plan``, or ``None``; refuses another sweep's store."""
    path = store_path(out)
    if not path.exists():
        return None
    try:
        root = zarr.open_group(str(path), mode="r+", zarr_format=3)
        digest = root.attrs.get("sweep_hash")
    except Exception:  # not a Zarr group at all
        digest = None
    if digest is None:
        raise ScenarioError(
            f"{path} exists and is not a formationkit sweep store; choose another --out",
            source=plan.source,
        )
    if digest != plan.digest:
        started = root.attrs.get("sweep_source", "another sweep")
        raise ScenarioError(
            f"{path} was started by a different sweep ({started}, or its base scenario has "
            "changed since); choose another --out or remove it",
            source=plan.source,
        )
    return root


def committed(root) -> np.ndarray:
    """Per chunk, True once its rows are written."""
    return np.asarray(root["chunk_committed"][...]).astype(bool)


def write_chunk(root, result) -> None:
    """Write a chunk's rows, then set its commit flag."""
    rows = slice(result.first, result.first + result.count)
    for name, values in result.metrics.items():
        root[name][rows] = values
    for name, values in result.failures.items():
        root[name][rows] = values.astype(str) if values.dtype == object else values
    for name, values in result.trajectories.items():
        root[name][rows] = values
    root["chunk_committed"][result.chunk] = 1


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
    names = [*METRICS, "failed", "fail_time", "fail_variable", "fail_agent"]
    coords = {name: ds[name] for name in ds.coords if "run" in ds[name].dims}
    return ds[names].assign_coords(coords).load()


def summary_csv(ds: xr.Dataset) -> str:
    """One row per run: the run, its seed and swept values, its metrics and failure."""
    columns: dict[str, np.ndarray] = {"run": ds["run"].values}
    names = ["seed", *(n for n in ds.coords if n not in ("run", "seed") and "run" in ds[n].dims)]
    for name in names:
        values = ds[name].values
        if values.ndim == 1:
            columns[name] = values
        else:
            flat = values.reshape(values.shape[0], -1)
            for j, index in enumerate(np.ndindex(values.shape[1:])):
                columns[f"{name}[{','.join(map(str, index))}]"] = flat[:, j]
    for name in (*METRICS, "failed", "fail_time", "fail_variable", "fail_agent"):
        columns[name] = ds[name].values
    buf = io.StringIO()
    writer = csv.writer(buf, lineterminator="\n")
    writer.writerow(columns)
    for row in zip(*columns.values(), strict=True):
        writer.writerow([_cell(v) for v in row])
    return buf.getvalue()


def _cell(value) -> str:
    if isinstance(value, (bool, np.bool_)):
        return "true" if value else "false"
    if isinstance(value, (float, np.floating)):
        return repr(float(value))
    return str(value)


def write_summary(out: str | Path, ds: xr.Dataset) -> Path:
    """``out/summary.csv`` from :func:`per_run_table`, written atomically."""
    return write_text(Path(out) / "summary.csv", summary_csv(ds))
