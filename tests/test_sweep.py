"""Sweeps: the file's validation, the plan, runs equal to single runs, failures, the store, resume.

Each stored run is checked against an independent single run of the same scenario through
``run_scenario`` with the run's values as ``--set`` overrides; metrics against NumPy on that
run's dataset. Resuming is checked bit for bit against an uninterrupted sweep.
"""

from __future__ import annotations

import json
import textwrap
from pathlib import Path

import numpy as np
import pytest

import formationkit  # noqa: F401  (float64)
from formationkit.analysis.claims import settle_time
from formationkit.errors import ScenarioError
from formationkit.runner import run_scenario
from formationkit.sweep import make_plan, open_sweep, parse_sweep, run_sweep
from formationkit.sweep import plan as plan_module
from formationkit.sweep.store import STORE
from tests.test_cli import cli  # the command line as a user runs it


def write(tmp_path: Path, text: str, name: str = "sweep.toml") -> Path:
    path = tmp_path / name
    path.write_text(textwrap.dedent(text))
    return path


SMALL = """
    name = "small"
    base = "fig3.6"
    set = ["simulation.duration=4", "sensing.noise.relative_position=0.02"]
    seeds = [3, 8]
    chunk_size = 3
    transient = 2.0
    tolerance = 0.3

    [vary]
    "law.gains" = { values = [[10, 6, 8, 10, 12], [4, 4, 4, 4, 4]] }
    "initial.positions" = { perturb = 0.05, draws = 2 }

    [record]
    variables = ["position", "control"]
    every = 0.5
"""


def store_files(out: Path) -> dict[str, bytes]:
    root = out / STORE
    return {
        str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()
    }


# ---------------------------------------------------------------------------------------------
# the sweep file
# ---------------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("body", "match"),
    [
        ('name = "x"\nbase = "fig3.6"\nfoo = 1\n', r"sweep.toml: foo: unknown field"),
        ('name = "x"\n', r"sweep.toml: base: required field is missing"),
        ('name = "x"\nbase = "fig3.6"\n[vary]\n"law.gains" = { values = [1], uniform = [0, 1] }\n',
         r"vary.law.gains: give exactly one of"),
        ('name = "x"\nbase = "fig3.6"\n[vary]\n"simulation.dt" = { range = [0.01, 0.02] }\n',
         r"vary.simulation.dt: range needs num"),
        ('name = "x"\nbase = "fig3.6"\n[vary]\n"law.gains" = { uniform = [2, 1] }\n',
         r"uniform needs low < high"),
        ('name = "x"\nbase = "fig3.6"\n[vary]\n'
         '"simulation.dt" = { range = [0, 1], num = 3, log = true }\n',
         r"a log range needs positive ends"),
        ('name = "x"\nbase = "fig3.6"\n[vary]\n"simulation.stepsize" = { values = [1] }\n',
         r"vary.simulation.stepsize: unknown key"),
        ('name = "x"\nbase = "fig3.6"\n[vary]\n"formation.colour" = { values = [1] }\n',
         r"vary.formation.colour: unknown key"),
        ('name = "x"\nbase = "fig3.6"\n[vary]\n"seed" = { values = [1, 2] }\n',
         r"vary.seed: vary the noise seed with seeds"),
        ('name = "x"\nbase = "fig3.6"\nmode = "sample"\n', r"a sample sweep needs samples"),
        ('name = "x"\nbase = "fig3.6"\nseeds = [1, 1]\n', r"seeds must not repeat"),
        ('name = "x"\nbase = "fig3.6"\nchunk_size = 0\n', r"chunk_size: must be >= 1, got 0"),
        ('name = "x"\nbase = "fig3.6"\n[vary\n', r"invalid TOML"),
    ],
)  # fmt: skip
def test_bad_sweep_files_name_the_file_and_field(body, match):
    with pytest.raises(ScenarioError, match=match) as info:
        parse_sweep(body, "sweep.toml")
    assert "\n" not in str(info.value)


