"""Every tutorial under docs/tutorials runs as written: each code block, in order.

A block with a title (```python title="law.py"```) is a file the reader writes: it is
written into a fresh folder, with ``--8<-- "path"`` lines replaced by that file of the
repository (as the docs site includes it). A ``python`` block without a title runs in one
namespace per tutorial; each line of a ``sh`` block runs as a command, ``formationkit``
being this environment's, and must exit 0. Blocks of other languages are shown only.
``own-law`` runs in tests/test_plugin_package.py, which checks what its commands write.
"""

from __future__ import annotations

import os
import re
import shlex
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
TUTORIALS = sorted((ROOT / "docs" / "tutorials").glob("*.md"))
FENCE = re.compile(r'^```(\w+)(?: title="([^"]+)")?\n(.*?)^```$', re.S | re.M)
SNIPPET = re.compile(r'^--8<-- "([^"]+)"$', re.M)


def blocks(text: str) -> list[tuple[str, str | None, str]]:
    """``(language, title or None, body)`` of each fenced block, snippets included."""
    out = []
    for lang, title, body in FENCE.findall(text):
        body = SNIPPET.sub(lambda m: (ROOT / m.group(1)).read_text().rstrip("\n"), body)
        out.append((lang, title or None, body))
    return out


def test_snippets_name_files_of_the_repository():
    for path in TUTORIALS:
        for name in SNIPPET.findall(path.read_text()):
            assert (ROOT / name).is_file(), (path.name, name)


def run_tutorial(path: Path, folder: Path) -> dict[str, str]:
    """Run every block of the tutorial ``path`` in ``folder`` (the working directory), in
    order; the standard output of each ``sh`` line, by line. Each command must exit 0
    without a traceback."""
    namespace: dict = {"__name__": f"tutorial_{path.stem}"}
    formationkit = [sys.executable, "-m", "formationkit.cli"]
    ran, printed = 0, {}
    for k, (lang, title, body) in enumerate(blocks(path.read_text())):
        if title is not None:
            (folder / title).write_text(body)
        elif lang == "python":
            exec(compile(body, f"{path.name} block {k + 1}", "exec"), namespace)
            ran += 1
        elif lang == "sh":
            for line in body.splitlines():
                if not line.strip() or line.lstrip().startswith("#"):
                    continue
                args = shlex.split(line)
                if args[0] == "formationkit":
                    args = formationkit + args[1:]
                done = subprocess.run(
                    args, cwd=folder, capture_output=True, text=True, env=dict(os.environ)
                )
                assert done.returncode == 0, f"{path.name}: {line}\n{done.stderr[-1500:]}"
                assert "Traceback" not in done.stderr, line
                printed[line] = done.stdout
                ran += 1
    assert ran >= 3, f"{path.name} has too few runnable blocks"
    return printed


RUN_HERE = [p for p in TUTORIALS if p.stem != "own-law"]
"""The tutorials but own-law, which tests/test_plugin_package.py runs and checks what its
commands write."""


@pytest.mark.slow
@pytest.mark.parametrize("path", RUN_HERE, ids=[p.stem for p in RUN_HERE])
def test_tutorial_runs(path, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    run_tutorial(path, tmp_path)
