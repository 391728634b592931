"""``formationkit compare``: every chapter-3 law on one formation, checked against closed forms."""

from __future__ import annotations

import csv
import io
import sys

import numpy as np
import pytest

from formationkit.analysis.compare import _time_to_shape, compare_laws, to_csv, to_markdown
from formationkit.cli import main
from formationkit.control.regulation import regulation_chain
from formationkit.control.setup import FormationSpec
from formationkit.errors import FormationError

FIG35 = FormationSpec(
    ((2, 1), (3, 1), (3, 2), (4, 2), (4, 3), (5, 3), (5, 4)),
    np.array([[0, 0], [-1, 1], [-1, 0], [-2, 1], [-2, 0]], dtype=float),
)
VELOCITY = np.array([0.5, 0.25])


@pytest.fixture(scope="module")
def fig35_rows():
    result = compare_laws(FIG35, VELOCITY, duration=20.0, transient=10.0, seed=3)
    return {r.law: r for r in result.rows}, result.datasets


def regulation_steady_shape_error(spec: FormationSpec, velocity, k: float) -> float:
    """Steady state of u = K zeta (3.24) under a ramp: every agent lags its chain leader by v/k.

    The leader lags p_1*(t) by v/k; follower i with chain leader j keeps
    zeta_i = v/k, i.e. p_i = p_j - r_ji* - v/k. Hand-derived, independent of the law's code.
    """
    chain = regulation_chain(spec.edges)
    lag = {1: velocity / k}
    for agent in sorted(chain):  # in the thesis's numbering leaders come first
        lag[agent] = lag[chain[agent]] + velocity / k
    errors = []
    for i, j in spec.edges:
        r = spec.relative(i, j) - (lag[i] - lag[j])
        errors.append(abs(np.linalg.norm(r) - np.linalg.norm(spec.relative(i, j))))
    return max(errors)


def test_regulation_matches_its_ramp_steady_state(fig35_rows):
    rows, _ = fig35_rows
    reg = rows["regulation"]
    assert reg.tracking_max == pytest.approx(np.linalg.norm(VELOCITY) / 2.0, rel=1e-6)
    assert reg.shape_max == pytest.approx(
        regulation_steady_shape_error(FIG35, VELOCITY, 2.0), rel=1e-6
    )
    # every agent approaches the leader's speed from below, none overshoots it
    assert reg.peak_speed == pytest.approx(np.linalg.norm(VELOCITY), rel=1e-9)


def test_virtual_leader_with_feedforward_keeps_the_shape_exactly(fig35_rows):
    rows, _ = fig35_rows
    vl = rows["virtual_leader"]
    assert vl.shape_max < 1e-7 and vl.tracking_max < 1e-9
    # the perturbed start decays as exp(-2 t): within 0.05 of the shape after ln(|e0| / 0.05) / 2
    assert 0.0 < vl.time_to_shape < 3.0


def test_every_law_is_reported_and_the_two_agent_law_left_out_with_its_reason(fig35_rows):
    rows, datasets = fig35_rows
    assert set(rows) == {
        "virtual_leader",
        "cfsfc",
        "hierarchical",
        "sliding_mode",
        "regulation",
        "speed_profile",
        "adaptive_virtual_leader",
        "adaptive_cfsfc",
    }
    assert "no comparison parameters (brunovsky agents)" in rows["adaptive_virtual_leader"].note
    assert np.isnan(rows["speed_profile"].shape_max) and "two-agent" in rows["speed_profile"].note
    assert rows["cfsfc"].plant == "double_integrator" and "velocity" in datasets["cfsfc"]
    for name, ds in datasets.items():
        err = np.abs(ds["distance_error"].values)
        late = ds["time"].values >= 10.0
        assert rows[name].shape_max == pytest.approx(err[late].max())


def test_time_to_shape():
    t = np.arange(6.0)
    err = np.array([[1.0], [0.5], [0.01], [0.2], [0.01], [0.0]])
    assert _time_to_shape(t, err, 0.05) == 4.0
    assert _time_to_shape(t, err, 2.0) == 0.0
    assert _time_to_shape(t, np.ones((6, 1)), 0.05) == float("inf")


def test_tables(fig35_rows):
    rows, _ = fig35_rows
    ordered = list(rows.values())
    md = to_markdown(ordered, "five agents")
    assert md.count("\n|") == len(ordered) + 2 and "two-agent law" in md  # head, rule, rows
    parsed = list(csv.DictReader(io.StringIO(to_csv(ordered))))
    assert [p["law"] for p in parsed] == [r.law for r in ordered]
    assert (
        float(parsed[[p["law"] for p in parsed].index("regulation")]["shape_max"])
        == rows["regulation"].shape_max
    )


def test_bad_input():
    with pytest.raises(FormationError, match="velocity"):
        compare_laws(FIG35, [1.0, 2.0, 3.0])
    with pytest.raises(FormationError, match="tolerance"):
        compare_laws(FIG35, VELOCITY, tolerance=-1.0)


def run_cli(monkeypatch, capsys, *args):
    monkeypatch.setattr(sys, "argv", ["formationkit", *map(str, args)])
    try:
        main()
        code = 0
    except SystemExit as exc:
        code = exc.code
    return code, capsys.readouterr()


def test_cli_compare_on_a_random_mpf_writes_table_csv_and_figure(tmp_path, monkeypatch, capsys):
    out = tmp_path / "cmp"
    code, cap = run_cli(
        monkeypatch, capsys, "compare", "--agents", 10, "--seed", 2, "--duration", 12, "--out", out
    )
    assert code == 0, cap.err
    assert {p.name for p in out.iterdir()} == {"compare.md", "compare.csv", "compare.png"}
    assert "Henneberg MPF N = 10" in (out / "compare.md").read_text()
    assert (out / "compare.png").stat().st_size > 5000


@pytest.mark.parametrize(
    "args,words",
    [
        (["--agents", 2], "--agents"),
        (["--velocity", "a,b"], "--velocity"),
        (["--velocity", "1,2,3"], "velocity"),
        (["--formation", "nowhere.toml"], "no such scenario file"),
    ],
)
def test_cli_compare_bad_input(args, words, tmp_path, monkeypatch, capsys):
    out = tmp_path / "cmp"
    code, cap = run_cli(monkeypatch, capsys, "compare", "--out", out, *args)
    assert code == 2
    assert (
        words in cap.err and len(cap.err.strip().splitlines()) == 1 and "Traceback" not in cap.err
    )
    assert not out.exists()