@pytest.mark.parametrize(
    ("body", "match"),
    [
        ('name = "x"\nbase = "fig9.9"\n', r"base: fig9.9: not a built-in scenario"),
        ('name = "x"\nbase = "fig3.6"\n[vary]\n"law.gains" = { values = [[1, -1, 1, 1, 1]] }\n',
         r"values law.gains=\[1, -1, 1, 1, 1\]: fig3.6: law.gains\[1\]: must be > 0, got -1"),
        ('name = "x"\nbase = "fig3.6"\n[vary]\n"law.gains" = { values = [[1, 1]] }\n',
         r"law.gains: need (.* )?5 gains"),
        ('name = "x"\nbase = "fig3.6"\n[vary]\n"law.gainz" = { values = [1] }\n',
         r"values law.gainz=1: fig3.6: law.gainz: unknown field"),
        ('name = "x"\nbase = "fig3.6"\nset = ["simulation.method=\'adaptive\'"]\n',
         r"simulation.method: sweeps run fixed steps"),
        ('name = "x"\nbase = "fig3.6"\n[vary]\n"initial.positions" = { values = [[[0, 0]]] }\n',
         r"vary.initial.positions: need 5 vectors of length 2 per run"),
        ('name = "x"\nbase = "fig3.6"\n[vary]\n"law.gains" = { values = [[1, 1, 1, 1, 1], [1]] }\n',
         r"(need 5 gains|same type and shape)"),
    ],
)  # fmt: skip
def test_values_a_scenario_refuses_are_named_before_anything_runs(tmp_path, body, match):
    path = write(tmp_path, body)
    with pytest.raises(ScenarioError, match=match) as info:
        run_sweep(path, tmp_path / "out", workers=0, quiet=True)
    assert "\n" not in str(info.value)
    assert not (tmp_path / "out").exists()


# ---------------------------------------------------------------------------------------------
# the plan
# ---------------------------------------------------------------------------------------------


def test_product_plan_sizes_order_and_reproducible_draws(tmp_path):
    sweep = parse_sweep(textwrap.dedent(SMALL), "s.toml")
    plan = make_plan(sweep, "s.toml")
    assert plan.n_runs == 2 * 2 * 2  # gains x starts x seeds
    assert list(plan.coords["seed"]) == [3, 8] * 4  # seeds vary fastest
    assert plan.chunk_size == 3 and [b - a for _, a, b in plan.chunks] == [3, 3, 2]
    assert len(plan.groups) == 1 and len(plan.groups[0].loops) == 2  # one build per gain vector
    again = make_plan(parse_sweep(textwrap.dedent(SMALL), "s.toml"), "s.toml")
    np.testing.assert_array_equal(
        plan.coords["initial.positions"], again.coords["initial.positions"]
    )
    reseeded = textwrap.dedent(SMALL).replace("chunk_size = 3", "chunk_size = 3\nseed = 1")
    other = make_plan(parse_sweep(reseeded, "s.toml"), "s.toml")
    assert not np.array_equal(plan.coords["initial.positions"], other.coords["initial.positions"])
    assert plan.digest == again.digest != other.digest


def test_perturbation_is_gaussian_around_the_default_start():
    text = """
        name = "starts"
        base = "fig3.6"
        [vary]
        "initial.positions" = { perturb = 0.1, draws = 4000 }
    """
    plan = make_plan(parse_sweep(textwrap.dedent(text), "s.toml"), "s.toml")
    starts = plan.coords["initial.positions"]
    # the default start of fig3.6: p_i(0) = p_1*(0) + shape_i - shape_1 (Assumption 3.2.1)
    from formationkit.scenarios import load_scenario, resolve

    sc = load_scenario(resolve("fig3.6")[1])
    shape = np.asarray(sc.formation.shape)
    default = np.array([2.0, 2.0]) + shape - shape[0]
    noise = starts - default
    print("perturbation mean", noise.mean(), "std", noise.std())
    assert abs(noise.std() - 0.1) < 0.003 and abs(noise.mean()) < 0.003


def test_sample_plan_draws_within_the_ranges():
    text = """
        name = "sample"
        base = "fig3.6"
        mode = "sample"
        samples = 50
        seeds = 2
        [vary]
        "law.gains" = { uniform = [1.0, 3.0] }
        "simulation.save_dt" = { values = [0.05, 0.1] }
        "sensing.noise.own_position" = { range = [0.001, 0.1], num = 2, log = true }
    """
    plan = make_plan(parse_sweep(textwrap.dedent(text), "s.toml"), "s.toml")
    assert plan.n_runs == 100
    gains = plan.coords["law.gains"]
    assert gains.shape == (100, 5) and gains.min() >= 1.0 and gains.max() <= 3.0
    assert set(np.round(plan.coords["simulation.save_dt"], 12)) == {0.05, 0.1}
    noise = plan.coords["sensing.noise.own_position"]
    assert noise.min() >= 0.001 and noise.max() <= 0.1
    # runs of two record grids cannot share a compile: at least two groups
    assert len(plan.groups) >= 2
    for g in plan.groups:
        assert len({tuple(np.round(plan.coords["simulation.save_dt"][g.runs], 12))}) == 1


