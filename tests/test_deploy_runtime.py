"""The deployment runtime: a world process and one OS process per agent over zenoh on loopback.

The toy sides (tests/deploy_toys.py, NumPy only) run in the children, which get this folder on
their PYTHONPATH. Every test that starts processes checks that none is left afterwards.
"""

from __future__ import annotations

import contextlib
import ipaddress
import json
import os
import select
import signal
import socket
import subprocess
import sys
import textwrap
import time
import uuid
from pathlib import Path

import numpy as np
import psutil
import pytest

from formationkit.deploy import transport as tp
from formationkit.deploy.runtime import (
    AgentSide,
    Faults,
    GilbertElliott,
    LinkFaults,
    WorldSide,
    run_deployment,
)
from formationkit.errors import FormationError
from tests import deploy_toys as toys

TESTS = Path(__file__).resolve().parent


def spec(n: int, factory: str = "make_agent", **args) -> dict:
    return {"factory": f"deploy_toys:{factory}", "args": {"n_agents": n, **args}}


def deploy(world, steps, agent_spec=None, **options):
    options.setdefault("pythonpath", [TESTS])
    options.setdefault("run_id", uuid.uuid4().hex[:12])
    result = run_deployment(world, agent_spec or spec(world.n_agents), steps, **options)
    assert_no_processes(options["run_id"])
    return result


def leftovers(run_id: str, exclude: tuple[int, ...] = ()) -> list[psutil.Process]:
    """Live (non-zombie) processes whose command line names the run."""
    found = []
    for proc in psutil.process_iter(["cmdline", "status"]):
        if proc.pid in exclude or proc.pid == os.getpid():
            continue
        if run_id in " ".join(proc.info["cmdline"] or ()):
            if proc.info["status"] != psutil.STATUS_ZOMBIE:
                found.append(proc)
    return found


def assert_no_processes(run_id: str, within: float = 0.0, exclude: tuple[int, ...] = ()):
    deadline = time.monotonic() + within
    while leftovers(run_id, exclude) and time.monotonic() < deadline:
        time.sleep(0.05)
    assert not leftovers(run_id, exclude), [p.cmdline()[:3] for p in leftovers(run_id, exclude)]
    for child in psutil.Process().children():  # reaped too: no zombie of ours
        if child.pid not in exclude:
            with contextlib.suppress(psutil.NoSuchProcess):
                assert "agent_process" not in " ".join(child.cmdline()), child


def agent_pid(number: int) -> int:
    """The pid of agent ``number`` among this process's children."""
    for child in psutil.Process().children():
        cmdline = child.cmdline()
        if "formationkit.deploy.agent_process" in cmdline:
            if json.loads(cmdline[-1])["spec"]["agent"] == number:
                return child.pid
    raise AssertionError(f"no agent {number}")


# -- transport: configuration, keys, messages ---------------------------------------------------


def test_session_configs_stay_on_loopback():
    world = tp.session_config("world", "tcp/127.0.0.1:7501")
    agent = tp.session_config("agent", "tcp/127.0.0.1:7501")
    for config in (world, agent):
        assert config["mode"] == "peer"
        assert config["scouting"]["multicast"]["enabled"] is False
        assert config["scouting"]["gossip"]["enabled"] is False
        tp.check_loopback(config)
    assert world["listen"]["endpoints"] == ["tcp/127.0.0.1:7501"]
    assert world["connect"]["endpoints"] == []
    assert agent["listen"]["endpoints"] == []
    assert agent["connect"]["endpoints"] == ["tcp/127.0.0.1:7501"]
    for endpoint in ("tcp/0.0.0.0:7501", "tcp/192.168.1.7:7501", "tcp/[::]:7501", "tcp/host:1"):
        with pytest.raises(FormationError, match="not on loopback") as error:
            tp.session_config("world", endpoint)
        assert endpoint in str(error.value) and error.value.field == "endpoint"
    remote = tp.session_config("agent", "tcp/192.168.1.7:7501", allow_remote=True)
    assert remote["connect"]["endpoints"] == ["tcp/192.168.1.7:7501"]
    assert tp.is_loopback("::1") and tp.is_loopback("localhost")


