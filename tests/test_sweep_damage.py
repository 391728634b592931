"""A damaged sweep store, then the same sweep again: recompute what is damaged, or refuse.

Each case damages a finished store the way an attack on the command line did (chunk files
deleted, random bytes or an empty file in a chunk or a commit flag, garbage in a zarr.json, a
variable or coordinate deleted, the checks themselves damaged) and runs the same
``formationkit sweep`` again. Either the store and summary.csv come back byte for byte those
of an uninterrupted sweep, with one note naming what was damaged, or the sweep is refused in
one line (exit 2) and no summary.csv is left that the store cannot vouch for. A resume of an
intact store reads none of its chunk files for its checks.
"""

from __future__ import annotations

import os
import shutil
import textwrap
from pathlib import Path

import numpy as np
import pytest

from formationkit.sweep import checks
from formationkit.sweep.store import STORE
from tests.test_cli import cli
from tests.test_sweep import store_files

# 6 runs in 3 chunks of 2; the last chunk's runs blow up (k_1 = 2000), so every failure array
# has files and the chunk's metric files are absent (all NaN, Zarr's fill value)
DAMAGE = """
    name = "damage"
    base = "fig3.6"
    set = ["simulation.duration=2", "sensing.noise.own_position=0.01"]
    seeds = [3]
    chunk_size = 2

    [vary]
    "law.gains" = { values = [[10, 6, 8, 10, 12], [4, 4, 4, 4, 4], [2000, 6, 8, 10, 12]] }
    "sensing.noise.relative_position" = { values = [0.01, 0.02] }

    [record]
    variables = ["position"]
    every = 0.5
"""


def _sweep(monkeypatch, capsys, path: Path, out: Path):
    return cli(monkeypatch, capsys, "sweep", path, "--out", out, "--workers", "0")


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    """The sweep file and its uninterrupted store."""
    folder = tmp_path_factory.mktemp("damage")
    path = folder / "damage.toml"
    path.write_text(textwrap.dedent(DAMAGE))
    from formationkit.sweep import run_sweep

    run_sweep(path, folder / "reference", workers=0, quiet=True)
    return path, folder / "reference"


def _garble(path: Path, size: int | None = None) -> None:
    """Random bytes in place of ``path``'s (as many as it had, unless ``size``)."""
    size = path.stat().st_size if size is None else size
    path.write_bytes(np.random.default_rng(7).bytes(size))


def _every_second_chunk_file(store: Path) -> None:
    for k, p in enumerate(sorted(p for p in store.rglob("*") if p.is_file() and "/c/" in str(p))):
        if k % 2:
            p.unlink()


def _same_size_same_mtime(store: Path) -> None:
    target = store / "effort" / "c" / "0"
    st = target.stat()
    _garble(target)
    os.utime(target, ns=(st.st_atime_ns, st.st_mtime_ns))  # only its ctime tells


def _folder_for_file(store: Path) -> None:
    (store / "effort" / "c" / "1").unlink()
    (store / "effort" / "c" / "1").mkdir()


def _stray_file(store: Path) -> None:  # a file where Zarr wrote none (no run of chunk 0 failed)
    shutil.copyfile(store / "fail_time" / "c" / "2", store / "fail_time" / "c" / "0")


