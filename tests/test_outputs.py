"""Output places keep their word: checked before the run, a run's folder written whole.

Each case runs the real command (through ``main``, or a process for the kill) and checks
what is on disk afterwards, not what the code says it did.
"""

from __future__ import annotations

import errno
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import pytest

from formationkit.outputs import output_folder
from tests.test_cli import assert_refused, cli

SHORT = ["--set", "simulation.duration=1"]


def _snapshot(folder: Path) -> dict:
    return {p.name: (p.stat().st_size, p.stat().st_mtime_ns) for p in folder.iterdir()}


def _leftovers(parent: Path, name: str) -> list[str]:
    return sorted(p.name for p in parent.iterdir() if p.name.startswith(f".{name}."))


def test_a_run_into_a_folder_holding_a_run_is_refused_and_leaves_it_as_it_was(
    monkeypatch, capsys, tmp_path
):
    out = tmp_path / "out"
    code, stdout, _ = cli(monkeypatch, capsys, "run", "fig3.6", *SHORT, "--out", out)
    assert code == 0 and (out / "result.nc").is_file()
    (out / "anim.gif").write_bytes(b"an earlier run's animation")
    before = _snapshot(out)
    code, _, stderr = cli(monkeypatch, capsys, "run", "fig3.6", *SHORT, "--out", out)
    assert code == 2 and stderr.count("\n") == 1 and "--out" in stderr and "--force" in stderr
    assert _snapshot(out) == before
    assert _leftovers(tmp_path, "out") == []


def test_force_replaces_the_folder_whole(monkeypatch, capsys, tmp_path):
    out = tmp_path / "out"
    cli(monkeypatch, capsys, "run", "fig3.6", *SHORT, "--out", out)
    (out / "anim.gif").write_bytes(b"stale")
    code, stdout, _ = cli(
        monkeypatch, capsys, "run", "fig3.6", "--set", "simulation.duration=2", "--out", out,
        "--force",
    )  # fmt: skip
    assert code == 0
    assert not (out / "anim.gif").exists()  # never two runs in one folder
    assert sorted(p.name for p in out.iterdir()) == sorted(
        Path(line).name for line in stdout.split()
    )
    from formationkit.sim.trajectory import load_dataset

    assert float(load_dataset(out / "result.nc").time[-1]) == 2.0  # the new run's
    assert _leftovers(tmp_path, "out") == []


@pytest.mark.parametrize(
    ("make", "words"),
    [
        (lambda d: (d / "file").write_text("x") and d / "file", ["is a file"]),
        (lambda d: (d / "file").write_text("x") and d / "file" / "sub", ["is under", "file"]),
        (lambda d: "", ["must name a place"]),
        (lambda d: ".", ["current folder"]),
        (lambda d: (d / "r" / "result.nc").mkdir(parents=True) or d / "r", ["holds files"]),
    ],
    ids=["a file", "under a file", "empty", "the current folder", "a result.nc folder"],
)
def test_an_output_place_that_cannot_take_a_run_is_refused_before_it_runs(
    monkeypatch, capsys, tmp_path, make, words
):
    monkeypatch.chdir(tmp_path)
    out = make(tmp_path)
    before = sorted(p.name for p in tmp_path.rglob("*"))
    code, _, stderr = cli(monkeypatch, capsys, "run", "fig3.6", "--out", out, "--force")
    assert code == 2 and "Traceback" not in stderr, stderr
    assert stderr.strip().count("\n") == 0 and all(w in stderr for w in ["--out", *words])
    assert sorted(p.name for p in tmp_path.rglob("*")) == before  # nothing written


def test_force_never_replaces_a_folder_of_other_files(monkeypatch, capsys, tmp_path):
    out = tmp_path / "mine"
    out.mkdir()
    (out / "notes.txt").write_text("a user's own file")
    code, _, stderr = cli(monkeypatch, capsys, "run", "fig3.6", *SHORT, "--out", out, "--force")
    assert code == 2 and "not a formationkit result" in stderr
    assert (out / "notes.txt").read_text() == "a user's own file"