def test_messages_round_trip_without_pickle():
    for values in (np.arange(6.0).reshape(2, 3), np.array(2.5), np.array([1e-300, -np.inf])):
        data = tp.encode(tp.Kind.MEASUREMENT, agent=3, seq=41, tick=42, t=0.82, values=values)
        assert len(data) == 44 + 4 * values.ndim + 8 * values.size
        msg = tp.decode(data)
        assert (msg.kind, msg.agent, msg.seq, msg.tick, msg.t) == (
            tp.Kind.MEASUREMENT,
            3,
            41,
            42,
            0.82,
        )
        assert abs(msg.wall - time.time()) < 5.0
        np.testing.assert_array_equal(msg.values, values)
    error = tp.decode(tp.encode(tp.Kind.ERROR, agent=2, text="agent 2: boom"))
    assert error.text == "agent 2: boom" and error.values is None
    assert tp.decode(tp.encode(tp.Kind.TICK, seq=5, count=3)).count == 3
    with pytest.raises(FormationError, match="magic"):
        tp.decode(b"XX" + bytes(60))


def test_keys_of_a_run():
    keys = tp.Keys("run-1")
    assert keys.measurement(2, "relative_position", 3) == "fk/run-1/m/2/relative_position/3"
    assert keys.command(2) == "fk/run-1/u/2" and keys.commands == "fk/run-1/u/*"
    assert keys.to_agent(4) == "fk/run-1/ctl/world/4" and keys.broadcast == "fk/run-1/ctl/world"
    with pytest.raises(FormationError, match="run id"):
        tp.Keys("a/b")
    with pytest.raises(FormationError, match="kind"):
        keys.measurement(1, "own*", 0)


# -- faults -----------------------------------------------------------------------------------


def reference_faults(faults: Faults, links, steps):
    """The documented fault model, one link and one step at a time."""
    rng = np.random.default_rng(faults.seed)
    draws = np.stack([rng.random((4, len(links))) for _ in range(steps)])
    lost = np.zeros((steps, len(links)), bool)
    delay = np.zeros((steps, len(links)), int)
    for j, link in enumerate(links):
        c = faults.links.get(link, faults.default)
        bad = False
        for k in range(steps):
            u_loss, u_move, u_burst, u_delay = draws[k, :, j]
            if c.burst is not None and k:
                bad = u_move >= c.burst.p_bad_to_good if bad else u_move < c.burst.p_good_to_bad
            burst_loss = (
                0.0 if c.burst is None else (c.burst.loss_bad if bad else c.burst.loss_good)
            )
            lost[k, j] = u_loss < c.loss or u_burst < burst_loss
            delay[k, j] = -1 if lost[k, j] else c.delay + int(u_delay * (c.random_delay + 1))
    return lost, delay


def test_fault_model_is_seeded_and_has_its_rates():
    links = [(1, "own_position", 0), (2, "relative_position", 0), (3, "relative_position", 1)]
    burst = GilbertElliott(p_good_to_bad=0.05, p_bad_to_good=0.25, loss_good=0.0, loss_bad=1.0)
    faults = Faults(
        default=LinkFaults(loss=0.1, random_delay=3),
        links={links[1]: LinkFaults(delay=2, burst=burst), links[2]: LinkFaults()},
        seed=11,
    )
    lost, delay = faults.sample(links, 40000)
    ref_lost, ref_delay = reference_faults(faults, links, 3000)
    np.testing.assert_array_equal(lost[:3000], ref_lost)
    np.testing.assert_array_equal(delay[:3000], ref_delay)
    assert abs(lost[:, 0].mean() - 0.1) < 0.01
    assert sorted(set(delay[:, 0]) - {-1}) == [0, 1, 2, 3]
    assert abs(lost[:, 1].mean() - 0.05 / 0.30) < 0.02  # the chain's stationary bad share
    edges = np.flatnonzero(np.diff(np.r_[0, lost[:, 1].astype(int), 0]))
    assert abs(np.diff(edges)[::2].mean() - 1 / 0.25) < 0.4  # mean burst length 1 / p_bg
    assert set(delay[:, 1]) == {-1, 2} and not lost[:, 2].any()
    again, _ = faults.sample(links, 40000)
    other, _ = Faults(faults.default, faults.links, seed=12).sample(links, 40000)
    assert (again == lost).all() and not (other == lost).all()


