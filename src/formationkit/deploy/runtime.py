"""The world's loop of ``formationkit deploy``: one world process, one OS process per agent.

:func:`run_deployment` runs a :class:`WorldSide` (plant and sensors) here and one
:class:`AgentSide` per agent in its own process (:mod:`formationkit.deploy.agent_process`),
over zenoh on loopback (:mod:`formationkit.deploy.transport`). Each step ``k`` the world
measures at ``t_k = t0 + k period``, publishes every link message of every live agent, then a
tick to each agent; the agent steps its side on what it holds and publishes its command. Modes:

- ``"lockstep"``: the world waits for every live agent's command of step k (at most
  ``command_timeout`` s; an agent that does not answer is failed and killed), then advances.
  The run equals a plain loop of the same sampled-data system.
- ``"realtime"``: step k starts ``k period`` s of wall time after the first; a command not in
  by ``deadline * period`` s after the start is a missed deadline and the agent's last
  command is held (``command_timeout`` s without any command fails the agent).

Faults (:class:`Faults`) are drawn once per run from a seed, per link, at the world side: a
lost message is never sent, a delayed one is sent ``d`` steps later; an agent keeps the newest
value it has received of each link. An agent whose process dies, reports an error, or stays
silent is failed: its command is zeroed (``on_failure="zero"``) or held (``"hold"``); the
others go on; :attr:`DeploymentResult.failures` says when and which.

Agents are numbered 1..N wherever one is named (``WorldSide.links(agent)``, the factory's
``agent``, :class:`Faults` links, :attr:`DeploymentResult.links`, messages, keys, errors,
:class:`AgentFailure`) and 0-based only as array rows (``commands[k, i]`` is agent i + 1).
"""

from __future__ import annotations

import contextlib
import json
import os
import queue
import threading
import time
import uuid
from collections import defaultdict
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import numpy as np

from formationkit.deploy import processes as procs
from formationkit.deploy import transport as tp
from formationkit.deploy.processes import AgentFailure
from formationkit.deploy.transport import Faults, GilbertElliott, Link, LinkFaults
from formationkit.errors import FormationError

__all__ = ["AgentFailure", "AgentSide", "DeploymentResult", "Faults", "GilbertElliott"]
__all__ += ["LinkFaults", "WorldSide", "run_deployment"]
MODES = ("lockstep", "realtime")


@runtime_checkable
class AgentSide(Protocol):
    """What lives in one agent's process: its share of the controller."""

    def reset(self, t0: float, measurement: dict[str, np.ndarray]) -> None:
        """Start at ``t0`` from ``measurement`` (kind -> that agent's rows, stacked)."""

    def step(self, t: float, measurement: dict[str, np.ndarray]) -> np.ndarray:
        """The agent's command, shape ``(input_dim,)``, at ``t`` from what it holds."""


@runtime_checkable
class WorldSide(Protocol):
    """What lives in the world process: the plant and the sensors of every agent."""

    n_agents: int
    period: float
    input_dim: int

    def links(self, agent: int) -> list[tuple[str, int]]:
        """The ``(kind, row)`` messages agent ``agent`` (1..N) receives, in order."""

    def measure(self, t: float) -> dict[tuple[str, int], np.ndarray]:
        """Every ``(kind, row)`` message's value at ``t``."""

    def advance(self, t: float, commands: np.ndarray) -> None:
        """Hold ``commands`` (N, m) over ``[t, t + period)``; integrate the plant."""

    def record(self, t: float, commands: np.ndarray, lost: np.ndarray) -> None:
        """Keep what the world keeps of step t; ``lost`` is bool per link of the run."""


@dataclass
class DeploymentResult:
    """What the world measured of a run (the trajectory itself is the world's ``record``).

    ``commands`` (steps, N, m) are the commands applied; ``received`` (steps, N) whether each
    came in time; ``lost``/``delay`` (steps, L) the fault draws per link of ``links``;
    ``arrival`` (steps, N) s from a step's first publish to each command's receipt, late ones
    too (NaN if never), and ``latency`` (steps,) its maximum over the agents live at the step
    (NaN if one never came): the loop latency;
    ``missed_deadlines`` counts (step, agent) pairs without a command in time (real time),
    ``late_commands`` those that came after; ``failures`` the failed agents; ``start_time`` s
    from starting the processes to all ready (``ready_times`` per agent); ``agent_rss`` bytes
    per agent just before the stop (None once exited); ``world_rss`` this process's then;
    ``wall_time`` s of the steps.
    """

    mode: str
    run_id: str
    endpoint: str
    times: np.ndarray
    commands: np.ndarray
    received: np.ndarray
    links: list[Link]
    lost: np.ndarray
    delay: np.ndarray
    arrival: np.ndarray
    latency: np.ndarray
    missed_deadlines: int
    late_commands: int
    failures: list[AgentFailure]
    start_time: float
    ready_times: np.ndarray
    agent_rss: list[int | None]
    world_rss: int | None
    wall_time: float

    def latency_percentile(self, q: float) -> float:
        """The ``q``-th percentile of the loop latency over complete steps, in seconds."""
        done = self.latency[np.isfinite(self.latency)]
        return float(np.percentile(done, q)) if done.size else float("nan")


