"""Toy deployment sides in NumPy only, so that a deployment's children need no JAX.

A leader-follower chain of N single integrators ``p_i' = u_i`` in the plane, sampled with a
zero-order hold (``p(t + T) = p(t) + T u``). The sensing graph is the path 1 - 2 - ... - N:
agent i measures the relative positions ``p_j - p_i`` of its path neighbours (rows of
``relative_position``, one per directed edge), and agent 1 also its own position. Each agent
low-passes what it holds (``z += alpha (m - z)``, ``z`` set by ``reset``), and commands

    u_i = gain (goal - z_own)  [agent 1]  +  gain * sum_j (z_ij - (c_j - c_i)),  c_i = (i s, 0).

The children import this module as ``deploy_toys`` (the tests put this folder on their
``PYTHONPATH``); :func:`plain_run` is the same sampled-data loop without processes.
"""

from __future__ import annotations

import time
from collections import defaultdict

import numpy as np


def chain_edges(n_agents: int) -> list[tuple[int, int]]:
    """The directed sensing edges (measurer, measured), 0-based, as rows of relative_position."""
    back = [(i, i - 1) for i in range(1, n_agents)]
    ahead = [(i, i + 1) for i in range(n_agents - 1)]
    return back + ahead


class ChainWorld:
    """The chain's plant and sensors (a ``WorldSide``); keeps every step's state and record."""

    input_dim = 2

    def __init__(self, n_agents: int = 4, period: float = 0.02, seed: int = 0):
        self.n_agents, self.period = n_agents, period
        self.positions = np.random.default_rng(seed).normal(scale=2.0, size=(n_agents, 2))
        self.edges = chain_edges(n_agents)
        self.states = [self.positions.copy()]
        self.commands: list[np.ndarray] = []
        self.lost: list[np.ndarray] = []

    def links(self, agent: int) -> list[tuple[str, int]]:
        """Agent ``agent`` (1..N): its own position if it leads, then its edges' rows."""
        i = agent - 1
        own = [("own_position", 0)] if i == 0 else []
        return own + [("relative_position", e) for e, (a, _) in enumerate(self.edges) if a == i]

    def measure(self, t: float) -> dict[tuple[str, int], np.ndarray]:
        """The leader's position and every edge's relative position."""
        p = self.positions
        out = {("own_position", 0): p[0].copy()}
        out |= {("relative_position", e): p[b] - p[a] for e, (a, b) in enumerate(self.edges)}
        return out

    def advance(self, t: float, commands: np.ndarray) -> None:
        """Zero-order hold over one period, exactly."""
        self.positions = self.positions + self.period * commands
        self.states.append(self.positions.copy())

    def record(self, t: float, commands: np.ndarray, lost: np.ndarray) -> None:
        """Keep the commands applied and the links lost at t."""
        self.commands.append(commands.copy())
        self.lost.append(np.asarray(lost).copy())


class ChainAgent:
    """Agent ``agent`` (1..N) of the chain (an ``AgentSide``); ``sleep`` s every
    ``sleep_every``-th step (0: never) makes it miss real-time deadlines; ``hang_at`` (a step)
    makes it stop answering."""

    def __init__(
        self,
        agent: int,
        n_agents: int,
        gain: float = 1.0,
        alpha: float = 0.5,
        spacing: float = 1.0,
        goal: tuple[float, float] = (5.0, 0.0),
        sleep: float = 0.0,
        sleep_every: int = 0,
        hang_at: int | None = None,
    ):
        i = agent - 1
        self.i, self.gain, self.alpha = i, gain, alpha
        self.goal = np.asarray(goal, float)
        self.neighbours = [j for j in (i - 1, i + 1) if 0 <= j < n_agents]
        self.offsets = np.array([[(j - i) * spacing, 0.0] for j in self.neighbours])
        self.sleep, self.sleep_every, self.hang_at = sleep, sleep_every, hang_at
        self.steps = 0
        self.z: dict[str, np.ndarray] = {}

    def reset(self, t0: float, measurement: dict[str, np.ndarray]) -> None:
        """Start the filter on the first measurement."""
        self.z = {kind: np.array(value, float) for kind, value in measurement.items()}

    def step(self, t: float, measurement: dict[str, np.ndarray]) -> np.ndarray:
        """Filter, then the chain law."""
        if self.hang_at is not None and self.steps >= self.hang_at:
            time.sleep(3600)
        if self.sleep_every and self.steps % self.sleep_every == self.sleep_every - 1:
            time.sleep(self.sleep)
        self.steps += 1
        for kind, value in measurement.items():
            self.z[kind] = self.z[kind] + self.alpha * (value - self.z[kind])
        u = self.gain * np.sum(self.z["relative_position"] - self.offsets, axis=0)
        if "own_position" in self.z:
            u = u + self.gain * (self.goal - self.z["own_position"][0])
        return u


def make_agent(agent: int, special: int | None = None, special_args=None, **args) -> ChainAgent:
    """The factory a spec names: ``{"factory": "deploy_toys:make_agent", "args": {...}}``;
    agent ``special`` gets ``special_args`` too (e.g. ``{"hang_at": 5}``)."""
    return ChainAgent(agent, **args, **(special_args or {} if agent == special else {}))


def failing_agent(agent: int, bad: int = 2, **args) -> ChainAgent:
    """A factory that raises for agent ``bad``."""
    if agent == bad:
        raise RuntimeError(f"toy factory refuses agent {agent}")
    return ChainAgent(agent, **args)


def stacked(held: list, rows: list[int], kinds: list[str]) -> dict[str, np.ndarray]:
    """An agent's measurement dict from the held values of its links (rows of the run)."""
    out: dict[str, list] = {}
    for j in rows:
        out.setdefault(kinds[j], []).append(held[j])
    return {kind: np.stack(values) for kind, values in out.items()}


def plain_run(world: ChainWorld, agent_args: dict, steps: int, lost=None, delay=None):
    """The deployment's sampled-data loop in one process: same reset, same fault semantics
    (a lost message is never delivered, a delayed one d steps later, a link holds its newest
    value by step); returns ``world`` after ``steps`` steps."""
    n = world.n_agents
    agents = [make_agent(i + 1, **agent_args) for i in range(n)]
    table = [(i, kind, row) for i in range(n) for kind, row in world.links(i + 1)]
    kinds = [kind for _, kind, _ in table]
    rows_of = [[j for j, link in enumerate(table) if link[0] == i] for i in range(n)]
    lost = np.zeros((steps, len(table)), bool) if lost is None else lost
    delay = np.zeros((steps, len(table)), int) if delay is None else delay
    values = world.measure(0.0)
    held = [values[(kind, row)] for _, kind, row in table]
    newest = [-1] * len(table)
    for i, agent in enumerate(agents):
        agent.reset(0.0, stacked(held, rows_of[i], kinds))
    pending = defaultdict(list)
    for k in range(steps):
        t = k * world.period
        if k:
            values = world.measure(t)
        for j, (_, kind, row) in enumerate(table):
            if not lost[k, j]:
                pending[k + delay[k, j]].append((j, k, values[(kind, row)]))
        for j, seq, value in pending.pop(k, []):
            if seq >= newest[j]:
                held[j], newest[j] = value, seq
        u = np.stack([a.step(t, stacked(held, rows_of[i], kinds)) for i, a in enumerate(agents)])
        world.record(t, u, lost[k])
        world.advance(t, u)
    return world