# (id, damage, words of the note, chunks recomputed)
REPAIRED = [
    ("rm-metric-chunk", lambda s: (s / "final_shape_error/c/1").unlink(),
     ["final_shape_error/c/1 (missing)"], 1),
    ("rm-trajectory-chunk", lambda s: (s / "position/c/0/0/0/0").unlink(),
     ["position/c/0/0/0/0 (missing)"], 1),
    ("rm-every-second-chunk-file", _every_second_chunk_file,
     ["(damaged or missing: rewritten)", "recomputing 3 chunks"], 3),
    ("random-bytes-in-chunk", lambda s: _garble(s / "effort/c/1"), ["effort/c/1 (changed)"], 1),
    ("empty-failure-chunk", lambda s: _garble(s / "fail_agent/c/2", 0),
     ["fail_agent/c/2 (changed)"], 1),
    ("same-size-bytes-mtime-kept", _same_size_same_mtime, ["effort/c/0 (changed)"], 1),
    ("stray-file", _stray_file, ["fail_time/c/0 (unexpected)"], 1),
    ("folder-for-chunk-file", _folder_for_file, ["effort/c/1 (changed)"], 1),
    ("random-bytes-in-flag", lambda s: _garble(s / "chunk_committed/c/1", 9),
     ["chunk_committed/c/1 (unreadable)"], 1),
    ("empty-flag", lambda s: _garble(s / "chunk_committed/c/0", 0),
     ["chunk_committed/c/0 (unreadable)"], 1),
    ("garbage-array-zarr-json", lambda s: (s / "effort/zarr.json").write_text("{garbage"),
     ["effort/zarr.json (damaged or missing: rewritten)", "nothing to recompute"], 0),
    ("garbage-coordinate-zarr-json", lambda s: (s / "seed/zarr.json").write_text("[]"),
     ["seed/zarr.json (damaged or missing: rewritten)"], 0),
    ("rm-variable", lambda s: shutil.rmtree(s / "effort"),
     ["effort/zarr.json (damaged or missing: rewritten)", "effort/c/0 (missing)"], 2),
    ("rm-coordinate", lambda s: shutil.rmtree(s / "law.gains"),
     ["law.gains/zarr.json (damaged or missing: rewritten)"], 0),
    ("garbage-root-zarr-json", lambda s: _garble(s / "zarr.json"),
     ["zarr.json (damaged or missing: rewritten)"], 0),
    ("garbage-layout-record", lambda s: (s / checks.LAYOUT).write_text("x"),
     [f"{checks.LAYOUT} (missing or unreadable: rewritten)"], 0),
    ("garbage-sidecar", lambda s: (s / checks.sidecar(2, 1)).write_text("{"),
     [f"{checks.sidecar(2, 1)} (unreadable)"], 1),
    ("rm-sidecar", lambda s: shutil.rmtree(s / checks.sidecar(2, 0)[: -len("/zarr.json")]),
     [f"{checks.sidecar(2, 0)} (missing)"], 1),
    ("rm-checks", lambda s: shutil.rmtree(s / checks.CHECKS),
     [f"{checks.LAYOUT} (missing or unreadable: rewritten)"], 3),
]  # fmt: skip


@pytest.mark.parametrize(("damage", "words", "recomputed"), [c[1:] for c in REPAIRED],
                         ids=[c[0] for c in REPAIRED])  # fmt: skip
def test_a_damaged_store_is_recomputed_to_the_uninterrupted_one(
    reference, tmp_path, monkeypatch, capsys, damage, words, recomputed
):
    path, ref = reference
    out = tmp_path / "out"
    shutil.copytree(ref, out)
    damage(out / STORE)
    code, stdout, stderr = _sweep(monkeypatch, capsys, path, out)
    assert code == 0, stderr
    assert "Traceback" not in stderr
    assert (out / "summary.csv").read_text() == (ref / "summary.csv").read_text()
    assert store_files(out) == store_files(ref)
    note = [line for line in stderr.splitlines() if "found" in line]
    assert len(note) == 1, stderr
    for word in words:
        assert word in note[0], note[0]
    if recomputed is not None:
        assert f"({recomputed} run now" in " ".join(stdout.split()), stdout


def test_a_store_that_cannot_be_matched_to_the_sweep_is_refused_and_its_summary_removed(
    reference, tmp_path, monkeypatch, capsys
):
    path, ref = reference
    out = tmp_path / "out"
    shutil.copytree(ref, out)
    _garble(out / STORE / "zarr.json")
    (out / STORE / checks.LAYOUT).write_text("")
    before = store_files(out)
    code, _, stderr = _sweep(monkeypatch, capsys, path, out)
    assert code == 2, stderr
    assert stderr.count("\n") == 1 and "Traceback" not in stderr
    assert f"is damaged: its zarr.json and {checks.LAYOUT} are unreadable" in stderr
    assert "its summary.csv is removed" in stderr
    assert not (out / "summary.csv").exists()  # it could not be checked against the store
    assert store_files(out) == before  # the store is left as it was, for its owner to judge


def test_a_damaged_store_and_an_unreachable_scheduler_change_nothing(
    reference, tmp_path, monkeypatch, capsys
):
    from functools import partial

    from formationkit.sweep import run as run_module

    monkeypatch.setattr(run_module, "connect", partial(run_module.connect, timeout=1.0))
    path, ref = reference
    out = tmp_path / "out"
    shutil.copytree(ref, out)
    shutil.rmtree(out / STORE / "seed")
    before = store_files(out)
    args = ["sweep", path, "--out", out, "--scheduler", "tcp://127.0.0.1:9"]
    code, _, stderr = cli(monkeypatch, capsys, *args)
    assert code == 2 and stderr.count("\n") == 1, stderr
    assert "--scheduler: cannot reach the Dask scheduler" in stderr
    assert store_files(out) == before  # refused before the repair touched anything
    assert (out / "summary.csv").exists()


