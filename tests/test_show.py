"""``formationkit show RESULT.nc``: the numbers it prints are the result's, and bad files
are refused with one line and exit status 2."""

from __future__ import annotations

import numpy as np
import pytest
import xarray as xr

from formationkit.runner import run_scenario
from formationkit.scenarios import parse_toml, resolve
from tests.test_cli import cli

FIG36_RUN = ["simulation.duration=8", "outputs.transient=1"]


def table(stdout: str, title: str) -> dict[str, list[str]]:
    """The rows of the printed table titled ``title``: first cell -> the other cells
    (first lines of wrapped rows only)."""
    lines = stdout.splitlines()
    start = next(k for k, line in enumerate(lines) if line.strip() == title)
    rows = {}
    for line in lines[start + 4 :]:  # title, top rule, header, header rule
        if not line.startswith("│"):
            break
        cells = [c.strip() for c in line.strip("│").split("│")]
        if cells[0]:
            rows[cells[0]] = cells[1:]
    return rows


def load(path):
    with xr.open_dataset(path, engine="h5netcdf") as ds:
        return ds.load()


@pytest.fixture(scope="module")
def fig36(tmp_path_factory):
    out = tmp_path_factory.mktemp("fig36")
    run_scenario("fig3.6", out, FIG36_RUN)
    return out / "result.nc"


@pytest.fixture(scope="module")
def fig54(tmp_path_factory):
    out = tmp_path_factory.mktemp("fig54")
    run_scenario("fig5.4", out, ["simulation.duration=1"])
    return out / "result.nc"


def test_final_distance_error_is_the_last_records_largest(monkeypatch, capsys, fig36):
    code, stdout, stderr = cli(monkeypatch, capsys, "show", fig36)
    assert code == 0, stderr
    rows = table(stdout, "final errors (t = 8 s)")
    value, units, over = rows["distance_error"]
    ds = load(fig36)
    expected = np.abs(ds["distance_error"].values[-1]).max()
    assert float(value) == pytest.approx(expected, rel=1e-5)
    assert (units, over) == ("m", "edge")
    # and that is the shape error of the final positions, from the scenario's own shape
    formation = parse_toml(resolve("fig3.6")[1])["formation"]
    p, shape = ds["position"].values[-1], np.asarray(formation["shape"], float)
    gaps = [
        np.linalg.norm(p[i - 1] - p[j - 1]) - np.linalg.norm(shape[i - 1] - shape[j - 1])
        for i, j in formation["edges"]
    ]
    assert float(value) == pytest.approx(np.abs(gaps).max(), rel=1e-5)
    assert float(rows["tracking_error"][0]) == pytest.approx(
        np.abs(ds["tracking_error"].values[-1]).max(), rel=1e-5
    )


def test_dimensions_units_and_run(monkeypatch, capsys, fig36):
    code, stdout, _ = cli(monkeypatch, capsys, "show", fig36)
    assert code == 0
    formation = parse_toml(resolve("fig3.6")[1])["formation"]
    dims = table(stdout, "dimensions")
    assert dims["time"] == [str(round(8 / 0.05) + 1), "0 .. 8 s"]
    assert dims["agent"] == [str(len(formation["shape"])), "1 2 3 4 5"]
    assert dims["axis"] == ["2", "x y"]
    edges = [f"{i}-{j}" for i, j in formation["edges"]]
    assert dims["edge"] == [str(len(edges)), " ".join(edges)]
    variables = table(stdout, "variables")
    assert variables["position"][:2] == ["time, agent, axis", "m"]
    assert variables["control"][1] == "m/s"  # single integrators: u is a velocity (2.1)
    assert variables["distance_error"][:2] == ["time, edge", "m"]
    assert "(3.13)" in variables["zeta"][2]
    run = table(stdout, "run")
    assert run["scenario"] == ["fig3.6"]
    assert run["thesis figures"] == ["Fig. 3.6, Fig. 3.7"]
    assert run["integrator"] == ["rk4"] and run["dt"] == ["0.005 s"] and run["seed"] == ["0"]
    assert run["duration"] == ["8 s, 161 records every 0.05 s"]
    assert run["overrides"] == ["; ".join(FIG36_RUN)]


def test_units_are_saved_in_the_result(fig36):
    ds = load(fig36)
    assert ds["position"].attrs["units"] == "m"
    assert ds["distance_error"].attrs["units"] == "m"
    assert ds["control"].attrs["units"] == "m/s"
    assert "(3.13)" in ds["zeta"].attrs["long_name"]
    assert ds["time"].attrs["units"] == "s" and ds["time"].dtype == float