def test_chunks_are_cut_to_the_memory_bound(monkeypatch):
    monkeypatch.setattr(plan_module, "MAX_CHUNK_BYTES", 3 * 8 * 1001 * 40)
    text = 'name = "c"\nbase = "fig3.6"\nseeds = 10\nchunk_size = 256\n'
    plan = make_plan(parse_sweep(text, "s.toml"), "s.toml")
    assert 1 <= plan.chunk_size <= 3 and len(plan.chunks) >= 4


# ---------------------------------------------------------------------------------------------
# runs: equal to single runs; metrics; failures
# ---------------------------------------------------------------------------------------------


def test_every_stored_run_equals_its_single_run(tmp_path):
    path = write(tmp_path, SMALL)
    outcome = run_sweep(path, tmp_path / "out", workers=0, quiet=True)
    assert "position" not in outcome.dataset  # the outcome holds no trajectories
    ds = open_sweep(tmp_path / "out")
    assert ds.sizes["run"] == 8 and not ds["failed"].values.any()
    for r in range(ds.sizes["run"]):
        run = ds.sel(run=r)
        overrides = [
            "simulation.duration=4",
            "sensing.noise.relative_position=0.02",
            f"seed={int(run['seed'])}",
            f"law.gains={json.dumps(run['law.gains'].values.tolist())}",
            f"initial.positions={json.dumps(run['initial.positions'].values.tolist())}",
        ]
        single = run_scenario("fig3.6", None, overrides).dataset
        times = run["time"].values
        ref = single.sel(time=times, method="nearest")
        np.testing.assert_allclose(
            run["position"].values, ref["position"].values, rtol=0, atol=1e-12
        )
        np.testing.assert_allclose(run["control"].values, ref["control"].values, rtol=0, atol=1e-12)
        # metrics from the single run's dataset, computed here with NumPy
        t = single["time"].values
        worst = np.abs(single["distance_error"].values).max(axis=1)
        late = t >= 2.0 - 1e-12
        u = single["control"].values.reshape(len(t), -1)
        expected = {
            "final_shape_error": worst[-1],
            "peak_shape_error": worst.max(),
            "rms_shape_error": np.sqrt(np.mean(single["distance_error"].values[late] ** 2)),
            "shape_settling_time": settle_time(t, worst, 0.3),
            "final_tracking_error": float(single["tracking_error"].values[-1].max()),
            "effort": np.trapezoid(np.sum(u**2, axis=1), t),
        }
        for name, value in expected.items():
            np.testing.assert_allclose(float(run[name]), value, rtol=1e-11, err_msg=name)
    # the noise really differs between seeds, and gains really differ between points
    assert ds["final_shape_error"].values[0] != ds["final_shape_error"].values[1]
    summary = (tmp_path / "out" / "summary.csv").read_text().splitlines()
    assert len(summary) == 9 and summary[0].startswith("run,seed,")
    assert "law.gains[0]" in summary[0] and "effort" in summary[0]


def test_a_run_that_blows_up_is_recorded_and_the_sweep_goes_on(tmp_path):
    # RK4 with dt = 0.005 is unstable for the leader once k_1 dt > 2.785: k_1 = 2000
    text = """
        name = "blow"
        base = "fig3.6"
        set = ["simulation.duration=2"]
        chunk_size = 4
        [vary]
        "law.gains" = { values = [[10, 6, 8, 10, 12], [2000, 6, 8, 10, 12], [5, 5, 5, 5, 5]] }
    """
    path = write(tmp_path, text)
    ds = run_sweep(path, tmp_path / "out", workers=0, quiet=True).dataset
    assert list(ds["failed"].values) == [False, True, False]
    from formationkit.errors import SimulationError

    with pytest.raises(SimulationError) as info:
        run_scenario("fig3.6", None, ["simulation.duration=2", "law.gains=[2000, 6, 8, 10, 12]"])
    bad = ds.sel(run=1)
    assert float(bad["fail_time"]) == pytest.approx(info.value.time, abs=1e-12)
    assert str(bad["fail_variable"].values) == info.value.variable == "plant.position"
    assert f"of agent {int(bad['fail_agent'])} " in str(info.value)
    assert np.isnan(float(bad["effort"])) and np.isfinite(float(ds.sel(run=2)["effort"]))
    assert np.isnan(ds["fail_time"].values[[0, 2]]).all()