def test_a_read_only_place_is_named(monkeypatch, capsys, tmp_path):
    def read_only(*args, **kwargs):
        raise OSError(errno.EROFS, os.strerror(errno.EROFS))

    monkeypatch.setattr(tempfile, "mkstemp", read_only)
    code, _, stderr = cli(monkeypatch, capsys, "run", "fig3.6", *SHORT, "--out", tmp_path / "o")
    assert code == 2 and "cannot write in" in stderr and "Read-only file system" in stderr


def test_a_run_that_blows_up_writes_no_folder(monkeypatch, capsys, tmp_path):
    out = tmp_path / "out"
    gains = "law.gains=[5000, 5000, 5000, 5000, 5000]"
    args = ["--set", gains, "--set", "simulation.method=euler"]
    code, _, stderr = cli(monkeypatch, capsys, "run", "fig3.6", *args, "--out", out)
    assert code == 1 and "blew up" in stderr and "plant.position" in stderr
    assert not out.exists() and _leftovers(tmp_path, "out") == []


def test_a_killed_run_leaves_no_folder_and_the_next_run_clears_its_staging(tmp_path):
    """SIGKILL while the run writes: no half folder at DIR; the next run removes the stale
    staging folder and writes DIR whole; no process is left running."""
    out = tmp_path / "out"
    cmd = [sys.executable, "-m", "formationkit.cli", "run", "fig3.6", "--out", str(out)]
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        deadline = time.monotonic() + 120
        while not _leftovers(tmp_path, "out") and time.monotonic() < deadline:
            time.sleep(0.02)
        assert _leftovers(tmp_path, "out"), "the run never staged its folder"
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == -signal.SIGKILL
    assert not out.exists()
    stale = _leftovers(tmp_path, "out")
    assert stale and all(".partial-" in name for name in stale)
    done = subprocess.run([*cmd[:-2], "--set", "simulation.duration=1", "--out", str(out)],
                          capture_output=True, text=True, timeout=300)  # fmt: skip
    assert done.returncode == 0, done.stderr
    assert (out / "result.nc").is_file() and _leftovers(tmp_path, "out") == []


def test_output_folder_leaves_the_place_as_it_was_on_an_error(tmp_path):
    out = tmp_path / "out"
    with pytest.raises(RuntimeError), output_folder(out) as stage:
        (stage / "result.nc").write_text("half")
        raise RuntimeError("the run failed")
    assert not out.exists() and list(tmp_path.iterdir()) == []


@pytest.mark.parametrize(
    ("args", "words"),
    [
        (["--duration", "1"], ["--transient", "shorter than --duration"]),
        (["--dt", "0"], ["--dt", "> 0"]),
        (["--duration", "-1"], ["--duration", "> 0"]),
        (["--agents", "1000000"], ["--agents", "3..10000"]),
        (["--tolerance", "nan"], ["--tolerance"]),
    ],
)
def test_compare_options_are_named(monkeypatch, capsys, tmp_path, args, words):
    out = tmp_path / "cmp"
    code, _, stderr = cli(monkeypatch, capsys, "compare", "--out", out, *args)
    assert_refused(code, stderr, words, out)


def test_animate_to_a_folder_and_sweep_into_a_file_are_refused(monkeypatch, capsys, tmp_path):
    run = tmp_path / "run"
    cli(monkeypatch, capsys, "run", "fig3.6", *SHORT, "--out", run)
    code, _, stderr = cli(monkeypatch, capsys, "animate", run / "result.nc", "--out", run)
    assert code == 2 and "is a folder" in stderr and "--out" in stderr
    target = tmp_path / "afile"
    target.write_text("x")
    sweep = Path(__file__).resolve().parents[1] / "examples" / "sweeps"
    first = sorted(sweep.glob("*.toml"))[0]
    code, _, stderr = cli(monkeypatch, capsys, "sweep", first, "--out", target, "--workers", "0")
    assert code == 2 and "is a file" in stderr and target.read_text() == "x"
    code, _, stderr = cli(monkeypatch, capsys, "report", tmp_path / "missing")
    assert code == 2 and "not a results folder" in stderr