def _check(world, agent_spec, steps, mode, on_failure, deadline, **timeouts) -> None:
    """Refuse a bad argument of :func:`run_deployment` with a one-line error naming it."""
    if mode not in MODES:
        raise FormationError(f"{mode!r} is not one of {MODES}", field="mode")
    if on_failure not in ("zero", "hold"):
        raise FormationError(f"{on_failure!r} is not 'zero' or 'hold'", field="on_failure")
    if not isinstance(steps, int) or steps < 1:
        raise FormationError(f"{steps!r} is not a positive whole number", field="steps")
    if not (np.isfinite(world.period) and world.period > 0):
        raise FormationError(f"{world.period!r} is not a positive time", field="world.period")
    factory = agent_spec.get("factory") if isinstance(agent_spec, dict) else None
    if not isinstance(factory, str) or factory.count(":") != 1:
        raise FormationError(f"{factory!r} is not 'module:function'", field="agent_spec.factory")
    for name, value in timeouts.items():
        if not (isinstance(value, int | float) and np.isfinite(value) and value > 0):
            raise FormationError(f"{value!r} is not a positive number of seconds", field=name)
    if not (isinstance(deadline, int | float) and 0 < deadline <= 1):
        raise FormationError(f"{deadline!r} is not in (0, 1] periods", field="deadline")
    try:
        json.dumps(agent_spec.get("args", {}))
    except (TypeError, ValueError) as error:
        raise FormationError(f"is not JSON-able: {error}", field="agent_spec.args") from None


