"""What travels between the world process and the agent processes of ``formationkit deploy``.

What lives here: the zenoh session configuration (as data, so that a test can read it), the
key expressions of a run, the binary encoding of a message, and the links' fault model
(:class:`Faults`: delay, loss, bursty loss, drawn from a seed; the world applies it).

**Network.** Every session is a zenoh *peer* with no router, no multicast scouting and no
gossip: the world listens on one explicit endpoint (``tcp/127.0.0.1:<port>`` by default) and
every agent connects to it and listens on nothing. An endpoint whose host is not a loopback
address is refused unless the caller passes ``allow_remote=True`` on purpose, so by default
nothing a deployment sends leaves the loopback interface (:func:`check_loopback`).

**Keys** (:class:`Keys`), per run id, with agents numbered 1..N as in every message:

- ``fk/<run>/m/<agent>/<kind>/<row>``: one measurement link (world to agent);
- ``fk/<run>/u/<agent>``: the agent's command (agent to world);
- ``fk/<run>/ctl/world``: control broadcast by the world (heartbeat, stop);
- ``fk/<run>/ctl/world/<agent>``: control for one agent (start, tick);
- ``fk/<run>/ctl/agent/<agent>``: control from one agent (ready, error).

**Messages** (:func:`encode`, :func:`decode`): a 44-byte little-endian header (magic ``FK``,
version, type, agent, rank, step ``seq``, delivery step ``tick``, run time ``t``, wall clock
``wall``, ``count``), the shape (``rank`` uint32) and the float64 values in C order; an error
carries UTF-8 text instead. No pickle: a message is data only.
"""

from __future__ import annotations

import ipaddress
import json
import re
import socket
import struct
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from enum import IntEnum
from typing import Any, NamedTuple

import numpy as np

from formationkit.errors import FormationError

LOOPBACK = "127.0.0.1"
VERSION = 1
_HEAD = struct.Struct("<2sBBHBxqqddI")
_MAGIC = b"FK"
_CHUNK = re.compile(r"^[A-Za-z0-9_.\-]+$")


class Kind(IntEnum):
    """The type of a message (one byte of the header)."""

    MEASUREMENT = 1  # one link's value; seq = the step it was measured at, tick = delivered at
    COMMAND = 2  # an agent's command of step seq
    TICK = 3  # step seq is published: count = link messages delivered to this agent at tick
    START = 4  # reset at t with the count link messages of tick -1
    STOP = 5  # the run is over: exit
    HEARTBEAT = 6  # the world is alive
    READY = 7  # the agent is built and subscribed
    ERROR = 8  # the agent failed: the text says why


class Message(NamedTuple):
    """A decoded message: the header's fields and its values (or text)."""

    kind: Kind
    agent: int
    seq: int
    tick: int
    t: float
    wall: float
    count: int
    values: np.ndarray | None
    text: str | None


def encode(
    kind: Kind,
    *,
    agent: int = 0,
    seq: int = 0,
    tick: int = 0,
    t: float = 0.0,
    values: Any = None,
    count: int = 0,
    text: str | None = None,
) -> bytes:
    """Pack a message: the header (stamped with the wall clock now), then values or text.

    ``values`` is converted to a C-ordered float64 array of any shape; ``text`` (errors only)
    is UTF-8. ``agent`` is the agent's number, 1..N (0 for the world).
    """
    if values is None:
        body, rank = (b"" if text is None else text.encode("utf-8")), 0
    else:
        array = np.asarray(values, dtype="<f8")  # tobytes() is C order; 0-d stays 0-d
        body = struct.pack(f"<{array.ndim}I", *array.shape) + array.tobytes()
        rank = array.ndim + 1
    wall = time.time()
    return _HEAD.pack(_MAGIC, VERSION, kind, agent, rank, seq, tick, t, wall, count) + body


