"""Bad input to the chapter-5 scenarios: one line naming the field, exit status 2, nothing written.

Each case breaks one thing Problem 5.1.1 or the thesis's assumptions forbid: stations that do
not fix a point (collinear in 2D, coplanar in 3D), target distances of the wrong length,
negative, or that no point can have, estimator settings outside (5.15)-(5.16), initial
estimates outside the ball R, an f breaking Assumption 5.4.1, an H breaking (5.37)-(5.39).
"""

from __future__ import annotations

from importlib import resources

import pytest

from tests.test_cli import assert_refused, assert_run_refused, cli

CASES = [
    # (scenario, --set values, words the one line must contain)
    ("fig5.4", ["world.stations=[[0,0],[1,1],[3,3]]"], ["world.stations", "collinear", "1, 2, 3"]),
    ("fig5.4", ["world.stations=[[2,0],[10,0]]"], ["world.stations", "more than 2"]),
    ("fig5.4", ["world.stations=[[2,0],[2,0],[6,6]]"], ["world.stations", "1 and 2", "one point"]),
    (
        "ch5-3d",
        ["world.stations=[[0,0,0],[10,0,0],[0,10,0],[3,3,0]]"],
        ["world.stations", "coplanar", "1, 2, 3, 4"],
    ),
    ("fig5.4", ["world.stations=[[2,0,1],[10,0,1],[6,6,1]]"], ["world.stations[0]", "dimension 2"]),
    ("fig5.4", ["law.target_distances=[[1,2,3]]"], ["law.target_distances", "exactly one", "both"]),
    ("fig5.4", ["law.target_points=[[8,2,1]]"], ["law.target_points", "[2]"]),
    ("fig5.4", ["law.rho0=200"], ["law.rho0", "(rho_min, rho_max]"]),
    ("fig5.4", ["law.rho0=0.0001"], ["law.rho0", "(rho_min, rho_max]"]),
    ("fig5.4", ["law.rho_min=20"], ["law.rho0", "(rho_min, rho_max]"]),
    ("fig5.4", ["law.beta=0"], ["law.beta", "> 0"]),
    ("fig5.4", ["law.beta=-1"], ["law.beta", "> 0"]),
    ("fig5.4", ["law.R=1"], ["law.R", "smaller than", "theta_hat(0)"]),
    ("fig5.4", ['law.dither="2*tanh(x)"'], ["law.dither", "Assumption 5.4.1", "> x"]),
    ("fig5.4", ['law.dither="tanh(x) + 1"'], ["law.dither", "f(0) = 1"]),
    ("fig5.4", ['law.dither="tanh(t)"'], ["law.dither", "'t'"]),
    ("fig5.4", ["law.h=0"], ["law.h", "nonzero"]),
    ("ch5-3d", ["law.h=[1, 0]"], ["law.h", "nonzero"]),
    ("fig5.4", ["law.rho=0"], ["law.rho", "> 0"]),
    ("ch5-3d", ["law.h=1"], ["law.h", "3D", "[h1, h2]"]),
    ("fig5.4", ["law.h=[1, 2]"], ["law.h", "2D", "one scalar"]),
    ("fig5.4", ["law.sigma_a0=[0, 0]"], ["law.sigma_a0", "nonzero"]),
    ("fig5.4", ["law.sigma_a0=[[2, 0], [0, 0]]"], ["law.sigma_a0", "nonzero"]),
    ("fig5.4", ["law.sigma_a0=[1, 0, 0]"], ["law.sigma_a0", "shape"]),
    ("fig5.4", ["law.station_guess=[[2,3],[2,3]]"], ["law.station_guess", "shape"]),
    ("fig5.4", ["law.kappa=0"], ["law.kappa", "> 0"]),
    ("fig5.4", ["law.alpha=-1"], ["law.alpha", "> 0"]),
    ("fig5.4", ["law.form=implicit"], ["law.form", "information"]),
    ("fig5.4", ["law.eps_A=0"], ["law.eps_A", "> 0"]),
    ("fig5.4", ["law.parametrisation=polar"], ["law.parametrisation", "relative"]),
    ("fig5.4", ["law.filter_start=late"], ["law.filter_start", "rest"]),
    ("fig5.4", ["initial.positions=[[1, 2, 3]]"], ["initial.positions[0]", "dimension 2"]),
    ("fig5.4", ["world.station_velocity=[1, 0, 0]"], ["world.station_velocity", "dimension 2"]),
    ("fig5.4", ["sensing.dropout.station_range=1"], ["sensing.dropout.station_range", "< 1"]),
    ("fig5.4", ["sensing.noise.distance=0.1"], ["sensing.noise.distance", "does not measure"]),
    (
        "fig5.4",
        ["sensing.noise.station_range=0.1", "simulation.method=adaptive"],
        ["simulation.method", "noise-free"],
    ),
    ("fig5.4", ["formation.edges=[[1, 2]]"], ["formation", "takes no [formation]"]),
    ("fig3.6", ["world.stations=[[0,0],[1,0],[0,1]]"], ["world", "takes no [world]"]),
]


@pytest.mark.parametrize("case", CASES, ids=[f"{c[0]}:{c[1][0].split('=')[0]}" for c in CASES])
def test_bad_chapter5_setting(case, tmp_path, monkeypatch, capsys):
    assert_run_refused(monkeypatch, capsys, tmp_path, *case)


def _fig54_with_distances(tmp_path, distances: str):
    text = (resources.files("formationkit.scenarios") / "thesis" / "fig5.4.toml").read_text()
    old = "target_points = [[8, 2]]"
    assert old in text
    path = tmp_path / "case.toml"
    path.write_text(text.replace(old, f"target_distances = {distances}"))
    return path


@pytest.mark.parametrize(
    ("distances", "words"),
    [
        ("[[6.3246, 2.8284]]", ["law.target_distances[0]", "one distance per station"]),
        ("[[6.3246, -2.8284, 4.4721]]", ["law.target_distances[0][1]", ">= 0"]),
        ("[[1, 1, 20]]", ["law.target_distances[0]", "triangle inequality", "stations"]),
        ("[[6.3246, 2.8284, 4.4721], [1, 2, 3]]", ["law.target_distances", "one list"]),
    ],
)
def test_bad_target_distances(tmp_path, monkeypatch, capsys, distances, words):
    path = _fig54_with_distances(tmp_path, distances)
    out = tmp_path / "out"
    code, _, stderr = cli(monkeypatch, capsys, "run", path, "--out", out)
    assert_refused(code, stderr, words, out)


def test_neither_target_is_refused_by_the_params(tmp_path, monkeypatch, capsys):
    """No target_points and no target_distances: the Params refuse it, naming the field."""
    path = _fig54_with_distances(tmp_path, "[[6.32456, 2.82843, 4.47214]]")
    path.write_text(
        path.read_text().replace("target_distances = [[6.32456, 2.82843, 4.47214]]", "")
    )
    out = tmp_path / "out"
    code, _, stderr = cli(monkeypatch, capsys, "run", path, "--out", out)
    assert_refused(code, stderr, ["law.target_distances", "exactly one", "neither"], out)


def test_target_distances_equal_to_the_points_run(tmp_path, monkeypatch, capsys):
    """The thesis's d* of Case 1 (4 decimals) name a point: the scenario builds and runs."""
    path = _fig54_with_distances(tmp_path, "[[6.32456, 2.82843, 4.47214]]")
    out = tmp_path / "out"
    code, stdout, stderr = cli(
        monkeypatch, capsys, "run", path, "--set", "simulation.duration=1", "--out", out
    )
    assert code == 0, stderr
    assert (out / "result.nc").exists()