# ---------------------------------------------------------------------------------------------
# the store: resume, refusal, executors
# ---------------------------------------------------------------------------------------------


def test_resume_recomputes_only_uncommitted_chunks_and_equals_the_whole(tmp_path):
    import zarr

    path = write(tmp_path, SMALL)
    whole = tmp_path / "whole"
    run_sweep(path, whole, workers=0, quiet=True)
    reference = store_files(whole)
    broken = tmp_path / "broken"
    run_sweep(path, broken, workers=0, quiet=True)
    # as if killed: chunk 1 uncommitted with torn rows, chunk 2 uncommitted before it was written
    root = zarr.open_group(str(broken / STORE), mode="r+")
    root["chunk_committed"][1] = 0
    root["chunk_committed"][2] = 0
    root["effort"][3:5] = -1.0
    root["position"][3] = 7.0
    outcome = run_sweep(path, broken, workers=0, quiet=True)
    assert (outcome.chunks_run, outcome.chunks_skipped) == (2, 1)
    assert store_files(broken) == reference
    # a third start finds everything done
    assert run_sweep(path, broken, workers=0, quiet=True).chunks_run == 0


def test_a_store_of_another_sweep_is_refused(tmp_path):
    path = write(tmp_path, SMALL)
    out = tmp_path / "out"
    run_sweep(path, out, workers=0, quiet=True)
    before = store_files(out)
    # comments and layout do not make another sweep
    write(tmp_path, "# a comment\n" + textwrap.dedent(SMALL))
    assert run_sweep(path, out, workers=0, quiet=True).chunks_run == 0
    write(tmp_path, textwrap.dedent(SMALL).replace("seeds = [3, 8]", "seeds = [3, 9]"))
    with pytest.raises(ScenarioError, match=r"was started by a different sweep") as info:
        run_sweep(path, out, workers=0, quiet=True)
    assert "\n" not in str(info.value)
    assert store_files(out) == before
    (tmp_path / "other").mkdir()
    (tmp_path / "other" / STORE).mkdir()
    with pytest.raises(ScenarioError, match="is not a formationkit sweep store"):
        run_sweep(path, tmp_path / "other", workers=0, quiet=True)


def test_worker_processes_write_the_same_store(tmp_path):
    path = write(tmp_path, SMALL)
    run_sweep(path, tmp_path / "inproc", workers=0, quiet=True)
    run_sweep(path, tmp_path / "pool", workers=2, quiet=True)
    assert store_files(tmp_path / "pool") == store_files(tmp_path / "inproc")


@pytest.mark.slow
def test_dask_cluster_writes_the_same_store(tmp_path):
    from distributed import LocalCluster

    path = write(tmp_path, SMALL)
    run_sweep(path, tmp_path / "local", workers=0, quiet=True)
    with LocalCluster(
        n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None
    ) as c:
        outcome = run_sweep(path, tmp_path / "dask", scheduler=c.scheduler_address, quiet=True)
    assert outcome.chunks_run == 3
    assert store_files(tmp_path / "dask") == store_files(tmp_path / "local")
    ds = open_sweep(tmp_path / "dask")
    assert ds.sizes["run"] == 8 and not ds["failed"].values.any()


# ---------------------------------------------------------------------------------------------
# SIGKILL at any point, then the same command again
# ---------------------------------------------------------------------------------------------

# Each chunk of two 2000 s runs takes about 0.3 s after compile, long against the 10 ms poll
# below: with 20 s runs the remaining chunks committed between two polls and the kill came
# too late to prove anything.
KILLED = """
    name = "killed"
    base = "fig3.6"
    set = ["simulation.duration=2000", "sensing.noise.own_position=0.01"]
    seeds = 12
    chunk_size = 2

    [vary]
    "law.gains" = { values = [[10, 6, 8, 10, 12], [6, 6, 6, 6, 6]] }
"""


