"""``formationkit deploy``: scenarios as a world process and one process per agent over zenoh."""

from __future__ import annotations

import socket
import sys
import time

import numpy as np
import psutil
import pytest
import xarray as xr

from formationkit.deploy.scenario_sides import scenario_agent
from formationkit.deploy.session import deploy_scenario
from formationkit.runner import run_scenario
from tests.test_cli import cli as in_process_cli

pytestmark = pytest.mark.slow  # each deployment starts a JAX process per agent


def agent_processes() -> list[psutil.Process]:
    """Live agent processes anywhere on the machine."""
    found = []
    for proc in psutil.process_iter(["cmdline", "status"]):
        if "formationkit.deploy.agent_process" in " ".join(proc.info["cmdline"] or ()):
            if proc.info["status"] != psutil.STATUS_ZOMBIE:
                found.append(proc)
    return found


def assert_none_left(within: float = 5.0) -> None:
    deadline = time.monotonic() + within
    while agent_processes() and time.monotonic() < deadline:
        time.sleep(0.1)
    assert not agent_processes()


def sampled(name: str, period: float, duration: float):
    """The engine's [deployment] period run of the same scenario, recorded every period."""
    sets = [f"deployment.period={period}", f"simulation.duration={duration}"]
    return run_scenario(name, overrides=[*sets, f"simulation.save_dt={period}"]).dataset


def test_lockstep_deployment_equals_the_engines_sampled_data_run(tmp_path):
    """fig5.4 (one vehicle) here; fig3.6 through the command line below."""
    name, period, duration = "fig5.4", 0.004, 0.4
    done = deploy_scenario(
        name, tmp_path / "out", overrides=[f"simulation.duration={duration}"], period=period
    )
    reference = sampled(name, period, duration)
    for variable in ("position", "control"):
        np.testing.assert_allclose(
            done.dataset[variable].values, reference[variable].values, rtol=0, atol=1e-9
        )
    saved = xr.open_dataset(tmp_path / "out" / "result.nc")
    assert saved.attrs["deployment_mode"] == "lockstep" and int(saved.attrs["lost_messages"]) == 0
    assert done.run.received.all() and not done.run.failures
    assert_none_left()


def test_the_agent_factory_is_the_agents_share_of_the_scenario():
    side = scenario_agent(agent=2, scenario="fig3.6", period=0.05)
    assert side.controller.agent == 2 and side.controller.period == 0.05


def test_the_cli_deploys_fig36_as_the_engine_runs_it_and_writes_its_log(
    tmp_path, monkeypatch, capsys
):
    """``formationkit deploy`` lockstep at 0.05 s equals the engine's [deployment] period run
    to 1e-9 (the seeded losses are tests/test_deploy_runtime.py's). The command runs in this
    process (its world; the agents are processes of their own)."""
    out, log = tmp_path / "run", tmp_path / "run.mcap"
    sets = ["--set", "simulation.duration=1", "--period", "0.05"]
    code, stdout, stderr = in_process_cli(
        monkeypatch, capsys, "deploy", "fig3.6", "--out", out, *sets, "--mcap", log
    )
    assert code == 0, stderr
    stdout = " ".join(stdout.split())
    assert "lockstep: 20 steps of 0.05 s, 5 agent processes" in stdout
    assert log.is_file() and "0 messages lost" in stdout
    saved = xr.open_dataset(out / "result.nc")
    reference = sampled("fig3.6", 0.05, 1.0)
    for variable in ("position", "control"):
        np.testing.assert_allclose(
            saved[variable].values, reference[variable].values, rtol=0, atol=1e-9
        )
    assert_none_left()


def test_a_port_in_use_is_one_line_and_leaves_nothing(tmp_path, monkeypatch, capsys):
    listener = socket.socket()
    listener.bind(("127.0.0.1", 0))
    listener.listen()
    port = listener.getsockname()[1]
    out = tmp_path / "out"
    short = ["--set", "simulation.duration=0.1"]
    try:
        code, _, stderr = in_process_cli(
            monkeypatch, capsys, "deploy", "fig3.6", "--out", out, *short, "--port", port
        )
    finally:
        listener.close()
    assert code == 2 and stderr.count("\n") == 1, stderr
    assert f"port: port {port} is already in use" in stderr and not out.exists()
    assert_none_left()


MISTAKES = [
    (["--mode", "fast"], "--mode: must be one of lockstep, realtime"),
    (["--loss", "2"], "--loss: must be a probability"),
    (["--delay", "0.003"], "--delay: must be a whole number of periods"),
    (["--set", "simulation.method=adaptive"], "simulation.method: a deployment steps"),
    (["--set", "deployment.loss=0.1"], "deployment.loss: a deployment runs the law as it is"),
    (["--burst", "x"], "--burst: must be ENTER,LEAVE"),
    (["--endpoint", "tcp/192.0.2.1:7447"], "is not on loopback"),
]


@pytest.mark.parametrize("extra, message", MISTAKES, ids=[m for _, m in MISTAKES])
def test_cli_mistakes_are_one_line_and_start_nothing(tmp_path, capsys, monkeypatch, extra, message):
    """Refused before any process starts (in this process: no agent could have been made)."""
    from formationkit.cli import main

    out = tmp_path / "out"
    argv = ["formationkit", "deploy", "fig3.6", "--out", str(out), *extra]
    monkeypatch.setattr(sys, "argv", argv)
    with pytest.raises(SystemExit) as exit_:
        main()
    err = capsys.readouterr().err
    assert exit_.value.code == 2 and message in err and err.count("\n") == 1, err
    assert not out.exists() and not agent_processes()
