"""Results: a :class:`Trajectory` and its labelled ``xarray.Dataset``, saved as NetCDF.

The result contract: dimensions ``time``, ``agent`` (1..N), ``axis`` (x, y, z),
``sensing_edge`` (labelled ``"i-j"``) for variables a law records per sensing edge;
``position(time, agent, axis)``; ``velocity`` when the plant has one;
``control``; ``distance_error(time, edge)`` with edges labelled ``"i-j"`` for
formations with distance constraints; ``tracking_error(time, tracked_agent)``
for agents tracking references; attributes ``scenario``, ``seed``,
``integrator``, ``dt`` and ``formationkit_version``.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import xarray as xr

from formationkit.atomic import atomic_target

AXES = ("x", "y", "z")


@dataclass(frozen=True)
class Trajectory:
    """Recorded samples of one run.

    Attributes
    ----------
    time:
        ``(T,)`` record times.
    data:
        Name -> array ``(T, ...)``.
    dims:
        Name -> dimension names after ``time``.
    coords:
        Coordinate labels (``agent``, ``axis``, ``edge``, ``tracked_agent``).
    attrs:
        Run metadata.
    variables:
        Name -> :class:`formationkit.variables.Variable` (units final) of the loop's
        declared variables: the dataset's ``units`` and ``long_name``.
    """

    time: np.ndarray
    data: dict[str, np.ndarray]
    dims: dict[str, tuple[str, ...]]
    coords: dict[str, list]
    attrs: dict = field(default_factory=dict)
    variables: dict = field(default_factory=dict)

    @classmethod
    def from_records(cls, loop, times, recs, meta) -> Trajectory:
        from formationkit import __version__
        from formationkit.errors import FormationError

        data = {k: np.asarray(v) for k, v in recs.items()}
        variables = loop.variables()
        undeclared = sorted(set(data) - set(variables))
        if undeclared:
            raise FormationError(
                f"law {loop.law.name!r} records {undeclared[0]!r}, which neither it nor its "
                f"plant declares in variables (dims, units, long name)",
                field="variables",
            )
        dims = {name: variables[name].dims for name in data}
        coords = {
            "agent": list(range(1, loop.n_agents + 1)),
            "axis": list(AXES[: loop.plant.dim]),
        }
        if loop.plant.input.names:
            coords["input"] = list(loop.plant.input.names)
        coords.update(loop.plant.coords())
        if loop.constraint_edges:
            coords["edge"] = [f"{i}-{j}" for i, j in loop.constraint_edges]
        if loop.sensor.edges:
            coords["sensing_edge"] = [f"{i}-{j}" for i, j in loop.sensor.edges]
        if loop.reference is not None:
            coords["tracked_agent"] = list(loop.tracked)
        attrs = {"formationkit_version": __version__, "scenario": "", **meta}
        return cls(np.asarray(times, dtype=float), data, dims, coords, attrs, variables)

    def __getitem__(self, name: str) -> np.ndarray:
        return self.data[name]

    def to_dataset(self) -> xr.Dataset:
        """The labelled dataset of the result contract, ``units`` and ``long_name`` on each
        declared variable (:func:`formationkit.variables.annotate`)."""
        from formationkit.variables import annotate

        variables = {name: (("time", *self.dims[name]), arr) for name, arr in self.data.items()}
        used = {d for dims in self.dims.values() for d in dims}
        coords = {"time": self.time, **{k: v for k, v in self.coords.items() if k in used}}
        ds = xr.Dataset(variables, coords=coords, attrs=_netcdf_attrs(self.attrs))
        return annotate(ds, self.variables)


def _netcdf_attrs(attrs: dict) -> dict:
    out = {}
    for key, value in attrs.items():
        if isinstance(value, bool):
            out[key] = int(value)
        elif isinstance(value, (int, float, str)):
            out[key] = value
        elif value is None:
            out[key] = ""
        else:
            out[key] = str(value)
    return out


def estimating_agents(ds: xr.Dataset) -> xr.Dataset:
    """``ds`` restricted to the agents whose input applies their estimates.

    An adaptive law records ``uses_estimate`` (1 or 0 per agent, constant over
    time); results without it are returned whole.
    """
    if "uses_estimate" not in ds:
        return ds
    return ds.isel(agent=ds["uses_estimate"].isel(time=0).values > 0)


def save_dataset(ds: xr.Dataset, path: str | os.PathLike) -> Path:
    """Write ``ds`` to NetCDF at ``path`` atomically (temporary name in its folder, then rename)."""
    with atomic_target(path) as tmp:
        ds.to_netcdf(tmp, engine="h5netcdf")
    return Path(path)


def load_dataset(path: str | os.PathLike) -> xr.Dataset:
    """Read a result written by :func:`save_dataset` into memory."""
    with xr.open_dataset(path, engine="h5netcdf") as ds:
        return ds.load()
