"""What a result holds, as rich tables: ``formationkit show RESULT.nc``.

:func:`load_result` reads a ``result.nc`` (refusing, with a :class:`ScenarioError`, a
missing file, a file that is not NetCDF and a NetCDF that is not a formationkit result);
:func:`show_result` gives the renderables ``formationkit show`` prints: the run, the
dimensions, the variables with their units, the thesis's claims (built-in scenarios) and
the final errors. The rows behind each table (:func:`run_rows`, :func:`dimension_rows`,
:func:`variable_rows`, :func:`claim_rows`, :func:`final_errors`) are plain data.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from formationkit.errors import FormationError, ScenarioError
from formationkit.variables import TIME

MAX_LABELS = 12
"""Dimensions with more labels show the first and last few."""


def load_result(path: str | os.PathLike):
    """The dataset of a result file (or of ``result.nc`` in a folder), loaded into memory.

    Raises
    ------
    ScenarioError
        Naming the path: no such file, not a NetCDF file, or a NetCDF without the
        result contract's ``position(time, agent, axis)`` or with one of its axes empty.
    """
    import xarray as xr

    path = Path(path)
    if path.is_dir():
        if not (path / "result.nc").is_file():
            raise ScenarioError("a folder without result.nc", source=str(path))
        path = path / "result.nc"
    if not path.is_file():
        raise ScenarioError("no such result file", source=str(path))
    try:
        with xr.open_dataset(path, engine="h5netcdf") as ds:
            ds = ds.load()
    except Exception as err:  # h5py and xarray raise many kinds for a file they cannot read
        detail = str(err).strip().splitlines()[0] if str(err).strip() else type(err).__name__
        raise ScenarioError(f"not a NetCDF result file ({detail})", source=str(path)) from None
    position = ds.get("position")
    if position is None or position.dims != ("time", "agent", "axis"):
        raise ScenarioError(
            "not a formationkit result: no position(time, agent, axis) variable",
            source=str(path),
        )
    empty = [dim for dim in position.dims if ds.sizes[dim] == 0]
    if empty:
        raise ScenarioError(
            f"not a formationkit result: its {empty[0]} axis is empty", source=str(path)
        )
    return ds


def scenario_of(ds):
    """``(scenario, error)``: the result's validated scenario (its text and overrides), or
    ``None`` and why not (``""`` when the result has no scenario text)."""
    text = str(ds.attrs.get("scenario", ""))
    if not text.strip():
        return None, ""
    from formationkit.scenarios import load_scenario

    overrides = [o for o in str(ds.attrs.get("overrides", "")).split("; ") if o]
    name = str(ds.attrs.get("scenario_name", "")) or "<result>"
    try:
        return load_scenario(text, name, overrides), ""
    except FormationError as err:
        return None, str(err)


def _number(value) -> str:
    if isinstance(value, (float, np.floating)):
        return f"{float(value):.6g}"
    return str(value)


def run_rows(ds, source: str = "") -> list[tuple[str, str]]:
    """``(property, value)`` of the run: scenario, description, figures, version, method, ..."""
    sc, why = scenario_of(ds)
    attrs = ds.attrs
    rows = []
    if source:
        rows.append(("file", source))
    rows.append(("scenario", str(attrs.get("scenario_name", "")) or "-"))
    if sc is not None:
        rows.append(("description", sc.description or "-"))
        figures = ", ".join(f"Fig. {f}" for f in sc.thesis_figures)
        rows.append(("thesis figures", figures or "-"))
        rows.append(("law", sc.law.name))
    elif why:
        rows.append(("scenario text", f"does not validate: {why}"))
    rows.append(("formationkit version", str(attrs.get("formationkit_version", "-"))))
    method = str(attrs.get("integrator", "-"))
    if method == "adaptive":
        solver = attrs.get("solver")
        rows.append(("integrator", f"adaptive ({solver})" if solver else "adaptive"))
        rows.append(("rtol", _number(attrs.get("rtol", "-"))))
        rows.append(("atol", _number(attrs.get("atol", "-"))))
        if "located_jumps" in attrs:
            rows.append(("located jumps", str(attrs["located_jumps"])))
    else:
        rows.append(("integrator", method))
        rows.append(("dt", f"{_number(attrs['dt'])} s" if "dt" in attrs else "-"))
    rows.append(("seed", str(attrs.get("seed", "-"))))
    t = np.asarray(ds["time"].values, dtype=float)
    duration = f"{t[-1] - t[0]:.6g} s, {t.size} records"
    if t.size > 1:
        duration += f" every {float(np.median(np.diff(t))):.6g} s"
    rows.append(("duration", duration))
    rows.append(("overrides", str(attrs.get("overrides", "")) or "none"))
    return rows


def _labels(values) -> str:
    shown = [str(v) for v in values]
    if len(shown) > MAX_LABELS:
        shown = [*shown[:5], "...", *shown[-2:]]
    return " ".join(shown)


def dimension_rows(ds) -> list[tuple[str, int, str]]:
    """``(dimension, size, labels)``; ``time`` as its first and last record times."""
    rows = []
    for dim, size in ds.sizes.items():
        if dim == "time":
            t = ds["time"].values
            labels = f"{float(t[0]):.6g} .. {float(t[-1]):.6g} {TIME[0]}"
        elif dim in ds.coords:
            labels = _labels(ds[dim].values)
        else:
            labels = "(unlabelled)"
        rows.append((str(dim), int(size), labels))
    return rows


@dataclass(frozen=True)
class VariableRow:
    """One recorded variable: its dims, units and description, and whether the file had them."""

    name: str
    dims: tuple[str, ...]
    units: str
    description: str
    from_file: bool


def variable_rows(ds) -> list[VariableRow]:
    """Every data variable with the ``units`` and ``long_name`` of the file.

    A variable without them (a result written without its parts' declarations) shows
    empty units and description, marked ``from_file=False``.
    """
    rows = []
    for name in ds.data_vars:
        attrs = ds[name].attrs
        has = "units" in attrs
        units = str(attrs["units"]) if has else ""
        description = str(attrs.get("long_name", ""))
        rows.append(VariableRow(str(name), tuple(map(str, ds[name].dims)), units, description, has))
    return rows


def claim_rows(ds):
    """``(claims, note)``: the thesis's claims checked on the result, or ``[]`` and why not.

    Only a built-in scenario with claims has them (``formationkit.analysis.CLAIMS``),
    checked with its ``outputs.transient``. A check that cannot run on this result
    (a run shorter than the transient, say) gives ``[]`` and the error as the note.
    """
    from formationkit.analysis import CLAIMS, check_claims
    from formationkit.scenarios import builtin_names

    name = str(ds.attrs.get("scenario_name", ""))
    if name not in builtin_names() or name not in CLAIMS:
        return [], ""
    sc, why = scenario_of(ds)
    if sc is None:
        return [], f"not checked: {why or 'the result has no scenario text'}"
    span, transient = float(ds["time"][-1] - ds["time"][0]), sc.outputs.transient
    if span <= transient:
        return (
            [],
            f"not checked on this result: the run ({span:g} s) ends within its transient "
            f"({transient:g} s)",
        )
    try:
        return check_claims(name, ds, transient), ""
    except Exception as err:  # a check written for the full run may not apply to this one
        return [], f"not checked on this result ({type(err).__name__}: {err})"


def final_errors(ds) -> list[tuple[str, float, str, tuple[str, ...]]]:
    """``(name, value, units, dims)`` per error-like variable present: max abs over the
    non-time dims at the last record (NaN entries skipped)."""
    rows = []
    for name in ds.data_vars:
        da = ds[name]
        if da.attrs.get("kind") != "error" or "time" not in da.dims:
            continue
        last = np.abs(np.asarray(da.isel(time=-1).values, dtype=float))
        value = float(np.nanmax(last)) if np.any(~np.isnan(last)) else float("nan")
        units = str(da.attrs.get("units", ""))
        dims = tuple(str(d) for d in da.dims if d != "time")
        rows.append((name, value, units, dims))
    return rows


def show_result(ds, source: str = "") -> list:
    """The rich renderables of ``formationkit show``: run, dimensions, variables, claims,
    final errors."""
    from rich.table import Table
    from rich.text import Text

    def row(table, *cells, style=None):  # cells as plain text: "[v, omega]" is not markup
        table.add_row(*(c if isinstance(c, Text) else Text(str(c)) for c in cells), style=style)

    out = []
    run = Table("property", "value", title="run")
    for key, value in run_rows(ds, source):
        row(run, key, value)
    out.append(run)

    dims = Table("dimension", "size", "labels", title="dimensions")
    for dim, size, labels in dimension_rows(ds):
        row(dims, dim, size, labels)
    out.append(dims)

    rows = variable_rows(ds)
    caption = None
    if not all(r.from_file for r in rows):
        caption = "dim: not in the file; formationkit's table"
    variables = Table(
        "variable", "dims", "units", "description", title="variables", caption=caption
    )
    for r in rows:
        style = None if r.from_file else "dim"
        row(variables, r.name, ", ".join(r.dims), r.units, r.description, style=style)
    out.append(variables)

    claims, note = claim_rows(ds)
    name = str(ds.attrs.get("scenario_name", ""))
    if claims:
        table = Table("where", "claim", "measured", "holds", title=f"claims of {name}")
        for c in claims:
            verdict = Text("yes", style="green") if c.holds else Text("NO", style="bold red")
            row(table, c.where, c.claim, c.measured, verdict)
        out.append(table)
    elif note:
        out.append(Text(f"claims of {name}: {note}", style="yellow"))

    errors = final_errors(ds)
    if errors:
        t_end = float(ds["time"].values[-1])
        table = Table(
            "variable", "max abs", "units", "over", title=f"final errors (t = {t_end:.6g} s)"
        )
        for err_name, value, units, over in errors:
            row(table, err_name, f"{value:.6g}", units, ", ".join(over) or "-")
        out.append(table)
    return out