@pytest.mark.parametrize(
    ("make", "field"),
    [
        (lambda: LinkFaults(loss=1.5), "faults.loss"),
        (lambda: LinkFaults(delay=-1), "faults.delay"),
        (lambda: LinkFaults(random_delay=1.5), "faults.random_delay"),
        (lambda: GilbertElliott(0.1, 2.0), "faults.burst.p_bad_to_good"),
    ],
)
def test_bad_faults_are_named(make, field):
    with pytest.raises(FormationError) as error:
        make()
    assert error.value.field == field and "\n" not in str(error.value)


@pytest.mark.parametrize(
    ("options", "field"),
    [
        ({"mode": "fast"}, "mode"),
        ({"on_failure": "explode"}, "on_failure"),
        ({"command_timeout": -1.0}, "command_timeout"),
        ({"deadline": 1.5}, "deadline"),
        ({"agent_spec": {"factory": "no_colon"}}, "agent_spec.factory"),
        ({"faults": Faults(links={(9, "own_position", 0): LinkFaults()})}, "links"),
    ],
)
def test_bad_arguments_are_named(options, field):
    agent_spec = options.pop("agent_spec", spec(2))
    with pytest.raises(FormationError) as error:
        run_deployment(toys.ChainWorld(n_agents=2), agent_spec, 5, **options)
    assert error.value.field == field and "\n" not in str(error.value)


# -- runs -------------------------------------------------------------------------------------


class SocketWatch(toys.ChainWorld):
    """Records, at step 5, every inet socket of this process and of its agents."""

    def record(self, t, commands, lost):
        super().record(t, commands, lost)
        if len(self.commands) == 5:
            procs = [psutil.Process(), *psutil.Process().children()]
            self.sockets = [(p.pid, c) for p in procs for c in p.net_connections(kind="inet")]
            self.agents_seen = len(procs) - 1


def test_lockstep_equals_the_plain_loop_and_stays_on_loopback():
    n, steps = 4, 120
    world = SocketWatch(n_agents=n, seed=3)
    assert isinstance(world, WorldSide) and isinstance(toys.make_agent(1, n_agents=n), AgentSide)
    result = deploy(world, steps)
    plain = toys.plain_run(toys.ChainWorld(n_agents=n, seed=3), {"n_agents": n}, steps)
    np.testing.assert_allclose(np.array(world.states), np.array(plain.states), rtol=0, atol=1e-12)
    np.testing.assert_allclose(result.commands, np.array(plain.commands), rtol=0, atol=1e-12)
    assert result.received.all() and not result.lost.any() and not result.failures
    assert result.missed_deadlines == 0 and np.isfinite(result.latency).all()
    assert result.links == [(i + 1, k, r) for i in range(n) for k, r in world.links(i + 1)]
    assert world.agents_seen == n and world.sockets
    for _, conn in world.sockets:
        assert conn.type == socket.SOCK_STREAM, conn  # no UDP: no scouting
        for address in (conn.laddr, conn.raddr):
            if address:
                assert ipaddress.ip_address(address.ip).is_loopback, conn
    assert result.start_time > 0 and all(rss and rss > 0 for rss in result.agent_rss)


def test_lockstep_with_faults_follows_the_seeded_model():
    n, steps = 4, 150
    burst = GilbertElliott(p_good_to_bad=0.1, p_bad_to_good=0.3)
    faults = Faults(
        default=LinkFaults(loss=0.15, random_delay=2),
        links={(2, "relative_position", 0): LinkFaults(delay=3, burst=burst)},
        seed=7,
    )
    world = toys.ChainWorld(n_agents=n, seed=5)
    result = deploy(world, steps, faults=faults)
    lost, delay = reference_faults(faults, result.links, steps)
    np.testing.assert_array_equal(result.lost, lost)
    np.testing.assert_array_equal(result.delay, delay)
    np.testing.assert_array_equal(np.array(world.lost), lost)
    assert 0.05 < lost.mean() < 0.4
    plain = toys.plain_run(toys.ChainWorld(n_agents=n, seed=5), {"n_agents": n}, steps, lost, delay)
    np.testing.assert_allclose(np.array(world.states), np.array(plain.states), rtol=0, atol=1e-12)
    clean = toys.plain_run(toys.ChainWorld(n_agents=n, seed=5), {"n_agents": n}, steps)
    assert np.abs(np.array(clean.states) - np.array(plain.states)).max() > 1e-6