def test_claims_show_each_verdict(monkeypatch, capsys, fig36):
    from formationkit.analysis import check_claims

    code, stdout, _ = cli(monkeypatch, capsys, "show", fig36)
    assert code == 0
    rows = table(stdout, "claims of fig3.6")
    ds = load(fig36)
    claims = check_claims("fig3.6", ds, 1.0)  # outputs.transient=1, from the overrides
    assert len(claims) == 3
    verdicts = {row[-1] for row in rows.values()}
    assert verdicts <= {"yes", "NO"}
    for c in claims:
        assert rows[c.where][-1] == ("yes" if c.holds else "NO"), c.where
    # Thm 3.5.1: zeta bounded; max |zeta| over the run is well below the check's 10
    assert float(np.abs(ds["zeta"].values).max()) < 1.0
    assert rows["Thm 3.5.1, Fig. 3.7"][-1] == "yes"


def test_station_keeping_shows_station_error(monkeypatch, capsys, fig54):
    code, stdout, stderr = cli(monkeypatch, capsys, "show", fig54.parent)  # the folder works too
    assert code == 0, stderr
    rows = table(stdout, "final errors (t = 1 s)")
    ds = load(fig54)
    truth = ds["station_position"].values[-1]  # (M, n)
    estimate = ds["station_estimate"].values[-1]  # (V, M, n)
    expected = np.linalg.norm(estimate - truth[None], axis=-1).max()
    value, units, over = rows["station_error"]
    assert float(value) == pytest.approx(expected, rel=1e-5)
    assert (units, over) == ("m", "agent, station")
    assert rows["delta"][1] == "m^2"  # theta^T phi - z: squared ranges (5.27)-(5.28)
    # chapter 5's recorded range is the distance d_i, in m (the model squares it inside)
    variables = table(stdout, "variables")
    assert variables["range"][:2] == ["time, agent, station", "m"]
    p = ds["position"].values[-1]  # (V, n)
    d = np.linalg.norm(p[:, None] - truth[None], axis=-1)
    np.testing.assert_allclose(ds["range"].values[-1], d, rtol=1e-9)
    assert table(stdout, "dimensions")["station"] == ["3", "1 2 3"]
    assert "claims of fig5.4" in stdout


def test_show_result_is_usable_without_the_cli(fig36):
    from rich.table import Table

    from formationkit.show import final_errors, load_result, show_result

    ds = load_result(fig36)
    renderables = show_result(ds, str(fig36))
    assert [r.title for r in renderables if isinstance(r, Table)] == [
        "run",
        "dimensions",
        "variables",
        "claims of fig3.6",
        "final errors (t = 8 s)",
    ]
    names = [row[0] for row in final_errors(ds)]
    assert names == ["distance_error", "tracking_error", "zeta"]


def test_a_short_run_says_why_its_claims_are_not_checked(monkeypatch, capsys, tmp_path):
    run_scenario("fig3.6", tmp_path, ["simulation.duration=2"])  # shorter than the transient
    code, stdout, _ = cli(monkeypatch, capsys, "show", tmp_path / "result.nc")
    assert code == 0
    assert "claims of fig3.6: not checked on this result" in stdout
    assert "final errors (t = 2 s)" in stdout


def _not_a_result(path):
    xr.Dataset({"speed": (("time",), np.arange(3.0))}).to_netcdf(path, engine="h5netcdf")


def _empty_time(path):
    xr.Dataset(
        {"position": (("time", "agent", "axis"), np.zeros((0, 3, 2)))},
        coords={"time": np.zeros(0), "agent": [1, 2, 3], "axis": ["x", "y"]},
    ).to_netcdf(path, engine="h5netcdf")


@pytest.mark.parametrize(
    "name,make,words",
    [
        ("missing.nc", None, ["missing.nc", "no such result file"]),
        ("empty.nc", _empty_time, ["empty.nc", "its time axis is empty"]),
        ("notes.nc", lambda p: p.write_text("not a netcdf\n"), ["notes.nc", "not a NetCDF"]),
        ("other.nc", _not_a_result, ["other.nc", "not a formationkit result", "position"]),
        ("folder", lambda p: p.mkdir(), ["folder", "without result.nc"]),
    ],
)
def test_bad_input_is_refused_with_one_line(monkeypatch, capsys, tmp_path, name, make, words):
    path = tmp_path / name
    if make is not None:
        make(path)
    code, stdout, stderr = cli(monkeypatch, capsys, "show", path)
    assert code == 2, (code, stderr)
    lines = stderr.strip().splitlines()
    assert len(lines) == 1, stderr
    assert "Traceback" not in stderr + stdout
    assert lines[0].startswith("formationkit: ")
    for word in words:
        assert word in lines[0], (word, lines[0])


def test_report_of_a_folder_with_an_empty_result_is_one_line(monkeypatch, capsys, tmp_path):
    (tmp_path / "run").mkdir()
    _empty_time(tmp_path / "run" / "result.nc")
    code, stdout, stderr = cli(monkeypatch, capsys, "report", tmp_path)
    assert code == 2 and stderr.count("\n") == 1 and "its time axis is empty" in stderr
    assert not (tmp_path / "index.html").exists()
