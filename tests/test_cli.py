"""The command line: list, run, graph, reproduce, and a catalogue of malformed scenarios.

Every user mistake must give exit status 2, one line on stderr naming the file
and the field, no traceback and no output file.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from formationkit.cli import main
from formationkit.scenarios import resolve

FIG36 = resolve("fig3.6")[1]


def cli(monkeypatch, capsys, *args):
    """``formationkit ARGS`` through :func:`main`, on a wide console: (code, stdout, stderr)."""
    monkeypatch.setenv("COLUMNS", "250")  # rich tables keep each row on one line
    monkeypatch.setattr(sys, "argv", ["formationkit", *map(str, args)])
    try:
        main()
        code = 0
    except SystemExit as exc:
        code = exc.code if isinstance(exc.code, int) else 1
    out = capsys.readouterr()
    return code, out.out, out.err


def assert_refused(code: int, stderr: str, words, out, source: str | None = None) -> None:
    """A user mistake: exit 2, one line on stderr holding ``words`` (and ``source``), no
    traceback, and nothing written at ``out``."""
    assert code == 2, (code, stderr)
    lines = stderr.strip().splitlines()
    assert len(lines) == 1, stderr
    assert "Traceback" not in stderr
    if source is not None:
        assert source in lines[0]
    for word in words:
        assert word in lines[0], (word, lines[0])
    assert not out.exists()


def assert_run_refused(monkeypatch, capsys, tmp_path, scenario: str, settings, words) -> None:
    """``formationkit run SCENARIO --set ... --out DIR`` is refused (:func:`assert_refused`)."""
    out = tmp_path / "out"
    args = [a for s in settings for a in ("--set", s)]
    code, _, stderr = cli(monkeypatch, capsys, "run", scenario, *args, "--out", out)
    assert_refused(code, stderr, words, out, source=scenario)


def edit(text: str, old: str, new: str) -> str:
    assert old in text, old
    return text.replace(old, new, 1)


SHORT = edit(FIG36, "duration = 50.0", "duration = 1.0")

# (id, scenario text or None for a missing file, extra --set args, words the message must hold)
MALFORMED = [
    ("invalid-toml", SHORT + "\n[law\n", [], ["invalid TOML"]),
    ("missing-field", edit(SHORT, 'name = "regulation"', ""), [], ["law.name", "required"]),
    ("wrong-type", edit(SHORT, "duration = 1.0", 'duration = "long"'), [], ["simulation.duration"]),
    (
        "negative-gain",
        edit(SHORT, "gains = [10, 6, 8, 10, 12]", "gains = [10, 6, -1, 10, 12]"),
        [],
        ["law.gains[2]", "> 0", "-1"],
    ),
    ("unknown-agent", edit(SHORT, "[5, 4]]", "[5, 9]]"), [], ["formation.edges[6]", "agent 9"]),
    (
        "not-an-mpf",
        edit(SHORT, "[[2, 1], [3, 1],", "[[1, 2], [2, 1], [3, 1],"),
        [],
        ["formation.edges", "MPF"],
    ),
    (
        "wrong-dimension",
        edit(SHORT, '["2 + 0.1*t", "2*cos(t)"]', '["2 + 0.1*t", "2*cos(t)", "0"]'),
        [],
        ["reference.leader", "2 components"],
    ),
    (
        "wrong-shape-row",
        edit(SHORT, "[-1, 1], [-1, 0]", "[-1, 1, 0], [-1, 0]"),
        [],
        ["formation.shape[1]", "dimension 2"],
    ),
    ("non-finite", edit(SHORT, "\ndt = 0.005", "\ndt = nan"), [], ["simulation.dt", "finite"]),
    (
        "non-finite-inf",
        edit(SHORT, "gains = [10, 6, 8, 10, 12]", "gains = [10, 6, inf, 10, 12]"),
        [],
        ["law.gains[2]", "finite"],
    ),
    (
        "unknown-law",
        edit(SHORT, 'name = "regulation"', 'name = "magic"'),
        [],
        ["law.name", "magic"],
    ),
    (
        "unknown-plant",
        edit(SHORT, 'model = "single_integrator"', 'model = "hovercraft"'),
        [],
        ["plant.model", "hovercraft"],
    ),
    (
        "plant-law-mismatch",
        edit(SHORT, 'model = "single_integrator"', 'model = "brunovsky"'),
        [],
        ["plant.model", "brunovsky", "has no adapter from it"],
    ),
    (
        "unsafe-expression",
        edit(SHORT, '"2*cos(t)"', "\"__import__('os').system('echo pwned')\""),
        [],
        ["reference.leader[1]", "__import__"],
    ),
    (
        "unknown-expression-name",
        edit(SHORT, '"2*cos(t)"', '"2*cosh(t) + x"'),
        [],
        ["reference.leader[1]", "x"],
    ),
    ("unknown-set-key", SHORT, ["--set", "simulation.dtt=0.1"], ["simulation.dtt", "unknown key"]),
    ("bad-set-value", SHORT, ["--set", "law.gains=[1, 2]"], ["law.gains", "5 gains"]),
    ("unknown-field", SHORT + "\n[extra]\nfoo = 1\n", [], ["extra", "unknown field"]),
    (
        "save-dt-not-multiple",
        edit(SHORT, "save_dt = 0.05", "save_dt = 0.0123"),
        [],
        ["save_dt", "multiple"],
    ),
    ("missing-file", None, [], ["no such scenario file"]),
    (
        "misspelled-field",
        edit(SHORT, "gains = [", "gain = ["),
        [],
        ["law.gain", "unknown field", "did you mean 'gains'", "missing: law.gains"],
    ),
    (
        "misspelled-set-key",
        SHORT,
        ["--set", "simulation.durration=3"],
        ["simulation.durration", "did you mean 'simulation.duration'"],
    ),
    (
        "bool-for-a-number",
        edit(SHORT, "gains = [10, 6,", "gains = [true, 6,"),
        [],
        ["law.gains[0]", "must be a number", "True"],
    ),
    (
        "string-for-a-number",
        edit(SHORT, "duration = 1.0", 'duration = "1.0"'),
        [],
        ["simulation.duration", "must be a number", "'1.0'"],
    ),
    ("float-for-an-int", edit(SHORT, "seed = 0", "seed = 1.5"), [], ["seed", "an integer", "1.5"]),
    ("date-for-a-number", edit(SHORT, "seed = 0", "seed = 1979-05-27"), [], ["seed", "1979"]),
    (
        "short-shape",
        edit(SHORT, "[-2, 1], [-2, 0]]", "]"),
        [],
        ["formation.shape", "has 3 agents", "agent 4"],
    ),
    (
        "deeply-nested-toml",
        edit(SHORT, "gains = [10, 6, 8, 10, 12]", "gains = " + "[" * 3000 + "]" * 3000),
        [],
        ["nested too deeply"],
    ),
    (
        "deeply-nested-set",
        SHORT,
        ["--set", "law.gains=" + "[" * 3000 + "]" * 3000],
        ["law.gains", "nested too deeply"],
    ),
    ("tiny-step", SHORT, ["--set", "simulation.dt=1e-300"], ["simulation.dt", "steps", "larger"]),
    (
        "records-past-memory",
        SHORT,
        ["--set", "simulation.duration=1e9"],
        ["simulation.save_dt", "GiB", "record less often"],
    ),
    (
        "reference-infinite-at-start",
        edit(SHORT, '"2 + 0.1*t"', '"1/t"'),
        [],
        ["reference.leader[0]", "'1/t'", "inf at t = 0"],
    ),
    (
        "reference-rate-infinite-at-start",
        edit(SHORT, '"2*cos(t)"', '"sqrt(t)"'),
        [],
        ["reference.leader[1]", "rate is inf"],
    ),
    (
        "headings-on-single-integrators",
        SHORT,
        ["--set", "initial.headings=[0, 0, 0, 0, 0]"],
        ["initial.headings", "no heading"],
    ),
]


@pytest.mark.parametrize("case", MALFORMED, ids=[c[0] for c in MALFORMED])
def test_malformed_scenario(case, tmp_path, monkeypatch, capsys):
    name, text, extra, words = case
    path = tmp_path / "bad.toml"
    if text is not None:
        path.write_text(text)
    out = tmp_path / "out"
    code, stdout, stderr = cli(monkeypatch, capsys, "run", path, "--out", out, *extra)
    assert code == 2, (code, stderr)
    lines = stderr.strip().splitlines()
    assert len(lines) == 1, stderr
    assert "Traceback" not in stderr
    assert str(path) in lines[0] or "bad.toml" in lines[0]
    for word in words:
        assert word in lines[0], (word, lines[0])
    assert not out.exists()


def test_catalogue_covers_at_least_twelve_cases():
    assert len(MALFORMED) >= 12


def test_list_names_fig36(monkeypatch, capsys):
    code, stdout, _ = cli(monkeypatch, capsys, "list")
    assert code == 0
    assert "fig3.6" in stdout and "Fig. 3.6" in stdout and "Fig. 3.7" in stdout
    solvers = stdout[stdout.index("solvers") :]
    for name in ("euler", "rk4", "adaptive"):
        assert name in solvers


def test_graph_report_of_fig35(monkeypatch, capsys):
    code, stdout, _ = cli(monkeypatch, capsys, "graph", "fig3.6")
    assert code == 0
    for word in ("acyclic MPF", "leader", "first follower", "minimally persistent"):
        assert word in stdout
    assert "follows 2, 3" in stdout  # agent 4's leaders


def test_graph_report_of_a_cyclic_graph(tmp_path, monkeypatch, capsys):
    f = tmp_path / "cyc.toml"
    f.write_text("[formation]\nedges = [[1, 2], [2, 3], [3, 1]]\n")
    code, stdout, _ = cli(monkeypatch, capsys, "graph", f)
    assert code == 0
    assert "cycle" in stdout


def test_run_with_override_writes_the_result(tmp_path, monkeypatch, capsys):
    from formationkit.sim import load_dataset

    out = tmp_path / "run"
    code, stdout, stderr = cli(
        monkeypatch, capsys, "run", "fig3.6", "--out", out, "--set", "simulation.duration=2.0"
    )
    assert code == 0, stderr
    ds = load_dataset(out / "result.nc")
    assert float(ds["time"].values[-1]) == pytest.approx(2.0)
    assert ds.attrs["overrides"] == "simulation.duration=2.0"
    assert "gains = [10, 6, 8, 10, 12]" in ds.attrs["scenario"]
    assert ds.attrs["integrator"] == "rk4" and ds.attrs["dt"] == 0.005 and ds.attrs["seed"] == 0
    assert set(ds["position"].dims) == {"time", "agent", "axis"}
    assert list(ds["agent"].values) == [1, 2, 3, 4, 5]
    assert list(ds["edge"].values) == ["2-1", "3-1", "3-2", "4-2", "4-3", "5-3", "5-4"]
    p = ds["position"].values
    d = np.linalg.norm(p[:, 1] - p[:, 0], axis=-1) - np.sqrt(2)
    np.testing.assert_allclose(ds["distance_error"].sel(edge="2-1").values, d, atol=1e-12)
    for name in ("paths.png", "zeta.png", "distance_error.png"):
        assert (out / name).stat().st_size > 1000


def test_blow_up_exits_1_and_writes_nothing(tmp_path, monkeypatch, capsys):
    out = tmp_path / "run"
    code, _, stderr = cli(
        monkeypatch,
        capsys,
        "run",
        "fig3.6",
        "--out",
        out,
        "--set",
        "law.gains=[1e3, 1e3, 1e3, 1e3, 1e3]",
        "--set",
        "simulation.dt=0.5",
        "--set",
        "simulation.save_dt=0.5",
    )
    assert code == 1
    assert (
        "blew up" in stderr and "Traceback" not in stderr and len(stderr.strip().splitlines()) == 1
    )
    assert not out.exists()


@pytest.mark.slow
def test_console_script_end_to_end(tmp_path):
    exe = Path(sys.executable).parent / "formationkit"
    bad = tmp_path / "bad.toml"
    bad.write_text(edit(SHORT, "gains = [10, 6, 8, 10, 12]", "gains = [10, 6, -1, 10, 12]"))
    proc = subprocess.run(
        [str(exe), "run", str(bad), "--out", str(tmp_path / "o")], capture_output=True, text=True
    )
    assert proc.returncode == 2
    assert proc.stderr.strip() == f"formationkit: {bad}: law.gains[2]: must be > 0, got -1"
    assert not (tmp_path / "o").exists()


@pytest.mark.parametrize(
    "args, words",
    [
        (["run", "--bogus"], ["No such option", "--bogus"]),
        (["run"], ["Missing argument"]),
        (["nocmd"], ["No such command"]),
    ],
)
def test_usage_errors_exit_2_without_a_traceback(args, words, monkeypatch, capsys):
    code, _, stderr = cli(monkeypatch, capsys, *args)
    assert code == 2, stderr
    assert "Traceback" not in stderr
    for word in words:
        assert word in stderr