def decode(data: bytes) -> Message:
    """Unpack a message made by :func:`encode`; a foreign or truncated one is refused."""
    if len(data) < _HEAD.size:
        raise FormationError(f"a message of {len(data)} bytes is shorter than its header")
    magic, version, kind, agent, rank, seq, tick, t, wall, count = _HEAD.unpack_from(data)
    if magic != _MAGIC or version != VERSION:
        raise FormationError(f"message magic {magic!r} version {version} is not FK {VERSION}")
    kind = Kind(kind)
    body = data[_HEAD.size :]
    if kind is Kind.ERROR:
        return Message(kind, agent, seq, tick, t, wall, count, None, body.decode("utf-8"))
    values = None
    if rank:
        ndim = rank - 1
        shape = struct.unpack_from(f"<{ndim}I", body)
        values = np.frombuffer(body, dtype="<f8", offset=4 * ndim).reshape(shape).copy()
    return Message(kind, agent, seq, tick, t, wall, count, values, None)


class Keys:
    """The key expressions of one run (agents numbered 1..N, as in every message)."""

    def __init__(self, run_id: str):
        if not _CHUNK.match(run_id):
            raise FormationError(f"run id {run_id!r} must be letters, digits, '_', '.', '-'")
        self.root = f"fk/{run_id}"

    def measurement(self, agent: int, kind: str, row: int) -> str:
        """The key of agent ``agent``'s link ``(kind, row)``."""
        if not _CHUNK.match(kind):
            raise FormationError(f"measurement kind {kind!r} cannot be a key chunk")
        return f"{self.root}/m/{agent}/{kind}/{int(row)}"

    def command(self, agent: int) -> str:
        """The key agent ``agent`` publishes its command on."""
        return f"{self.root}/u/{agent}"

    @property
    def commands(self) -> str:
        """Every agent's command key."""
        return f"{self.root}/u/*"

    @property
    def broadcast(self) -> str:
        """The world's control key for every agent (heartbeat, stop)."""
        return f"{self.root}/ctl/world"

    def to_agent(self, agent: int) -> str:
        """The world's control key for one agent (start, tick)."""
        return f"{self.root}/ctl/world/{agent}"

    def from_agent(self, agent: int) -> str:
        """The key one agent reports on (ready, error)."""
        return f"{self.root}/ctl/agent/{agent}"

    @property
    def from_agents(self) -> str:
        """Every agent's report key."""
        return f"{self.root}/ctl/agent/*"


def endpoint_host(endpoint: str) -> str:
    """The host of a zenoh endpoint ``proto/host:port`` (``[::1]`` gives ``::1``)."""
    match = re.match(r"^[a-z0-9\-]+/(\[[^\]]+\]|[^:/#?]+)(:\d+)?", endpoint)
    if not match:
        raise FormationError(f"endpoint {endpoint!r} is not proto/host:port", field="endpoint")
    return match.group(1).strip("[]")


def is_loopback(host: str) -> bool:
    """Whether ``host`` is a loopback address (``localhost`` counts; any other name does not)."""
    try:
        return host == "localhost" or ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def check_loopback(config: dict) -> None:
    """Refuse a session config that could send or accept anything off the loopback interface.

    Checks the mode (peer), that multicast and gossip scouting are off, and that every listen
    and connect endpoint is on a loopback address.
    """
    if config.get("mode") != "peer":
        raise FormationError(f"zenoh mode {config.get('mode')!r} is not 'peer'", field="mode")
    for part in ("multicast", "gossip"):
        if config["scouting"][part]["enabled"] is not False:
            raise FormationError(f"zenoh scouting/{part} is not off", field=f"scouting.{part}")
    for side in ("listen", "connect"):
        for endpoint in config[side]["endpoints"]:
            if not is_loopback(endpoint_host(endpoint)):
                raise FormationError(
                    f"{side} endpoint {endpoint!r} is not on loopback (allow_remote=True names"
                    " other endpoints on purpose)",
                    field="endpoint",
                )


