"""Starting, watching and ending the agent processes of a deployment; no process outlives it.

Two guards make an agent die with its world, whatever way the world ends:

1. **Parent-death signal.** The agent process asks Linux, first thing, for ``SIGKILL`` when its
   parent dies (``prctl(PR_SET_PDEATHSIG, SIGKILL)``,
   :func:`formationkit.workers.die_with_parent`),
   then checks that the parent it was started by is still its parent (the world may have died
   before the call). Linux sends the signal when the *thread* that started the child ends, so
   the world starts its agents from the thread that runs the deployment.
2. **Heartbeat.** The world broadcasts a heartbeat every ``heartbeat`` seconds; an agent that
   hears nothing from the world for ``heartbeat_timeout`` seconds exits (a world that is stopped
   or hung rather than dead, or a system without ``prctl``).

The world ends its agents itself on success, failure, exception, ``SIGINT`` or ``SIGTERM``
(:func:`end_processes`): it broadcasts stop, waits ``stop_timeout`` seconds, sends ``SIGTERM``
to the ones left, then ``SIGKILL`` after :data:`KILL_GRACE` seconds and reaps them; so every
agent is gone within ``stop_timeout + 2 * KILL_GRACE`` seconds of the end of the run.
"""

from __future__ import annotations

import contextlib
import json
import os
import queue
import signal
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from formationkit.deploy import transport as tp
from formationkit.errors import FormationError

KILL_GRACE = 0.5


class AgentProcess:
    """One agent's OS process: its ``Popen``, its number (1..N) and its stderr log file."""

    def __init__(self, index: int, popen: subprocess.Popen, log: Path):
        self.index = index
        self.number = index + 1
        self.popen = popen
        self.log = log
        self.started = time.perf_counter()

    @property
    def pid(self) -> int:
        """The OS process id."""
        return self.popen.pid

    def exit_status(self) -> int | None:
        """``None`` while running, else the exit code (``-9`` if killed by ``SIGKILL``)."""
        return self.popen.poll()

    def error_line(self) -> str:
        """The last non-empty line the process wrote to stderr (its one-line error)."""
        try:
            lines = [line for line in self.log.read_text(errors="replace").splitlines() if line]
        except OSError:
            return ""
        return lines[-1].strip() if lines else ""

    def describe_exit(self) -> str:
        """How the process ended, in words (``killed by SIGKILL``, ``exited with status 1``)."""
        code = self.exit_status()
        if code is None:
            return "still running"
        if code < 0:
            return f"killed by {signal.Signals(-code).name}"
        return f"exited with status {code}"


def agent_command(config: dict) -> list[str]:
    """The command line of an agent process given its JSON-able ``config``."""
    return [sys.executable, "-m", "formationkit.deploy.agent_process", json.dumps(config)]


def child_environment(pythonpath: Sequence[str | os.PathLike]) -> dict[str, str]:
    """This process's environment with ``pythonpath`` put in front of ``PYTHONPATH``."""
    env = dict(os.environ)
    parts = [str(Path(p).resolve()) for p in pythonpath]
    if env.get("PYTHONPATH"):
        parts.append(env["PYTHONPATH"])
    if parts:
        env["PYTHONPATH"] = os.pathsep.join(parts)
    return env


class AgentGroup:
    """The agent processes of one run; a context manager that always ends them on exit.

    ``start(configs)`` starts one process per config (agent ``i`` gets ``configs[i]``), each
    with its stderr in a temporary file (read for its one-line error) and its stdout
    discarded; leaving the ``with`` block calls :func:`end_processes` and removes the files.
    """

    def __init__(self, pythonpath: Sequence[str | os.PathLike] = (), stop_timeout: float = 2.0):
        self.env = child_environment(pythonpath)
        self.stop_timeout = stop_timeout
        self.procs: list[AgentProcess] = []
        self._tmp: tempfile.TemporaryDirectory | None = None

    def __enter__(self) -> AgentGroup:
        self._tmp = tempfile.TemporaryDirectory(prefix="fk-deploy-")
        return self

    def start(self, configs: Sequence[dict]) -> list[AgentProcess]:
        """Start every agent process (without waiting for any to be ready)."""
        assert self._tmp is not None, "AgentGroup.start outside its with block"
        for index, config in enumerate(configs):
            log = Path(self._tmp.name) / f"agent-{index + 1}.stderr"
            with open(log, "wb") as err:
                popen = subprocess.Popen(
                    agent_command(config),
                    stdin=subprocess.DEVNULL,
                    stdout=subprocess.DEVNULL,
                    stderr=err,
                    env=self.env,
                    close_fds=True,
                )
            self.procs.append(AgentProcess(index, popen, log))
        return self.procs

    def __exit__(self, *exc) -> None:
        try:
            with deferred_signals():  # a second Ctrl-C does not cut the ending short
                end_processes(self.procs, self.stop_timeout)
        finally:
            if self._tmp is not None:
                self._tmp.cleanup()


def end_processes(procs: Sequence[AgentProcess], timeout: float) -> None:
    """End every process: wait ``timeout`` s for it to exit, then SIGTERM, then SIGKILL; reap.

    Returns within ``timeout + 2 * KILL_GRACE`` seconds (plus the time to reap a killed
    process); every process in ``procs`` has exited and been waited for when it returns.
    """
    deadline = time.monotonic() + timeout
    for sig, grace in ((None, 0.0), (signal.SIGTERM, KILL_GRACE), (signal.SIGKILL, KILL_GRACE)):
        alive = [p for p in procs if p.exit_status() is None]
        if not alive:
            return
        if sig is not None:
            for p in alive:
                with contextlib.suppress(ProcessLookupError):
                    p.popen.send_signal(sig)
            deadline = time.monotonic() + grace
        for p in alive:
            with contextlib.suppress(subprocess.TimeoutExpired):
                p.popen.wait(max(0.0, deadline - time.monotonic()))
    for p in procs:  # SIGKILL cannot be refused: reap what is left
        with contextlib.suppress(subprocess.TimeoutExpired):
            p.popen.wait(5.0)