def _committed(out: Path) -> int:
    import zarr

    try:
        root = zarr.open_group(str(out / STORE), mode="r")
        return int(np.asarray(root["chunk_committed"][...]).sum())
    except Exception:
        return -1


def _sweep_command(path: Path, out: Path, workers: int) -> list[str]:
    import sys

    exe = Path(sys.executable).with_name("formationkit")
    return [str(exe), "sweep", str(path), "--out", str(out), "--workers", str(workers)]


@pytest.fixture(scope="module")
def killed_sweep(tmp_path_factory):
    """``(sweep file, its uninterrupted store)``: one reference for every kill below (a store
    records its sweep file's path, so each test runs this same file)."""
    folder = tmp_path_factory.mktemp("killed")
    path = write(folder, KILLED)
    reference = folder / "reference"
    run_sweep(path, reference, workers=0, quiet=True)
    return path, reference


def _resume(monkeypatch, capsys, path: Path, out: Path, workers: int) -> tuple[int, str, str]:
    """The same command again, through :func:`main` in this process (the killed one is gone:
    only the store on disk carries over): ``(code, stdout, stderr)``."""
    return cli(monkeypatch, capsys, *_sweep_command(path, out, workers)[1:])


@pytest.mark.slow
@pytest.mark.parametrize(("workers", "kill_after"), [(1, "start"), (1, 3), (0, 7)])
def test_a_sweep_killed_at_any_point_resumes_to_the_same_store(
    tmp_path, monkeypatch, capsys, killed_sweep, workers, kill_after
):
    """SIGKILL of the sweep's process alone, then the same command: its workers died with it
    (Linux's parent-death signal), and the store resumes to the uninterrupted one."""
    import contextlib
    import os
    import signal
    import subprocess
    import time

    import psutil

    path, reference = killed_sweep
    n_chunks = 12
    assert _committed(reference) == n_chunks
    out = tmp_path / "out"
    proc = subprocess.Popen(
        _sweep_command(path, out, workers),
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        start_new_session=True,  # a group to clean up, were its workers to outlive it
    )
    deadline = time.monotonic() + 120
    if kill_after == "start":
        time.sleep(1.0)  # planning or compiling: no chunk committed yet
        seen = _committed(out)
    else:
        seen = _committed(out)
        while seen < kill_after and proc.poll() is None and time.monotonic() < deadline:
            time.sleep(0.01)
            seen = _committed(out)
    children = [  # the spawn context's resource tracker is a child too: keep the pool's
        p for p in psutil.Process(proc.pid).children()
        if "resource_tracker" not in " ".join(p.cmdline())
    ]  # fmt: skip
    # a kill at the start may come before the first worker is spawned
    assert children or workers == 0 or kill_after == "start", "no worker: the test proves less"
    os.kill(proc.pid, signal.SIGKILL)  # the parent alone: its workers must die with it
    proc.wait()
    _, alive = psutil.wait_procs(children, timeout=10)
    with contextlib.suppress(ProcessLookupError):
        os.killpg(proc.pid, signal.SIGKILL)  # were the test to fail, nothing is left running
    assert not alive, [p.pid for p in alive]
    seen = _committed(out)
    print("killed after", kill_after, "with", seen, "of", n_chunks, "chunks committed")
    assert seen < n_chunks, "the sweep finished before it was killed: the test proved nothing"
    code, stdout, stderr = _resume(monkeypatch, capsys, path, out, workers)
    assert code == 0, stderr
    assert f"{n_chunks - max(seen, 0)} run now" in " ".join(stdout.split())
    assert store_files(out) == store_files(reference)
    assert (out / "summary.csv").read_text() == (reference / "summary.csv").read_text()


