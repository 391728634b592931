"""``reproduce`` on worker processes, and the persistent compilation cache of the command.

The sections a pool of workers computes equal, bit for bit, those computed in this process;
the order is the longest first; a failed section or a killed parent leaves no worker running.
The cache is where its variables say, and a second process loads what the first compiled.
"""

from __future__ import annotations

import contextlib
import json
import multiprocessing
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import psutil
import pytest
import xarray as xr

from formationkit.compilation_cache import VARIABLE, cache_folder, enable_compilation_cache
from formationkit.errors import ScenarioError
from formationkit.report import Section
from formationkit.reproduce import Job, longest_first, reproduce_all
from formationkit.workers import default_workers

SMALL = ["ch3-speed-profile", "ch6-capture-true-rate"]
"""Two built-ins of a second or two each."""


@pytest.mark.slow
def test_workers_compute_what_this_process_computes(tmp_path):
    here, pool = tmp_path / "here", tmp_path / "pool"
    reproduce_all(here, SMALL, animation=False, workers=0)
    reproduce_all(pool, SMALL, animation=False, workers=2)
    assert not multiprocessing.active_children()
    for name in SMALL:
        with (
            xr.open_dataset(here / name / "result.nc") as a,
            xr.open_dataset(pool / name / "result.nc") as b,
        ):
            assert sorted(a.data_vars) == sorted(b.data_vars)
            for var in a.data_vars:
                np.testing.assert_array_equal(a[var].values, b[var].values, err_msg=var)
        here_claims, pool_claims = (
            json.loads((d / name / "section.json").read_text())["claims"] for d in (here, pool)
        )
        assert here_claims == pool_claims and here_claims
    assert (pool / "index.html").is_file() and (pool / "report.md").is_file()


@pytest.mark.slow
def test_a_failed_section_ends_every_worker(tmp_path):
    with pytest.raises(ScenarioError, match="simulation.duration"):
        reproduce_all(
            tmp_path,
            SMALL,
            overrides={SMALL[1]: ["simulation.duration=-1"]},
            animation=False,
            workers=2,
        )
    assert not multiprocessing.active_children()


@pytest.mark.slow
def test_a_killed_reproduce_leaves_no_worker(tmp_path):
    exe = Path(sys.executable).with_name("formationkit")
    only = [a for name in SMALL for a in ("--only", name)]
    args = [str(exe), "reproduce", "--out", str(tmp_path / "r"), *only, "--no-animations"]
    proc = subprocess.Popen(
        [*args, "--workers", "2"],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        start_new_session=True,
    )
    try:
        deadline, workers = time.monotonic() + 120, []
        while len(workers) < 2 and proc.poll() is None and time.monotonic() < deadline:
            time.sleep(0.05)
            # the spawn context's resource tracker is a child too: keep the pool's workers
            workers = [
                p
                for p in psutil.Process(proc.pid).children()
                if "resource_tracker" not in " ".join(p.cmdline())
            ]
        assert len(workers) == 2, "the workers never started: the test proved nothing"
        os.kill(proc.pid, signal.SIGKILL)  # the parent alone: its workers must follow it
        proc.wait()
        _, alive = psutil.wait_procs(workers, timeout=10)
        assert not alive
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
        for p in workers:  # were the test to fail, it leaves nothing running either
            with contextlib.suppress(psutil.NoSuchProcess):
                p.kill()


def test_longest_first_orders_by_the_last_run_then_keeps_the_given_order(tmp_path):
    jobs = [Job("a"), Job("b"), Job("c"), Job("d")]
    assert longest_first(jobs, tmp_path) == jobs  # no earlier run: as given
    for name, seconds, drawn in (("b", 3.0, 1.0), ("d", 5.0, None)):
        section = Section(name, "scenario", seconds=seconds, order=(3, (1,)))
        section.animation_seconds = drawn
        (tmp_path / name).mkdir()
        (tmp_path / name / "section.json").write_text(section.to_json())
    (tmp_path / "c").mkdir()
    (tmp_path / "c" / "section.json").write_text("not json")  # unreadable: as if none
    assert [j.name for j in longest_first(jobs, tmp_path)] == ["d", "b", "a", "c"]


def test_default_workers_is_one_per_core_and_no_more_than_the_jobs():
    cores = os.cpu_count() or 1
    assert default_workers(1000) == cores
    assert default_workers(1) == 1
    assert default_workers(0) == 1


# ---------------------------------------------------------------------------------- the cache


def test_the_cache_folder_follows_its_variables(monkeypatch, tmp_path):
    monkeypatch.delenv("JAX_COMPILATION_CACHE_DIR", raising=False)
    monkeypatch.delenv(VARIABLE, raising=False)
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    assert cache_folder() == tmp_path / "xdg" / "formationkit" / "xla"
    monkeypatch.delenv("XDG_CACHE_HOME")
    assert cache_folder() == Path.home() / ".cache" / "formationkit" / "xla"
    monkeypatch.setenv(VARIABLE, str(tmp_path / "mine"))
    assert cache_folder() == tmp_path / "mine"
    monkeypatch.setenv(VARIABLE, " OFF ")
    assert cache_folder() is None and enable_compilation_cache() is None
    monkeypatch.setenv(VARIABLE, str(tmp_path / "mine"))
    monkeypatch.setenv("JAX_COMPILATION_CACHE_DIR", str(tmp_path / "jax's"))
    assert cache_folder() is None  # jax's own variable chose already


def test_a_folder_that_cannot_be_made_leaves_the_cache_off(monkeypatch, tmp_path):
    monkeypatch.delenv("JAX_COMPILATION_CACHE_DIR", raising=False)
    (tmp_path / "file").write_text("")
    monkeypatch.setenv(VARIABLE, str(tmp_path / "file" / "below"))
    assert enable_compilation_cache() is None
    assert "JAX_COMPILATION_CACHE_DIR" not in os.environ


PROGRAM = textwrap.dedent(
    """
    import json, sys
    from formationkit.compilation_cache import enable_compilation_cache
    folder = enable_compilation_cache()
    import jax, jax.numpy as jnp
    jax.config.update("jax_enable_x64", True)
    f = jax.jit(lambda x: jnp.cumsum(jnp.sin(x) * jnp.arange(x.size)) @ x)
    print(json.dumps({"folder": str(folder), "value": float(f(jnp.linspace(0.0, 1.0, 97)))}))
    """
)


@pytest.mark.slow
def test_a_second_process_loads_what_the_first_compiled(tmp_path):
    env = {k: v for k, v in os.environ.items() if not k.startswith("JAX_")}
    env[VARIABLE] = str(tmp_path / "cache")

    def run() -> dict:
        out = subprocess.run(
            [sys.executable, "-c", PROGRAM], env=env, capture_output=True, text=True, check=True
        )
        return json.loads(out.stdout.strip().splitlines()[-1])

    first = run()
    assert first["folder"] == str(tmp_path / "cache")
    entries = sorted(p.name for p in (tmp_path / "cache").iterdir())
    assert entries, "the first process kept no compiled program"
    second = run()
    assert sorted(p.name for p in (tmp_path / "cache").iterdir()) == entries  # hits: none new
    assert second["value"] == first["value"]