def session_config(
    role: str, endpoint: str, *, allow_remote: bool = False, connect_timeout: float = 10.0
) -> dict:
    """The zenoh config, as data, of the world (``role="world"``) or of an agent.

    The world listens on ``endpoint`` and connects nowhere; an agent listens nowhere and
    connects to ``endpoint`` (giving up after ``connect_timeout`` seconds). Both are peers with
    multicast and gossip scouting off. Unless ``allow_remote``, :func:`check_loopback` must pass.
    """
    if role not in ("world", "agent"):
        raise FormationError(f"role {role!r} is not 'world' or 'agent'", field="role")
    endpoint_host(endpoint)
    world = role == "world"
    config = {
        "mode": "peer",
        "listen": {"endpoints": [endpoint] if world else [], "exit_on_failure": True},
        "connect": {
            "endpoints": [] if world else [endpoint],
            "timeout_ms": int(connect_timeout * 1000),
            "exit_on_failure": True,
        },
        "scouting": {"multicast": {"enabled": False}, "gossip": {"enabled": False}},
        "timestamping": {"enabled": False},
    }
    if not allow_remote:
        check_loopback(config)
    return config


def open_session(config: dict):
    """Open a zenoh session from :func:`session_config`'s data.

    A world endpoint that cannot be bound (a port in use) or an agent that cannot reach the
    world is a one-line :class:`FormationError` naming the endpoint.
    """
    import zenoh

    try:
        return zenoh.open(zenoh.Config.from_json5(json.dumps(config)))
    except zenoh.ZError as error:
        listen = config["listen"]["endpoints"]
        if listen:
            endpoint = listen[0]
            port = endpoint.rsplit(":", 1)[-1]
            if "in use" in str(error):
                message = f"port {port} is already in use ({endpoint})"
            else:
                message = f"port {port} cannot be listened on ({endpoint}): {_first(error)}"
            raise FormationError(message, field="port") from None
        endpoint = config["connect"]["endpoints"][0]
        message = f"cannot connect to the world at {endpoint}: {_first(error)}"
        raise FormationError(message, field="endpoint") from None


def _first(error: BaseException) -> str:
    """The first line of a zenoh error, without its source location."""
    text = str(error).strip()
    return text.splitlines()[0].split(" at /")[0] if text else type(error).__name__