def test_a_store_of_the_old_format_is_refused_in_one_line(reference, tmp_path, monkeypatch, capsys):
    import json

    path, ref = reference
    out = tmp_path / "out"
    shutil.copytree(ref, out)
    meta = json.loads((out / STORE / "zarr.json").read_text())
    meta["attributes"]["formationkit_sweep"] = 1
    (out / STORE / "zarr.json").write_text(json.dumps(meta))
    code, _, stderr = _sweep(monkeypatch, capsys, path, out)
    assert code == 2 and stderr.count("\n") == 1, stderr
    assert "has store format 1 (this formationkit writes 2" in stderr


def test_summary_lists_the_varied_fields_in_file_order_and_no_failure_for_runs_that_held(
    reference,
):
    _, ref = reference
    rows = (ref / "summary.csv").read_text().splitlines()
    header = rows[0].split(",")
    assert header[:8] == ["run", "seed", *(f"law.gains[{j}]" for j in range(5)),
                          "sensing.noise.relative_position"]  # fmt: skip
    assert header[-4:] == ["failed", "fail_time", "fail_variable", "fail_agent"]
    for row in rows[1:]:
        cells = row.split(",")
        if cells[-4] == "false":
            assert cells[-3:] == ["", "", ""], row
        else:
            assert cells[-2] == "plant.position" and int(cells[-1]) >= 1, row
            assert float(cells[-3]) > 0
    assert sum(row.split(",")[-4] == "true" for row in rows[1:]) == 2


def test_a_resume_of_an_intact_store_reads_no_chunk_file(reference, tmp_path, monkeypatch):
    from formationkit.sweep import run_sweep

    path, ref = reference
    out = tmp_path / "out"
    shutil.copytree(ref, out)  # copied files have new inodes: the first resume reads them all
    crcs = []
    real = checks.zlib.crc32
    monkeypatch.setattr(checks.zlib, "crc32", lambda data: crcs.append(len(data)) or real(data))
    assert run_sweep(path, out, workers=0, quiet=True).chunks_run == 0
    # checksummed: every file but the records themselves and the flags (those are decoded)
    records = (checks.LAYOUT, *(checks.sidecar(2, j) for j in range(3)))
    checked = [f for f in store_files(out) if f not in records and "chunk_committed/c" not in f]
    assert len(crcs) == len(checked)
    crcs.clear()
    outcome = run_sweep(path, out, workers=0, quiet=True)
    assert (outcome.chunks_run, outcome.damaged) == (0, [])
    assert crcs == []  # the sizes, times and inodes recorded last time vouch for every file
    (out / checks.CACHE).unlink()  # without the cache, every file is read once more
    assert run_sweep(path, out, workers=0, quiet=True).chunks_run == 0
    assert len(crcs) == len(checked)


def test_damage_where_sweep_chunks_share_a_file_recomputes_both(tmp_path, monkeypatch, capsys):
    """Two groups of 3 runs in chunks of 2: chunks 1 (run 2) and 2 (run 3) share tile 1."""
    from formationkit.sweep import run_sweep

    text = """
        name = "shared"
        base = "fig3.6"
        set = ["simulation.duration=2"]
        chunk_size = 2
        [vary]
        "simulation.save_dt" = { values = [0.05, 0.1] }
        "law.gains" = { values = [[10, 6, 8, 10, 12], [4, 4, 4, 4, 4], [6, 6, 6, 6, 6]] }
    """
    path = tmp_path / "shared.toml"
    path.write_text(textwrap.dedent(text))
    outcome = run_sweep(path, tmp_path / "ref", workers=0, quiet=True)
    assert [(a, b) for _, a, b in outcome.plan.chunks] == [(0, 2), (2, 3), (3, 5), (5, 6)]
    out = tmp_path / "out"
    shutil.copytree(tmp_path / "ref", out)
    (out / STORE / "effort" / "c" / "1").unlink()
    code, stdout, stderr = _sweep(monkeypatch, capsys, path, out)
    assert code == 0, stderr
    assert "(2 run now" in " ".join(stdout.split())
    assert store_files(out) == store_files(tmp_path / "ref")
    assert (out / "summary.csv").read_text() == (tmp_path / "ref" / "summary.csv").read_text()