@pytest.mark.slow
def test_a_repair_killed_midway_resumes_to_the_same_store(
    tmp_path, monkeypatch, capsys, killed_sweep
):
    """A store whose checks are gone has every chunk recomputed; kill that, then resume."""
    import os
    import shutil
    import signal
    import subprocess
    import time

    path, reference = killed_sweep
    out = tmp_path / "out"
    shutil.copytree(reference, out)
    shutil.rmtree(out / STORE / "checks")
    proc = subprocess.Popen(
        _sweep_command(path, out, 0),
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        start_new_session=True,
    )
    deadline = time.monotonic() + 120
    seen, cleared = _committed(out), False
    while proc.poll() is None and time.monotonic() < deadline:
        cleared = cleared or seen == 0  # the repair has taken every flag down
        if cleared and seen >= 4:
            break
        time.sleep(0.01)
        seen = _committed(out)
    if proc.poll() is not None:  # a loaded machine's watcher can miss the repair's window
        pytest.skip(f"the repair ended (status {proc.returncode}) before it could be killed")
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait()
    seen = _committed(out)
    print("killed the repair with", seen, "of 12 chunks committed again")
    assert cleared and seen < 12, "the repair finished before it was killed: nothing proved"
    assert not (out / "summary.csv").exists()  # it went when the damage was found
    code, stdout, stderr = _resume(monkeypatch, capsys, path, out, 0)
    assert code == 0, stderr
    assert f"{12 - seen} run now" in " ".join(stdout.split())
    assert store_files(out) == store_files(reference)
    assert (out / "summary.csv").read_text() == (reference / "summary.csv").read_text()


# ---------------------------------------------------------------------------------------------
# the command line
# ---------------------------------------------------------------------------------------------


GIB = 1 << 30
GAINS_1E5 = '[vary]\n"formation.shape" = { uniform = [0.0, 10.0], shape = [100000, 2] }\n'


# (body, extra arguments, machine limits, words the one line must hold). Limits replace what
# the machine has ("memory": bytes available, "disk": bytes free) so that every case refuses
# on every machine; "build_oom" makes building a varied scenario run out of memory.
BAD_SWEEPS = [
    ('name = "x"\nbase = "fig3.6"\nfoo = 1\n', [], {}, ["foo: unknown field"]),
    ('name = "x"\nbase = "fig3.6"\n[vary]\n"law.gains" = { values = [[1, 0, 1, 1, 1]] }\n',
     [], {}, ["law.gains[1]", "> 0"]),
    ('name = "x"\nbase = "fig3.6"\n[record]\nvariables = ["heading"]\n', [], {},
     ["record.variables", "'heading' is not recorded"]),
    ('name = "x"\nbase = "fig3.6"\n[record]\nvariables = ["position"]\nevery = 0.07\n', [], {},
     ["record.every", "multiple of simulation.save_dt"]),
    ('name = "x"\nbase = "fig3.6"\n', ["--workers", "-3"], {}, ["--workers", ">= 0"]),
    (None, [], {}, ["no such scenario file"]),
    # seeds: what a seed may be, said in words
    ('name = "x"\nbase = "fig3.6"\nseeds = []\n', [], {},
     ["seeds:", "a count n >= 1", "0..9223372036854775807", "empty list"]),
    ('name = "x"\nbase = "fig3.6"\nseeds = [18446744073709551617]\n', [], {},
     ["seeds:", "0..9223372036854775807", "seeds[0] is 18446744073709551617"]),
    ('name = "x"\nbase = "fig3.6"\nseeds = [-1, 2]\n', [], {},
     ["seeds:", "integers in 0..9223372036854775807", "seeds[0] is -1"]),
    ('name = "x"\nbase = "fig3.6"\nseeds = 0\n', [], {}, ["seeds:", "got 0"]),
    ('name = "x"\nbase = "fig3.6"\nseeds = [4, 2, 4]\n', [], {},
     ["seeds:", "must not repeat", "4 is given twice"]),
    # sizes: refused before the plan is made, naming the field and the numbers
    ('name = "x"\nbase = "fig3.6"\nseeds = 10000000\n', [], {"memory": 4 * GIB},
     ["seeds:", "10,000,000 runs", "of memory to plan", "4.0 GiB is available"]),
    ('name = "x"\nbase = "fig3.6"\n[vary]\n'
     '"law.gains" = { uniform = [1.0, 2.0], draws = 10000000 }\n', [], {"memory": 4 * GIB},
     ["vary.law.gains.draws:", "10,000,000 runs", "10,000,000 scenarios to build", "GiB"]),
    ('name = "x"\nbase = "fig3.6"\nmode = "sample"\nsamples = 10000000\n[vary]\n'
     '"law.gains" = { uniform = [1.0, 2.0] }\n', [], {"memory": 4 * GIB},
     ["samples:", "10,000,000 runs", "TiB of memory to plan"]),
    ('name = "x"\nbase = "fig3.6"\nseeds = 100\n' + GAINS_1E5, [], {"memory": 1 * GIB},
     ["vary.formation.shape:", "100 runs", "4.8 GiB of memory to plan"]),
    ('name = "x"\nbase = "fig3.6"\n' + GAINS_1E5, [], {},
     ["values formation.shape=[[", "(200000 entries)", "law.gains", "100000"]),
    ('name = "x"\nbase = "fig3.6"\n[vary]\n"law.gains" = { values = [[4, 4, 4, 4, 4]] }\n',
     [], {"build_oom": True}, ["vary.law.gains:", "ran out of memory", "available"]),
    ('name = "x"\nbase = "fig3.6"\nseeds = 1000\n', [], {"disk": 1000},
     ["seeds:", "store of 1,000 runs needs about", "1000 B is free"]),
    ('name = "x"\nbase = "fig3.6"\n[record]\nvariables = ["position"]\n', [],
     {"disk": 1000}, ["record.variables:", "store of 1 run needs about"]),
    ('name = "x"\nbase = "fig3.6"\nseeds = 256\n', ["--workers", "0"], {"memory": 40 << 20},
     ["chunk_size:", "1 chunk of 256 runs at once record about", "of memory is available"]),
    # a sweep file nested thousands deep
    ('name = "x"\nbase = "fig3.6"\n[vary]\n"law.gains" = { values = ' + "[" * 3000 + "]" * 3000
     + " }\n", [], {}, ["invalid TOML", "nested too deeply"]),
    # an empty scheduler address is not "no scheduler"
    ('name = "x"\nbase = "fig3.6"\n', ["--scheduler", ""], {},
     ["--scheduler:", "give the address of a Dask scheduler", "got an empty one"]),
]  # fmt: skip