class KillAt(toys.ChainWorld):
    """SIGKILLs agent ``victim`` after recording step ``at``."""

    victim, at = 2, 10

    def record(self, t, commands, lost):
        super().record(t, commands, lost)
        if len(self.commands) == self.at + 1:
            os.kill(agent_pid(self.victim), signal.SIGKILL)


@pytest.mark.parametrize("on_failure", ["zero", "hold"])
def test_an_agent_killed_mid_run_is_failed_and_the_others_go_on(on_failure):
    n, steps = 4, 40
    world = KillAt(n_agents=n)
    result = deploy(world, steps, on_failure=on_failure)
    [failure] = result.failures
    assert failure.agent == 2 and failure.reason == "killed by SIGKILL"
    assert failure.step in (11, 12) and failure.t == pytest.approx(failure.step * world.period)
    k = failure.step
    others = [0, 2, 3]
    assert result.received[:, others].all() and not result.received[k:, 1].any()
    held = np.zeros(2) if on_failure == "zero" else result.commands[k - 1, 1]
    np.testing.assert_array_equal(result.commands[k:, 1], np.broadcast_to(held, (steps - k, 2)))
    assert np.abs(result.commands[k:, 0]).min() > 0


def test_a_hung_agent_times_out_in_lockstep():
    hangs = spec(3, special=3, special_args={"hang_at": 5})
    result = deploy(toys.ChainWorld(n_agents=3), 12, hangs, command_timeout=0.5)
    [failure] = result.failures
    assert (failure.agent, failure.step) == (3, 5)
    assert failure.reason == "no command for step 5 in 0.5 s"
    assert result.received[:, :2].all() and not result.received[5:, 2].any()


def test_realtime_times_the_loop():
    n, steps, period = 4, 100, 0.02
    world = toys.ChainWorld(n_agents=n, period=period)
    start = time.perf_counter()
    result = deploy(world, steps, mode="realtime")
    assert time.perf_counter() - start >= steps * period * 0.95
    assert result.wall_time == pytest.approx(steps * period, rel=0.2)
    assert 0 < result.latency_percentile(50) <= result.latency_percentile(99)
    assert result.latency_percentile(50) < 0.9 * period
    assert result.missed_deadlines <= steps * n // 20  # a loaded machine may miss a few
    assert not result.failures


def test_realtime_holds_the_commands_it_misses():
    n, steps = 3, 60
    # agent 2 sleeps 30 ms (past the 18 ms deadline) at every 10th step
    slow = spec(n, special=2, special_args={"sleep": 0.03, "sleep_every": 10})
    result = deploy(toys.ChainWorld(n_agents=n), steps, slow, mode="realtime")
    slept = [k for k in range(steps) if k % 10 == 9]
    assert not result.received[slept, 1].any() and not result.failures
    assert result.missed_deadlines >= len(slept)
    assert result.late_commands >= len(slept) - 1  # the last step's comes after the end
    for k in slept:
        np.testing.assert_array_equal(result.commands[k, 1], result.commands[k - 1, 1])
    late = result.arrival[slept[:-1], 1]  # the last step's comes after the end
    assert (late > 0.015).all() and (result.latency[slept[:-1]] >= late).all()
    assert np.isnan(result.arrival[slept[-1], 1]) and np.isnan(result.latency[slept[-1]])


class Explodes(toys.ChainWorld):
    def advance(self, t, commands):
        if len(self.commands) == 4:
            raise RuntimeError("the plant blew up")
        super().advance(t, commands)


def test_an_exception_in_the_world_ends_every_agent():
    run_id = uuid.uuid4().hex[:12]
    start = time.monotonic()
    with pytest.raises(RuntimeError, match="the plant blew up"):
        run_deployment(Explodes(n_agents=3), spec(3), 20, pythonpath=[TESTS], run_id=run_id)
    assert_no_processes(run_id)
    assert time.monotonic() - start < 10.0