def free_port(host: str = LOOPBACK) -> int:
    """A TCP port on ``host`` that is free now (the OS picks it; another process may take it)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as sock:
        sock.bind((host, 0))
        return sock.getsockname()[1]


def publisher(session, key: str):
    """Declare a publisher as every deployment message is sent: reliable, blocking, batched.

    All messages share one priority, so that two messages from one session to another arrive in
    the order they were put (a tick after the links it counts). They are not ``express``: zenoh
    batches the messages put together (a step's links and tick to one agent), which on loopback
    measured lower latency and about 40 % less CPU per step than one write per message.
    """
    import zenoh

    return session.declare_publisher(
        key,
        congestion_control=zenoh.CongestionControl.BLOCK,
        reliability=zenoh.Reliability.RELIABLE,
        express=False,
    )


def wait_matched(pub, timeout: float) -> bool:
    """Wait (at most ``timeout`` s) until ``pub`` has a matching subscriber; whether it has."""
    deadline = time.monotonic() + timeout
    while not pub.matching_status.matching:
        if time.monotonic() > deadline:
            return False
        time.sleep(0.002)
    return True


# -- faults: the links' model, drawn once per run at the world side --------------------------

Link = tuple[int, str, int]  # (agent 1..N, kind, row)


def _probability(value: float, name: str) -> None:
    if not (isinstance(value, int | float) and 0.0 <= value <= 1.0):
        raise FormationError(f"{value!r} is not a probability in [0, 1]", field=name)


@dataclass(frozen=True)
class GilbertElliott:
    """Bursty loss: a good/bad Markov chain per link (starting good), a loss rate per state."""

    p_good_to_bad: float
    p_bad_to_good: float
    loss_good: float = 0.0
    loss_bad: float = 1.0

    def __post_init__(self):
        for name in ("p_good_to_bad", "p_bad_to_good", "loss_good", "loss_bad"):
            _probability(getattr(self, name), f"faults.burst.{name}")


_CLEAN = GilbertElliott(0.0, 1.0, 0.0, 0.0)


@dataclass(frozen=True)
class LinkFaults:
    """One link's faults: ``delay`` steps always, plus uniform ``{0..random_delay}`` steps per
    message; independent loss with probability ``loss``; optional bursty loss ``burst``."""

    delay: int = 0
    random_delay: int = 0
    loss: float = 0.0
    burst: GilbertElliott | None = None

    def __post_init__(self):
        for name in ("delay", "random_delay"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 0:
                raise FormationError(f"{value!r} is not a count of steps", field=f"faults.{name}")
        _probability(self.loss, "faults.loss")


@dataclass(frozen=True)
class Faults:
    """The faults of a run: ``default`` on every link, ``links`` overriding it per link
    ``(agent 1..N, kind, row)``, drawn from ``numpy.random.default_rng(seed)``."""

    default: LinkFaults = field(default_factory=LinkFaults)
    links: Mapping[Link, LinkFaults] = field(default_factory=dict)
    seed: int = 0

    def stream(self, links: Sequence[Link]) -> FaultStream:
        """The run's faults on ``links``, one step at a time (see :class:`FaultStream`)."""
        return FaultStream(self, links)

    def sample(self, links: Sequence[Link], steps: int) -> tuple[np.ndarray, np.ndarray]:
        """``(lost, delay)``, each ``(steps, len(links))``: the stream's first ``steps`` steps."""
        stream = self.stream(links)
        rows = [stream.next() for _ in range(steps)]
        width = len(links)
        lost = np.array([r[0] for r in rows], bool).reshape(steps, width)
        return lost, np.array([r[1] for r in rows], np.int32).reshape(steps, width)


class FaultStream:
    """The faults of each step in turn, from ``numpy.random.default_rng(faults.seed)``.

    :meth:`next` gives ``(lost, delay)`` of the next step, each ``(L,)``: whether the message
    on link l is lost (independently with ``loss``, or by its Gilbert-Elliott chain, which
    starts good and moves at every step after the first), and else the steps it waits (-1 if
    lost). Each step draws ``rng.random((4, L))`` (rows: loss, chain move, chain loss, delay)
    whatever the settings, so the draws of a link do not depend on the other links' settings.
    """

    def __init__(self, faults: Faults, links: Sequence[Link]):
        unknown = set(faults.links) - set(links)
        if unknown:
            raise FormationError(f"{sorted(unknown)[0]!r} is not a link of the run", field="links")
        self.rng = np.random.default_rng(faults.seed)
        conf = [faults.links.get(link, faults.default) for link in links]
        self.loss = np.array([c.loss for c in conf], float)
        chains = [c.burst or _CLEAN for c in conf]
        names = ("p_good_to_bad", "p_bad_to_good", "loss_good", "loss_bad")
        self.gb, self.bg, self.in_good, self.in_bad = (
            np.array([getattr(c, x) for c in chains], float) for x in names
        )
        self.fixed = np.array([c.delay for c in conf], np.int32)
        self.spread = np.array([c.random_delay for c in conf], np.int32)
        self.bad = np.zeros(len(links), bool)
        self.k = 0

    def next(self) -> tuple[np.ndarray, np.ndarray]:
        """``(lost, delay)`` of the next step."""
        u_loss, u_move, u_burst, u_delay = self.rng.random((4, len(self.loss)))
        if self.k:
            self.bad = np.where(self.bad, u_move >= self.bg, u_move < self.gb)
        self.k += 1
        lost = (u_loss < self.loss) | (u_burst < np.where(self.bad, self.in_bad, self.in_good))
        delay = self.fixed + np.floor(u_delay * (self.spread + 1)).astype(np.int32)
        return lost, np.where(lost, -1, delay).astype(np.int32)