def _limits(monkeypatch, limits: dict) -> None:
    if not limits:
        return
    from formationkit.scenarios import build as build_module
    from formationkit.sweep import sizing

    if "memory" in limits:
        monkeypatch.setattr(sizing, "available_memory", lambda: limits["memory"])
    if "disk" in limits:
        monkeypatch.setattr(sizing, "free_disk", lambda path: limits["disk"])
    if limits.get("build_oom"):  # the base builds; the first varied scenario runs out of memory
        real, calls = build_module.build, []

        def build(*args, **kwargs):
            calls.append(1)
            if len(calls) > 1:
                raise MemoryError
            return real(*args, **kwargs)

        monkeypatch.setattr(build_module, "build", build)


@pytest.mark.parametrize(
    ("body", "args", "limits", "words"),
    [case for case in BAD_SWEEPS],
    ids=[f"{k}:{case[3][0].split(':')[0]}" for k, case in enumerate(BAD_SWEEPS)],
)
def test_cli_refuses_bad_sweeps_with_one_line_and_writes_nothing(
    tmp_path, monkeypatch, capsys, body, args, limits, words
):
    path = tmp_path / "missing.toml" if body is None else write(tmp_path, body)
    out = tmp_path / "out"
    _limits(monkeypatch, limits)
    code, stdout, stderr = cli(monkeypatch, capsys, "sweep", path, "--out", out, *args)
    assert code == 2, stderr
    assert stderr.count("\n") == 1 and "Traceback" not in stderr
    assert len(stderr) < 700, stderr  # one readable line, not a dump of the values
    for word in words:
        assert word in stderr, stderr
    assert not out.exists()


def test_an_empty_scheduler_is_refused_by_run_sweep(tmp_path):
    path = write(tmp_path, 'name = "x"\nbase = "fig3.6"\n')
    for address in ("", "  "):
        with pytest.raises(ScenarioError, match=r"--scheduler: give the address") as info:
            run_sweep(path, tmp_path / "out", scheduler=address, quiet=True)
        assert "\n" not in str(info.value)
    assert not (tmp_path / "out").exists()