def run_deployment(
    world: WorldSide,
    agent_spec: dict,
    steps: int,
    *,
    mode: str = "lockstep",
    faults: Faults | None = None,
    t0: float = 0.0,
    on_failure: str = "zero",
    port: int | None = None,
    endpoint: str | None = None,
    allow_remote: bool = False,
    run_id: str | None = None,
    pythonpath: Sequence[str | os.PathLike] = (),
    command_timeout: float = 5.0,
    start_timeout: float = 60.0,
    stop_timeout: float = 2.0,
    deadline: float = 0.9,
    heartbeat: float = 0.25,
    heartbeat_timeout: float = 5.0,
) -> DeploymentResult:
    """Run ``steps`` periods of ``world`` with one agent process per agent; every agent has
    ended when this returns or raises (see :mod:`formationkit.deploy.processes`).

    ``agent_spec`` is ``{"factory": "module:function", "args": {...}}`` (JSON-able): agent i's
    process (i = 1..N) calls ``function(agent=i, **args)``; ``pythonpath`` goes in front of the
    children's ``PYTHONPATH``. ``mode`` is ``"lockstep"`` or ``"realtime"``; ``faults`` the
    links' :class:`Faults` (none by default); ``t0`` the first step's time; ``on_failure``
    ``"zero"`` or ``"hold"`` a failed agent's command.

    Network: the world listens on ``tcp/127.0.0.1:<port>`` (a free port if ``port`` is None)
    and the agents connect to it; ``endpoint`` (``"tcp/HOST:PORT"``) names another one on
    purpose, refused off loopback unless ``allow_remote=True``. ``run_id`` (random by default)
    prefixes every key. A port in use is a one-line :class:`FormationError` naming the port.

    Times, in seconds: ``start_timeout`` for every agent to be ready (a factory that raises is a
    one-line error naming the agent) and for the first lockstep command; ``command_timeout``
    for a command in lockstep (and of silence in real time) before the agent is failed;
    ``deadline``, in periods, for a command in real time; ``heartbeat`` between the world's
    heartbeats; ``heartbeat_timeout`` of silence after which an agent exits; ``stop_timeout``
    for the agents to exit at the end before they are terminated.
    """
    _check(world, agent_spec, steps, mode, on_failure, deadline, command_timeout=command_timeout,
           start_timeout=start_timeout, stop_timeout=stop_timeout, heartbeat=heartbeat,
           heartbeat_timeout=heartbeat_timeout)  # fmt: skip
    faults = faults or Faults()
    run_id = run_id or uuid.uuid4().hex[:12]
    endpoint = endpoint or f"tcp/{tp.LOOPBACK}:{port if port is not None else tp.free_port()}"
    config = tp.session_config("world", endpoint, allow_remote=allow_remote)
    n, period = world.n_agents, float(world.period)
    links_of = [[(str(k), int(r)) for k, r in world.links(i + 1)] for i in range(n)]
    table: list[Link] = [(i + 1, k, r) for i in range(n) for k, r in links_of[i]]
    stream = faults.stream(table)
    keys = tp.Keys(run_id)
    session = tp.open_session(config)
    stop_beat, subs = threading.Event(), []
    try:
        inbox: queue.SimpleQueue = queue.SimpleQueue()

        def hear(sample):
            inbox.put((time.perf_counter(), sample.payload.to_bytes()))

        subs = [session.declare_subscriber(k, hear) for k in (keys.commands, keys.from_agents)]
        pubs = [tp.publisher(session, keys.measurement(a, k, r)) for a, k, r in table]
        ctl = [tp.publisher(session, keys.to_agent(i + 1)) for i in range(n)]
        bcast, beat = tp.publisher(session, keys.broadcast), tp.publisher(session, keys.broadcast)
        procs.Heartbeat(beat, heartbeat, stop_beat).start()
        base = dict(run_id=run_id, endpoint=endpoint, allow_remote=allow_remote,
                    heartbeat_timeout=heartbeat_timeout, connect_timeout=start_timeout,
                    parent_pid=os.getpid())  # fmt: skip
        spec = {"factory": agent_spec["factory"], "args": dict(agent_spec.get("args", {}))}
        configs = [base | {"spec": spec | {"agent": i + 1}, "links": links_of[i]} for i in range(n)]
        with procs.termination_as_interrupt(), procs.AgentGroup(pythonpath, stop_timeout) as group:
            try:
                started = time.perf_counter()
                agents = group.start(configs)
                try:
                    ready = procs.wait_ready(agents, inbox, pubs + ctl, start_timeout)
                except FormationError:
                    procs.end_processes(agents, 0.0)  # not in the run yet: no stop to wait for
                    raise
                loop = _Loop(world, agents, inbox, pubs, ctl, table, stream, steps, mode)
                loop.options = (on_failure, command_timeout, deadline, start_timeout)
                loop.run(steps, t0)
                rss = [procs.rss_bytes(a.pid) if a.exit_status() is None else None for a in agents]
            finally:
                with contextlib.suppress(Exception):
                    bcast.put(tp.encode(tp.Kind.STOP))
        return DeploymentResult(
            mode, run_id, endpoint, t0 + np.arange(steps) * period, loop.commands,
            loop.received, table, loop.lost, loop.delay, loop.arrival, loop.latency,
            loop.missed, loop.late,
            loop.failures, float(ready.max() - started), ready - started, rss,
            procs.rss_bytes(os.getpid()), loop.wall,
        )  # fmt: skip
    finally:
        stop_beat.set()
        with contextlib.suppress(Exception):
            for sub in subs:
                sub.undeclare()
        session.close()


