"""A user's law through every command: from a file (``--plugin``) and as an installed package.

From a file: the own-law tutorial runs as written (``run``, ``show``, ``animate``, ``report``,
``compare`` and a ``sweep`` on two workers, each with ``--plugin``), and what its commands
wrote is checked here.

``examples/plugin`` is a minimal package whose entry point registers the same law. It is
installed into a temporary virtual environment (which sees formationkit and its dependencies
through a ``.pth`` file, nothing downloaded), and its law is run there through ``run``,
``sweep`` (in worker processes), ``show`` and ``compare`` without ``--plugin``. (``animate``
and ``report`` find a law by its name in the same registry as ``show``.)
"""

from __future__ import annotations

import csv
import shutil
import site
import subprocess
import sys
import sysconfig
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
PLUGIN = ROOT / "examples" / "plugin"
LAW_FILE = PLUGIN / "src" / "formationkit_gradient" / "law.py"

pytestmark = pytest.mark.slow


def _cli(python: str, *args: str, cwd: Path) -> subprocess.CompletedProcess:
    return subprocess.run(
        [python, "-m", "formationkit.cli", *args],
        cwd=cwd,
        capture_output=True,
        text=True,
        timeout=600,
    )


def _ok(done: subprocess.CompletedProcess) -> str:
    assert done.returncode == 0, done.stderr[-2000:]
    assert "Traceback" not in done.stderr
    return done.stdout


def _final_shape_errors(summary: Path) -> dict[float, float]:
    with summary.open() as f:
        rows = list(csv.DictReader(f))
    return {float(r["law.gain"]): float(r["final_shape_error"]) for r in rows}


def test_plugin_file_through_run_sweep_show_animate_report_compare(tmp_path, monkeypatch, capsys):
    """The own-law tutorial (docs/tutorials/own-law.md), every block as written, and what its
    commands wrote: the same law file through every command with ``--plugin``."""
    from tests.test_cli import cli
    from tests.test_tutorials import run_tutorial

    monkeypatch.chdir(tmp_path)
    # without --plugin, refused: in this process, which has loaded no plugin file yet
    shutil.copy(PLUGIN / "hexagon.toml", tmp_path / "hexagon.toml")
    code, _, stderr = cli(monkeypatch, capsys, "run", "hexagon.toml", "--out", "runs/x")
    assert code == 2 and "Traceback" not in stderr
    assert "law.name: unknown law 'distance_gradient'" in stderr
    assert not (tmp_path / "runs").exists()
    printed = run_tutorial(ROOT / "docs" / "tutorials" / "own-law.md", tmp_path)
    assert (tmp_path / "law.py").read_text() == LAW_FILE.read_text()
    assert {p.name for p in (tmp_path / "runs" / "hexagon").iterdir()} == {
        "result.nc",
        "paths.png",
        "distance_error.png",
    }
    shown = next(out for line, out in printed.items() if line.startswith("formationkit show"))
    assert "squared_error" in shown and "m^2" in shown
    errors = _final_shape_errors(tmp_path / "gains" / "summary.csv")
    assert sorted(errors) == [0.25, 0.5, 1.0, 2.0, 4.0]
    # a larger gain settles faster: the final shape error falls with k
    values = [errors[k] for k in sorted(errors)]
    assert all(a > b for a, b in zip(values, values[1:], strict=False)), values
    assert (tmp_path / "hexagon.gif").stat().st_size > 1000
    assert "hexagon" in (tmp_path / "runs" / "index.html").read_text()
    compared = next(out for line, out in printed.items() if "compare" in line.split()[:2])
    assert "| distance_gradient | single_integrator |" in compared and "| regulation |" in compared


def _temporary_venv(tmp_path: Path) -> str:
    """A venv that sees this environment's packages (formationkit, hatchling) via a .pth."""
    venv = tmp_path / "venv"
    subprocess.run([sys.executable, "-m", "venv", "--without-pip", str(venv)], check=True)
    python = str(venv / "bin" / "python")
    target = subprocess.run(
        [python, "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
        capture_output=True,
        text=True,
        check=True,
    ).stdout.strip()
    ours = [sysconfig.get_paths()["purelib"], *site.getsitepackages()]
    lines = [f"import site; site.addsitedir({path!r})" for path in dict.fromkeys(ours)]
    Path(target, "formationkit-test-parent.pth").write_text("\n".join(lines) + "\n")
    return python


def test_installed_plugin_package_is_found_by_its_entry_point(tmp_path):
    python = _temporary_venv(tmp_path)
    install = [sys.executable, "-m", "pip", "--python", python, "install", "--quiet"]
    install += ["--no-deps", "--no-build-isolation", "--no-index", str(PLUGIN)]
    done = subprocess.run(install, capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr[-2000:]
    for name in ("hexagon.toml", "hexagon-gains.toml"):
        shutil.copy(PLUGIN / name, tmp_path / name)
    where = subprocess.run(
        [python, "-c", "import formationkit_gradient, formationkit; print(formationkit.__file__)"],
        capture_output=True,
        text=True,
    )
    assert where.returncode == 0 and str(ROOT / "src") in where.stdout, where.stderr
    _ok(_cli(python, "run", "hexagon.toml", "--out", "runs/hexagon", cwd=tmp_path))
    _ok(_cli(python, "sweep", "hexagon-gains.toml", "--out", "sw", "--workers", "2", cwd=tmp_path))
    assert len(_final_shape_errors(tmp_path / "sw" / "summary.csv")) == 5
    assert "squared_error" in _ok(_cli(python, "show", "runs/hexagon", cwd=tmp_path))
    out = _ok(
        _cli(
            python,
            "compare",
            "--law",
            "distance_gradient",
            "--duration",
            "10",
            "--transient",
            "5",
            "--out",
            "cmp",
            cwd=tmp_path,
        )
    )
    row = next(line for line in out.splitlines() if line.startswith("| distance_gradient"))
    cells = [c.strip() for c in row.strip("|").split("|")]
    assert cells[1] == "single_integrator" and np.isfinite(float(cells[2]))
