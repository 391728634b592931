"""One agent of a deployment: ``python -m formationkit.deploy.agent_process CONFIG``, and its loop.

``CONFIG`` is the JSON object :func:`formationkit.deploy.runtime.run_deployment` writes:
``run_id``, ``endpoint``, ``allow_remote``, ``heartbeat_timeout``, ``connect_timeout``,
``parent_pid``, ``spec`` (``{"factory": "module:function", "args": {...}, "agent": i}``, agent
numbered 1..N) and ``links`` (``[[kind, row], ...]``, as ``WorldSide.links(i)`` gives them).

The process, in order (:func:`main`):

1. asks for ``SIGKILL`` when its parent dies and ignores ``SIGINT`` (the world ends it; see
   :mod:`formationkit.deploy.processes`);
2. opens a zenoh peer session to the world and subscribes to its links and its control keys;
3. builds its :class:`~formationkit.deploy.runtime.AgentSide` by calling
   ``function(agent=i, **args)``: an exception is reported to the world and as one line on
   stderr (``agent i: factory m:f raised KeyError: 'x'``), and the process exits with 3;
4. reports ready, then runs :func:`agent_loop` until the world says stop (exit 0), the world
   is silent for ``heartbeat_timeout`` s (exit 2) or its side raises (reported; exit 1).
"""

from __future__ import annotations

import importlib
import json
import os
import queue
import signal
import sys

import numpy as np

from formationkit.deploy import transport as tp
from formationkit.workers import die_with_parent


class AgentExit(Exception):
    """The agent ends: ``status`` is its exit status; the message its one-line reason."""

    def __init__(self, message: str, status: int):
        super().__init__(message)
        self.status = status


def stacked(held: list, by_kind: dict[str, list[int]]) -> dict[str, np.ndarray]:
    """The measurement dict of an agent: kind -> its held rows of that kind, stacked in order."""
    return {kind: np.stack([held[j] for j in rows]) for kind, rows in by_kind.items()}


def agent_loop(side, inbox, command_pub, links, number: int, heartbeat_timeout: float) -> None:
    """Answer the world's ticks until it says stop.

    Every link holds the newest value received (by step ``seq``; an older, delayed message
    does not replace a newer one). A tick (or the start) is acted on once the ``count`` link
    messages delivered with it have arrived; a tick overtaken by a newer one still waiting in
    the inbox is skipped, so a slow agent answers the newest step. Raises :class:`AgentExit`.
    """
    held: list = [None] * len(links)
    held_seq = [-(2**62)] * len(links)
    by_kind: dict[str, list[int]] = {}
    for j, (kind, _) in enumerate(links):
        by_kind.setdefault(kind, []).append(j)
    counts: dict[int, int] = {}
    start = tick = None
    while True:
        try:
            j, data = inbox.get(timeout=heartbeat_timeout)
        except queue.Empty:
            text = f"agent {number}: no word from the world in {heartbeat_timeout} s"
            raise AgentExit(text, 2) from None
        msg = tp.decode(data)
        if msg.kind is tp.Kind.STOP:
            return
        if msg.kind is tp.Kind.MEASUREMENT:
            counts[msg.tick] = counts.get(msg.tick, 0) + 1
            if msg.seq >= held_seq[j]:
                held[j], held_seq[j] = msg.values, msg.seq
        elif msg.kind is tp.Kind.START:
            start = msg
        elif msg.kind is tp.Kind.TICK:
            tick = msg
        if start is not None and counts.get(start.tick, 0) >= start.count:
            side.reset(start.t, stacked(held, by_kind))
            start = None
        if start is not None or tick is None or counts.get(tick.tick, 0) < tick.count:
            continue
        if not inbox.empty():
            continue  # something newer may be there: read it first
        u = np.asarray(side.step(tick.t, stacked(held, by_kind)), dtype=float)
        command_pub.put(tp.encode(tp.Kind.COMMAND, agent=number, seq=tick.seq, t=tick.t, values=u))
        counts = {k: c for k, c in counts.items() if k > tick.tick}
        tick = None


def one_line(error: BaseException) -> str:
    """``Type: first line of the message`` of an exception."""
    text = str(error).strip().splitlines()
    return f"{type(error).__name__}: {text[0]}" if text else type(error).__name__


def build_side(spec: dict):
    """Import ``spec["factory"]`` (``"module:function"``) and call it with ``agent`` and args."""
    module, _, name = spec["factory"].partition(":")
    try:
        function = getattr(importlib.import_module(module), name)
        return function(agent=spec["agent"], **spec.get("args", {}))
    except Exception as error:  # the factory's own error, whatever it is, named on one line
        text = f"agent {spec['agent']}: factory {spec['factory']} raised {one_line(error)}"
        raise AgentExit(text, 3) from error


def run_agent(config: dict) -> None:
    """Connect, build the side, report ready and run :func:`agent_loop` (see the module)."""
    number = int(config["spec"]["agent"])
    links = [(str(kind), int(row)) for kind, row in config["links"]]
    keys = tp.Keys(config["run_id"])
    session = tp.open_session(
        tp.session_config(
            "agent",
            config["endpoint"],
            allow_remote=config.get("allow_remote", False),
            connect_timeout=config.get("connect_timeout", 10.0),
        )
    )
    try:
        inbox: queue.SimpleQueue = queue.SimpleQueue()
        subs = []
        for j, (kind, row) in enumerate(links):
            subs.append(session.declare_subscriber(
                keys.measurement(number, kind, row),
                lambda sample, j=j: inbox.put((j, sample.payload.to_bytes())),
            ))  # fmt: skip
        for key in (keys.to_agent(number), keys.broadcast):
            subs.append(session.declare_subscriber(
                key, lambda sample: inbox.put((-1, sample.payload.to_bytes()))
            ))  # fmt: skip
        command_pub = tp.publisher(session, keys.command(number))
        report = tp.publisher(session, keys.from_agent(number))
        if not tp.wait_matched(report, config.get("connect_timeout", 10.0)):
            raise AgentExit(f"agent {number}: the world never subscribed to its reports", 2)
        try:
            side = build_side(config["spec"])
        except AgentExit as error:
            report.put(tp.encode(tp.Kind.ERROR, agent=number, text=str(error)))
            raise
        report.put(tp.encode(tp.Kind.READY, agent=number))
        try:
            agent_loop(side, inbox, command_pub, links, number, config["heartbeat_timeout"])
        except AgentExit:
            raise
        except Exception as error:
            text = f"agent {number}: {one_line(error)}"
            report.put(tp.encode(tp.Kind.ERROR, agent=number, text=text))
            raise AgentExit(text, 1) from error
    finally:
        session.close()


def main(argv: list[str] | None = None) -> int:
    """The process entry: guard against orphaning, run the agent, one line on stderr on error.

    Returns the exit status (0 stopped, 1 error, 2 the world went silent, 3 start error).
    """
    argv = sys.argv[1:] if argv is None else argv
    config = json.loads(argv[0])
    die_with_parent(config.get("parent_pid"))
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        run_agent(config)
    except AgentExit as error:
        print(error, file=sys.stderr, flush=True)
        return error.status
    except Exception as error:  # anything else, on one line too
        print(f"agent {config['spec']['agent']}: {one_line(error)}", file=sys.stderr, flush=True)
        return 1
    return 0


if __name__ == "__main__":
    status = main()
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(status)  # never wait at interpreter exit on a zenoh runtime thread