def test_a_factory_that_raises_is_one_line_naming_the_agent():
    run_id = uuid.uuid4().hex[:12]
    with pytest.raises(FormationError) as error:
        run_deployment(
            toys.ChainWorld(n_agents=3),
            spec(3, "failing_agent", bad=2),
            10,
            pythonpath=[TESTS],
            run_id=run_id,
        )
    message = str(error.value)
    assert message == (
        "agent: agent 2: factory deploy_toys:failing_agent raised RuntimeError: "
        "toy factory refuses agent 2"
    )
    assert "\n" not in message
    assert_no_processes(run_id)


def test_a_port_in_use_is_one_line_naming_it():
    with socket.socket() as busy:
        busy.bind(("127.0.0.1", 0))
        busy.listen()
        port = busy.getsockname()[1]
        run_id = uuid.uuid4().hex[:12]
        with pytest.raises(FormationError) as error:
            run_deployment(toys.ChainWorld(n_agents=2), spec(2), 5, port=port, run_id=run_id)
    message = str(error.value)
    assert message == f"port: port {port} is already in use (tcp/127.0.0.1:{port})"
    assert "\n" not in message and error.value.field == "port"
    assert_no_processes(run_id)


# -- the world as a process: killed, stopped, interrupted ---------------------------------------

WORLD = textwrap.dedent(
    """
    import sys
    import deploy_toys as toys
    from formationkit.deploy.runtime import run_deployment

    class Loud(toys.ChainWorld):
        def record(self, t, commands, lost):
            super().record(t, commands, lost)
            if len(self.commands) == 5:
                print("running", flush=True)

    spec = {"factory": "deploy_toys:make_agent", "args": {"n_agents": 3}}
    try:
        run_deployment(Loud(n_agents=3), spec, 3000, mode="realtime", run_id=sys.argv[1],
                       heartbeat_timeout=float(sys.argv[2]), stop_timeout=1.0)
    except KeyboardInterrupt:
        print("interrupted", flush=True)
        sys.exit(130)
    """
)


def start_world(run_id: str, heartbeat_timeout: float = 5.0) -> subprocess.Popen:
    """A world process running the chain in real time, once its agents are running."""
    env = dict(
        os.environ, PYTHONPATH=os.pathsep.join([str(TESTS), os.environ.get("PYTHONPATH", "")])
    )
    world = subprocess.Popen(
        [sys.executable, "-c", WORLD, run_id, str(heartbeat_timeout)],
        stdout=subprocess.PIPE,
        text=True,
        env=env,
    )
    ready, _, _ = select.select([world.stdout], [], [], 30.0)
    if not ready or world.stdout.readline().strip() != "running":
        world.kill()
        world.wait(5)
        pytest.fail("the world process did not start running")
    assert len(leftovers(run_id, exclude=(world.pid,))) == 3
    return world


def test_agents_die_with_a_sigkilled_world():
    run_id = uuid.uuid4().hex[:12]
    world = start_world(run_id)
    world.kill()
    world.wait(5)
    assert_no_processes(run_id, within=2.0)  # parent-death signal: at once


def test_agents_leave_a_stopped_world_after_the_heartbeat_timeout():
    run_id = uuid.uuid4().hex[:12]
    world = start_world(run_id, heartbeat_timeout=1.0)
    try:
        world.send_signal(signal.SIGSTOP)
        start = time.monotonic()
        assert_no_processes(run_id, within=5.0, exclude=(world.pid,))
        assert time.monotonic() - start >= 0.5
    finally:
        world.kill()
        world.wait(5)
    assert_no_processes(run_id)


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT])
def test_a_signalled_world_ends_its_agents(sig):
    run_id = uuid.uuid4().hex[:12]
    world = start_world(run_id)
    world.send_signal(sig)
    try:  # the world's end takes ~2 s (stop_timeout + 2 KILL_GRACE); 15 s leaves room for load
        assert world.wait(15.0) == 130
    finally:
        world.kill()
        world.wait(5)
    assert world.stdout.read().strip().endswith("interrupted")
    assert_no_processes(run_id)