class _Loop:
    """The world's steps: publish, collect commands, record, advance; failures as they come."""

    def __init__(self, world, agents, inbox, pubs, ctl, table, stream, steps, mode):
        self.world, self.agents, self.inbox, self.pubs, self.ctl = world, agents, inbox, pubs, ctl
        self.table, self.stream = table, stream
        self.lost = np.zeros((steps, len(table)), bool)
        self.delay = np.zeros((steps, len(table)), np.int32)
        self.mode = mode
        n, m = world.n_agents, world.input_dim
        self.commands = np.zeros((steps, n, m))
        self.received = np.zeros((steps, n), bool)
        self.latency = np.full(steps, np.nan)
        self.arrival = np.full((steps, n), np.nan)
        self.sent = np.zeros(steps)
        self.live_at = np.zeros((steps, n), bool)
        self.last = np.zeros((n, m))
        self.heard = np.zeros(n)
        self.watch = procs.Supervisor(agents)
        self.live, self.failures = self.watch.live, self.watch.failures
        self.missed = self.late = 0
        self.options = ("zero", 5.0, 0.9, 60.0)  # on_failure, command_timeout, deadline, start

    def run(self, steps: int, t0: float) -> None:
        """Reset every agent on the measurement at ``t0``, then run ``steps`` steps."""
        period, self.start = float(self.world.period), self.watch.start
        self.heard[:] = self.start
        pending: dict[int, list] = defaultdict(list)
        values = self.world.measure(t0)
        for i in range(self.world.n_agents):
            mine = [j for j, link in enumerate(self.table) if link[0] == i + 1]
            for j in mine:
                self.pubs[j].put(tp.encode(tp.Kind.MEASUREMENT, agent=i + 1, seq=-1, tick=-1,
                                           t=t0, values=values[self.table[j][1:]]))  # fmt: skip
            self.ctl[i].put(tp.encode(tp.Kind.START, agent=i + 1, tick=-1, t=t0, count=len(mine)))
        for k in range(steps):
            t, begin = t0 + k * period, self.start + k * period
            if self.mode == "realtime":
                time.sleep(max(0.0, begin - time.perf_counter()))
            if k:
                values = self.world.measure(t)
            self.lost[k], self.delay[k] = self.stream.next()
            sent = self.sent[k] = time.perf_counter()
            for j, (_, kind, row) in enumerate(self.table):
                if not self.lost[k, j]:
                    pending[k + self.delay[k, j]].append((j, k, values[(kind, row)]))
            counts = np.zeros(self.world.n_agents, int)
            for j, seq, value in pending.pop(k, []):
                i = self.table[j][0] - 1
                if i in self.live:
                    self.pubs[j].put(tp.encode(tp.Kind.MEASUREMENT, agent=i + 1, seq=seq, tick=k,
                                               t=t0 + seq * period, values=value))  # fmt: skip
                    counts[i] += 1
            for i in sorted(self.live):
                self.ctl[i].put(tp.encode(tp.Kind.TICK, agent=i + 1, seq=k, tick=k, t=t,
                                          count=int(counts[i])))  # fmt: skip
            self._collect(k, t, sent, begin)
            commands = self.last.copy()
            if self.options[0] == "zero":
                commands[[i for i in range(len(commands)) if i not in self.live]] = 0.0
            self.commands[k] = commands
            self.world.record(t, commands, self.lost[k].copy())
            self.world.advance(t, commands)
        self.wall = time.perf_counter() - self.start
        for k in range(steps):
            mine = self.arrival[k, self.live_at[k]]
            if mine.size and np.isfinite(mine).all():
                self.latency[k] = mine.max()

    def _collect(self, k: int, t: float, sent: float, begin: float) -> None:
        """Gather step k's commands until all live agents answered or the time is up."""
        _, timeout, fraction, first = self.options
        m, lockstep = self.world.input_dim, self.mode == "lockstep"
        timeout = first if k == 0 and lockstep else timeout  # a compiled side compiles at step 0
        end = sent + timeout if lockstep else begin + fraction * float(self.world.period)
        got: dict[int, float] = {}
        polled = 0.0
        while self.live - set(got):
            now = time.perf_counter()
            if now >= end:
                break
            if now - polled > 0.02:
                polled = now
                self.watch.poll(k, t)
            with contextlib.suppress(queue.Empty):
                received, data = self.inbox.get(timeout=min(end - now, 0.02))
                msg = tp.decode(data)
                i = msg.agent - 1
                if i not in self.live:
                    continue
                if msg.kind is tp.Kind.ERROR:
                    self.watch.fail(i, k, t, msg.text or "reported an error")
                elif msg.kind is tp.Kind.COMMAND and msg.seq != k:
                    self.late += 1
                    if 0 <= msg.seq < k:
                        self.arrival[msg.seq, i] = received - self.sent[msg.seq]
                elif msg.kind is tp.Kind.COMMAND:
                    u = msg.values
                    if getattr(u, "shape", None) != (m,):
                        why = f"command shape {getattr(u, 'shape', None)} is not ({m},)"
                        self.watch.fail(i, k, t, why, kill=True)
                        continue
                    got[i], self.last[i], self.heard[i] = received, u, received
                    self.arrival[k, i] = received - sent
                    self.received[k, i] = True
        missing = sorted(self.live - set(got))
        now = time.perf_counter()
        for i in missing:
            if lockstep or now - self.heard[i] > timeout:
                self.watch.fail(i, k, t, f"no command for step {k} in {timeout} s", kill=True)
            else:
                self.missed += 1
        self.live_at[k, sorted(self.live)] = True
