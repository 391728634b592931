"""The sweep's Zarr store: one ``run`` dimension, written chunk by chunk, committed once.

``DIR/sweep.zarr`` is created whole (every array, its coordinates and the
sweep's attributes, and in the group ``checks`` the size and checksum of each of
those files) under a temporary name and renamed into place, so it exists
complete or not at all. A chunk's runs are written into their rows of every
array, then the sidecars of the tiles it touched (:mod:`formationkit.sweep.checks`),
then the chunk's flag in ``chunk_committed`` (one Zarr chunk per flag). A
resumed sweep repairs a damaged layout from the plan, and recomputes every chunk
whose flag is not set or whose rows are not exactly as recorded. Only one
process, the sweep's parent, writes; each Zarr chunk file is written atomically
by Zarr.

Read a store with :func:`open_sweep` (xarray): coordinates ``run``, ``seed``
and one per varied field, named by its key (``law.gains``).
"""

from __future__ import annotations

import json
import os
import shutil
import tempfile
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import zarr

from formationkit.errors import ScenarioError
from formationkit.sweep import checks
from formationkit.sweep.execute import FAILURES, METRICS
from formationkit.sweep.summary import (  # noqa: F401  (where they were)
    open_sweep,
    per_run_table,
    summary_csv,
    write_summary,
)

STORE = "sweep.zarr"
FORMAT = 2
"""Version of the store layout, in the attribute ``formationkit_sweep`` (2: with checks)."""
TRAJECTORY_CHUNK_BYTES = 64 << 20
"""A trajectory array's Zarr chunks hold at most this many bytes (but one run at least)."""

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
        files = checks.write_layout(tmp, _identity(plan))
        tmp.rename(out / STORE)
        files.save()  # renaming the folder keeps its files' stats: the cache holds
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
    for name, (dtype, fill) in FAILURES.items():
        attrs = {"coordinates": coords_attr}
        if name in METRIC_UNITS:
            attrs["units"] = METRIC_UNITS[name]
        _create_array(root, name, (n,), (size,), dtype, ("run",), fill, attrs)
    for name, layout in trajectories.items():
        shape = (n, *layout["shape"])
        _create_array(
            root, name, shape, (trajectory_runs(size, layout), *layout["shape"]), "float64",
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
    root.create_group(checks.CHECKS)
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
            "varied": list(plan.sweep.vary),
            "n_runs": n,
            "n_chunks": len(plan.chunks),
            "chunk_size": size,
            "tolerance": plan.sweep.tolerance,
            "transient": plan.transient,
        }
    )