def kill_process(proc: AgentProcess) -> None:
    """SIGKILL one agent process (a failed one that still runs) and reap it."""
    with contextlib.suppress(ProcessLookupError):
        proc.popen.kill()
    with contextlib.suppress(subprocess.TimeoutExpired):
        proc.popen.wait(5.0)


def rss_bytes(pid: int) -> int | None:
    """The resident set size of process ``pid`` in bytes (``/proc/<pid>/status``), or None."""
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        return None
    return None


@contextlib.contextmanager
def termination_as_interrupt() -> Iterator[None]:
    """Within the block, ``SIGTERM`` raises ``KeyboardInterrupt`` (as ``SIGINT`` does).

    So the world's ``finally`` blocks end the agents on either signal. Outside the main thread
    (where Python cannot install handlers) the block changes nothing.
    """
    try:
        previous = signal.signal(signal.SIGTERM, _raise_interrupt)
    except ValueError:
        yield
        return
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)


@contextlib.contextmanager
def deferred_signals() -> Iterator[None]:
    """Within the block ``SIGINT``/``SIGTERM`` are only noted; after it, one raises
    ``KeyboardInterrupt`` (so that ending the agents is never cut short). Main thread only."""
    got: list[int] = []
    try:
        previous = {s: signal.signal(s, lambda n, f: got.append(n)) for s in _STOPS}
    except ValueError:
        yield
        return
    try:
        yield
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)
        if got:
            _raise_interrupt(got[0], None)


_STOPS = (signal.SIGINT, signal.SIGTERM)


def _raise_interrupt(signum, frame):
    raise KeyboardInterrupt(f"signal {signal.Signals(signum).name}")


def start_error(proc: AgentProcess, text: str | None = None) -> FormationError:
    """The one-line error of an agent that could not start, naming it and why."""
    reason = text or proc.error_line() or proc.describe_exit()
    prefix = f"agent {proc.number}: "
    return FormationError(reason if reason.startswith(prefix) else prefix + reason, field="agent")


class Heartbeat(threading.Thread):
    """A daemon thread putting a heartbeat on ``pub`` every ``every`` s until ``stop`` is set
    (the world's heartbeat: the agents' second guard against outliving it)."""

    def __init__(self, pub, every: float, stop: threading.Event):
        super().__init__(name="fk-heartbeat", daemon=True)
        self.pub, self.every, self.stop = pub, every, stop

    def run(self) -> None:
        while not self.stop.wait(self.every):
            with contextlib.suppress(Exception):
                self.pub.put(tp.encode(tp.Kind.HEARTBEAT))


def wait_ready(agents: Sequence[AgentProcess], inbox, pubs, timeout: float) -> np.ndarray:
    """Wait until every agent reported ready on ``inbox`` and every publisher in ``pubs`` is
    matched; each agent's ``perf_counter`` time of ready. An agent that reports an error or
    exits first, or is not ready in ``timeout`` s, is a one-line error naming it."""
    ready = np.full(len(agents), np.nan)
    deadline = time.monotonic() + timeout
    while np.isnan(ready).any():
        if time.monotonic() > deadline:
            late = [a.number for a in agents if np.isnan(ready[a.index])]
            raise FormationError(f"agents {late} not ready within {timeout} s", field="agent")
        with contextlib.suppress(queue.Empty):
            received, data = inbox.get(timeout=0.02)
            msg = tp.decode(data)
            if msg.kind is tp.Kind.ERROR:
                raise start_error(agents[msg.agent - 1], msg.text)
            if msg.kind is tp.Kind.READY:
                ready[msg.agent - 1] = received
        for a in agents:
            if np.isnan(ready[a.index]) and a.exit_status() is not None:
                raise start_error(a)
    for pub in pubs:
        if not tp.wait_matched(pub, max(0.0, deadline - time.monotonic())):
            raise FormationError(f"no agent subscribed to {pub.key_expr} in time", field="agent")
    return ready


@dataclass(frozen=True)
class AgentFailure:
    """Agent ``agent`` (1..N) failed at step ``step`` (run time ``t``, ``wall`` s into the run)."""

    agent: int
    step: int
    t: float
    wall: float
    reason: str


class Supervisor:
    """Which agents of a run are live; fails one (recording when and why), finds the dead."""

    def __init__(self, agents: Sequence[AgentProcess]):
        self.agents = agents
        self.live = set(range(len(agents)))
        self.failures: list[AgentFailure] = []
        self.start = time.perf_counter()

    def fail(self, i: int, step: int, t: float, reason: str, kill: bool = False) -> None:
        """Mark agent row ``i`` failed at ``step``; SIGKILL its process too if ``kill``."""
        self.live.discard(i)
        self.failures.append(AgentFailure(i + 1, step, t, time.perf_counter() - self.start, reason))
        if kill:
            kill_process(self.agents[i])

    def poll(self, step: int, t: float) -> None:
        """Fail every live agent whose process has exited (``killed by SIGKILL``, ...)."""
        for i in sorted(self.live):
            if self.agents[i].exit_status() is not None:
                self.fail(i, step, t, self.agents[i].describe_exit())