def test_cli_sweep_prints_the_summary(tmp_path, monkeypatch, capsys):
    path = write(tmp_path, SMALL)
    code, stdout, stderr = cli(
        monkeypatch, capsys, "sweep", path, "--out", tmp_path / "out", "--workers", "0"
    )
    assert code == 0, stderr
    assert "sweep small: 8 runs, 0 failed" in stdout
    assert "8 runs in 3 chunks (3 run now)" in " ".join(stdout.split())
    for name in ("final_shape_error", "effort"):
        assert name in stdout


def test_the_documented_sweeps_plan_as_they_say():
    root = Path(__file__).resolve().parents[1]
    readme = (root / "README.md").read_text().split("A sweep file names")[1]
    doc = (root / "docs" / "sweep-format.md").read_text().split("## An example")[1]
    for text, runs in ((readme, 20 * 10), (doc, 8 * 4 * 2 * 10)):
        body = text.split("```toml\n")[1].split("```")[0]
        plan = make_plan(parse_sweep(body, "doc.toml"), "doc.toml")
        assert plan.n_runs == runs
    assert f"This sweep has 8 x 4 x 2 x 10 = {8 * 4 * 2 * 10} runs." in doc


def test_an_unreachable_scheduler_is_one_line_and_nothing_is_written(tmp_path, monkeypatch, capsys):
    from functools import partial

    from formationkit.sweep import run as run_module

    monkeypatch.setattr(run_module, "connect", partial(run_module.connect, timeout=1.0))
    path = write(tmp_path, SMALL)
    out = tmp_path / "out"
    code, _, stderr = cli(
        monkeypatch, capsys, "sweep", path, "--out", out, "--scheduler", "tcp://127.0.0.1:9"
    )
    assert code == 2 and stderr.count("\n") == 1, stderr
    assert "--scheduler: cannot reach the Dask scheduler 'tcp://127.0.0.1:9'" in stderr
    assert not out.exists()


def test_runs_of_several_groups_land_in_their_rows(tmp_path):
    text = """
        name = "groups"
        base = "fig3.6"
        set = ["simulation.duration=2"]
        mode = "sample"
        samples = 6
        seed = 3
        chunk_size = 2
        [vary]
        "simulation.save_dt" = { values = [0.05, 0.1] }
        "law.gains" = { uniform = [2.0, 8.0] }
    """
    path = write(tmp_path, text)
    outcome = run_sweep(path, tmp_path / "out", workers=0, quiet=True)
    ds = outcome.dataset
    assert len(outcome.plan.groups) == 2
    save_dt = ds["simulation.save_dt"].values
    # runs are numbered group by group: all runs of one record interval, then the other's
    changes = np.count_nonzero(np.diff(save_dt))
    assert changes == 1, save_dt
    for r in range(ds.sizes["run"]):
        run = ds.sel(run=r)
        single = run_scenario(
            "fig3.6",
            None,
            [
                "simulation.duration=2",
                f"simulation.save_dt={float(run['simulation.save_dt'])}",
                f"law.gains={json.dumps(run['law.gains'].values.tolist())}",
            ],
        ).dataset
        t = single["time"].values
        u = single["control"].values.reshape(len(t), -1)
        expected = np.trapezoid(np.sum(u**2, axis=1), t)
        np.testing.assert_allclose(float(run["effort"]), expected, rtol=1e-12)
        worst = np.abs(single["distance_error"].values).max(axis=1)
        np.testing.assert_allclose(float(run["peak_shape_error"]), worst.max(), rtol=1e-12)


def test_a_builtin_sweep_runs_afresh_over_a_stale_store(tmp_path):
    """make reproduce's sweeps: a store another sweep left in the folder (one that could not be
    resumed) is replaced, not refused."""
    from formationkit.sweep import open_sweep, run_builtin_sweep, run_sweep

    folder = tmp_path / "alpha"
    other = tmp_path / "other.toml"
    other.write_text(
        'name = "other"\nbase = "fig6.4"\nset = ["simulation.duration=5"]\n'
        '[vary]\n"law.vbar" = { values = [1.0, 2.0] }\n'
    )
    run_sweep(other, folder, workers=0, quiet=True, progress=lambda done, total: None)
    assert open_sweep(folder).attrs["sweep_name"] == "other"
    ds = run_builtin_sweep("ch6-alpha", folder)
    assert ds.attrs["sweep_name"] == "ch6-alpha"
    assert np.all(np.isfinite(ds["tracking_settling_time"].values))