def trajectory_runs(size: int, layout: dict) -> int:
    """Runs per Zarr chunk of a trajectory: the most that fit :data:`TRAJECTORY_CHUNK_BYTES`,
    a divisor of the sweep's chunk size ``size`` so that sweep chunks share no file."""
    per_run = max(1, int(np.prod(layout["shape"], dtype=int)) * 8)
    fit = max(1, min(size, TRAJECTORY_CHUNK_BYTES // per_run))
    return next(r for r in range(fit, 0, -1) if size % r == 0)


def tiles(plan, layouts: dict) -> dict[int, dict[str, int]]:
    """The data arrays by runs per Zarr chunk: R -> {name: ndim} (:mod:`.checks`)."""
    out: dict[int, dict[str, int]] = {plan.chunk_size: {n: 1 for n in (*METRICS, *FAILURES)}}
    for name, layout in layouts.items():
        r = trajectory_runs(plan.chunk_size, layout)
        out.setdefault(r, {})[name] = 1 + len(layout["shape"])
    return out


def _identity(plan) -> dict:
    return {"formationkit_sweep": FORMAT, "sweep_hash": plan.digest, "sweep_source": plan.source}


def _version() -> str:
    from formationkit import __version__

    return __version__


def open_store(out: str | Path, plan, layouts: dict):
    """The existing store of ``out`` for ``plan`` (an :class:`Opened`), or ``None``.

    Refuses, in one line, a store of another sweep, of another format, or one too damaged
    to tell which sweep it is; rewrites from the plan every layout file that differs from
    the layout record in ``checks`` (``Opened.repaired`` names them).
    """
    path = store_path(out)
    if not path.exists():
        return None
    for stale in Path(out).glob(f".{STORE}.tmp-*"):  # left by a sweep killed while repairing
        shutil.rmtree(stale, ignore_errors=True)
    layout = checks.read_layout(path)
    root_ok = _identify(path, plan, layout)
    files = checks.Files(path)
    checks.clean_temporaries(path)
    repaired = _repair_layout(Path(out), path, plan, layouts, layout, root_ok, files)
    root = zarr.open_group(str(path), mode="r+", zarr_format=3)
    return Opened(root, path, tiles(plan, layouts), files, repaired)


def identify(out: str | Path, plan) -> bool:
    """Whether ``out`` holds a store, refused in one line if it is not this sweep's (nothing
    is changed unless it is too damaged to match, when its summary.csv goes)."""
    path = store_path(out)
    if path.exists():
        _identify(path, plan, checks.read_layout(path))
    return path.exists()


def _identify(path: Path, plan, layout: dict | None) -> bool:
    """Whether ``path`` is this sweep's store, refused if not; True if its zarr.json is sound."""
    try:
        attrs = json.loads((path / "zarr.json").read_text())["attributes"]
        attrs = attrs if isinstance(attrs, dict) else None
    except (OSError, ValueError, KeyError, TypeError):
        attrs = None
    digest = (attrs or {}).get("sweep_hash") or (layout or {}).get("sweep_hash")
    started = (attrs or {}).get("sweep_source") or (layout or {}).get("sweep_source")
    if digest is None:
        if attrs is None and ((path / "zarr.json").exists() or (path / checks.CHECKS).exists()):
            had = (path.parent / "summary.csv").exists()
            gone = ", and its summary.csv is removed" if had else ""
            drop_summary(path.parent)  # it can no longer be checked against the store
            raise ScenarioError(
                f"{path} is damaged: its zarr.json and {checks.LAYOUT} are unreadable, so it "
                f"cannot be matched to this sweep{gone}; remove it or choose another --out",
                source=plan.source,
            )
        raise ScenarioError(
            f"{path} exists and is not a formationkit sweep store; choose another --out",
            source=plan.source,
        )
    if digest != plan.digest:
        raise ScenarioError(
            f"{path} was started by a different sweep ({started or 'another sweep'}, or its "
            "base scenario has changed since); choose another --out or remove it",
            source=plan.source,
        )
    made = (attrs if attrs and "sweep_hash" in attrs else layout).get("formationkit_sweep")
    if made != FORMAT:
        raise ScenarioError(
            f"{path} has store format {made} (this formationkit writes {FORMAT}, with chunk "
            "checks) and cannot be resumed; remove it or choose another --out",
            source=plan.source,
        )
    return attrs is not None and attrs.get("sweep_hash") == plan.digest


def _repair_layout(out, path, plan, layouts, layout, root_ok, files) -> list[str]:
    """Rewrite from the plan every layout file that is not as recorded; the files rewritten."""
    want = layout["files"] if layout else None
    bad = [r for r, w in want.items() if tuple(w) != files.state(r)] if want is not None else []
    if want is not None and not bad:
        return []
    drop_summary(out)
    fresh = Path(tempfile.mkdtemp(prefix=f".{STORE}.tmp-", dir=out))
    try:
        _write_layout(fresh, plan, layouts)
        made = checks.Files(fresh, cached=False)
        new = {r: list(made.state(r)) for r in checks.all_files(fresh) if r != checks.LAYOUT}
        if want is None:
            bad = [r for r, w in new.items() if tuple(w) != files.state(r)]
        if root_ok and "zarr.json" in bad:  # its attributes are sound: keep them
            bad.remove("zarr.json")
        for rel in bad:
            target = path / rel
            if target.is_dir():
                shutil.rmtree(target)
            target.parent.mkdir(parents=True, exist_ok=True)
            shutil.copyfile(fresh / rel, target.with_name(target.name + ".partial"))
            os.replace(target.with_name(target.name + ".partial"), target)
        new["zarr.json"] = list(files.state("zarr.json"))
        checks.write_record(path / checks.LAYOUT, {**_identity(plan), "files": new})
    finally:
        shutil.rmtree(fresh, ignore_errors=True)
    lost = [f"{checks.LAYOUT} (missing or unreadable: rewritten)"] if want is None else []
    return [*lost, *(f"{rel} (damaged or missing: rewritten)" for rel in bad)]


def drop_summary(out) -> None:
    """Remove ``out/summary.csv`` before its store changes: it may hold rows to be redone."""
    (Path(out) / "summary.csv").unlink(missing_ok=True)


@dataclass
class Opened:
    """An open store with what checking it needs."""

    root: zarr.Group
    path: Path
    tiles: dict
    files: checks.Files
    repaired: list = field(default_factory=list)
    trust: checks.Trust | None = None


def read_flags(store: Opened, n_chunks: int) -> np.ndarray:
    """Per chunk, whether its commit flag is set (an unreadable flag is not set)."""
    flags = store.root["chunk_committed"]
    try:
        return np.asarray(flags[...]).astype(bool)
    except Exception:  # a damaged flag file (Zarr raises many kinds): read them one by one
        out = np.zeros(n_chunks, dtype=bool)
        for k in range(n_chunks):
            try:
                out[k] = bool(flags[k])
            except Exception:
                store.repaired.append(f"chunk_committed/c/{k} (unreadable)")
        return out


def prepare(store: Opened, plan) -> tuple[np.ndarray, list[str]]:
    """Check a store's rows: ``(done, damaged)``, the chunks to trust and what was wrong.

    Chunks that cannot be trusted lose their flag, and the files of damaged tiles are
    removed, before anything is recomputed.
    """
    flags = read_flags(store, len(plan.chunks))
    bounds = [(a, b) for _, a, b in plan.chunks]
    trust = checks.verify(store.path, bounds, plan.n_runs, store.tiles, flags, store.files)
    if trust.recompute or trust.remove or store.repaired:
        drop_summary(store.path.parent)
    for k in sorted(trust.recompute):
        store.root["chunk_committed"][k] = 0
        flags[k] = False
    for rel in trust.remove:
        target = store.path / rel
        if target.is_dir():  # a folder where a chunk file belongs
            shutil.rmtree(target)
        else:
            target.unlink(missing_ok=True)
    store.trust = trust
    return flags, [*store.repaired, *trust.damaged]


def write_chunk(store: Opened, result) -> None:
    """Write a chunk's rows, then the sidecars of the tiles it touched, then its commit flag."""
    root = store.root
    rows = slice(result.first, result.first + result.count)
    for name, values in result.metrics.items():
        root[name][rows] = values
    for name, values in result.failures.items():
        root[name][rows] = values.astype(str) if values.dtype == object else values
    for name, values in result.trajectories.items():
        root[name][rows] = values
    checks.record(
        store.path, store.tiles, result.chunk, result.first, result.count, store.trust,
        store.files,
    )  # fmt: skip
    root["chunk_committed"][result.chunk] = 1
