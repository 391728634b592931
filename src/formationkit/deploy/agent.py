"""One agent's share of a law: fed only what that agent measures, with its own state alone.

Agent i of a distributed law reads the rows of the measurements that agent i makes (its
own rows of own kinds, the sensing edges ``(i, j)``, its station ranges) and keeps agent
i's rows of the law's internal state: :func:`formationkit.sim.check_locality` proves that
its command and its state's rate read nothing else. :class:`AgentController` runs exactly
that: the law's step on a measurement whose other rows are a constant (:data:`FILL`), and
a state whose other agents' rows are the constant state the law starts from on those
constants; it keeps agent i's row of the command and of each per-agent leaf of the state
(leaves whose leading axis is the agent), and the whole of the other leaves. The N agent
controllers stepped side by side give the whole formation's :class:`Controller` commands
(tests/test_controller.py checks every built-in law to 1e-12).

The law's program is the whole formation's, with the other agents' inputs constants that
XLA folds where it can: an agent's step costs at most the formation's.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from formationkit.deploy.controller import Packing, SampledLaw, built_scenario
from formationkit.errors import FormationError
from formationkit.measurements import Measurements

FILL = 1.0
"""The value of the rows an agent does not measure: any finite constant does (agent i's
outputs do not depend on them); one keeps norms and ranges away from zero."""


def measured_rows(loop, agent: int) -> tuple[dict[str, np.ndarray], tuple[tuple[str, int], ...]]:
    """What agent ``agent`` (1-based) measures of what ``loop``'s law reads.

    Returns ``({kind: positions in the reading plan's layout}, links)``: ``links`` are
    ``(kind, sensor row)`` of each row, in the order the positions stack them (kinds in plan
    order); kinds of which the agent makes no row are left out.
    """
    positions, links = {}, []
    for kind, rows in loop.plan():
        mine = np.nonzero(loop.sensor.measurers(kind, rows) == agent - 1)[0]
        if mine.size:
            positions[kind] = mine
            sensor_rows = mine if rows is None else np.asarray(rows)[mine]
            links += [(kind, int(r)) for r in sensor_rows]
    return positions, tuple(links)


class AgentController(SampledLaw):
    """Agent ``agent``'s share of a loop's law, compiled once, NumPy in and out.

    Parameters
    ----------
    loop:
        A :class:`~formationkit.sim.ClosedLoop`; :meth:`from_scenario` makes one.
    agent:
        The agent, 1-based.
    period:
        The sampling period (s), as for :class:`~formationkit.deploy.Controller`.

    Attributes
    ----------
    links:
        ``(kind, row)`` of each measurement row agent i makes, in the order
        :attr:`layout` stacks them: ``row`` is the sensor's row (a sensing-edge position,
        the agent, or an (agent, station) pair ``a M + s``), all zero-based.
    layout:
        ``{kind: shape}`` of agent i's measurements (kinds it makes no row of left out).
    """

    def __init__(self, loop, agent: int, *, period: float):
        super().__init__(loop, period=period)
        n = loop.n_agents
        if isinstance(agent, bool) or not isinstance(agent, int | np.integer):
            raise FormationError(f"must be an agent number 1..{n}, got {agent!r}", field="agent")
        if not 1 <= agent <= n:
            raise FormationError(f"must be one of 1..{n}, got {agent}", field="agent")
        self.agent = int(agent)
        sensor = loop.sensor
        self._full_shapes = {
            kind: self.kind_shape(kind, sensor.rows(kind) if rows is None else len(rows))
            for kind, rows in self.plan
        }
        self._positions, self.links = measured_rows(loop, self.agent)
        self.layout = {k: self.kind_shape(k, len(p)) for k, p in self._positions.items()}
        self._partial = tuple((kind, rows) for kind, rows in self.plan if rows is not None)
        # the constant state the others' rows hold: the law's start on constant measurements
        fill = {k: jnp.full(s, FILL) for k, s in self._full_shapes.items()}
        z_fill = loop.law.init(Measurements(fill, self._partial))
        leaves, self._z_tree = jax.tree_util.tree_flatten(z_fill)
        bad = [k for k, a in enumerate(leaves) if not np.all(np.isfinite(np.asarray(a)))]
        if bad:
            raise FormationError(
                f"law {loop.law.name!r} starts from a non-finite state on constant measurements; "
                "an agent controller cannot stand in for the others",
                field="agent",
            )
        self._z_fill = leaves
        self._own = [jnp.ndim(a) >= 1 and jnp.shape(a)[0] == n for a in leaves]
        self._packing = Packing(self._mine(leaves))
        t = jax.ShapeDtypeStruct((), jnp.float64)
        y = tuple(jax.ShapeDtypeStruct(s, jnp.float64) for s in self.layout.values())
        z = self._packing.spec()
        self._step = self.traced(self._agent_step).lower(t, t, y, z).compile()
        self._init = self.traced(self._agent_init).lower(y).compile()
        self._z = None  # until reset() gives agent i's first measurement

    @classmethod
    def from_scenario(
        cls,
        name_or_file: str,
        agent: int,
        overrides: list[str] | None = None,
        *,
        period: float | None = None,
    ) -> AgentController:
        """Agent ``agent`` (1-based) of a built-in scenario or a scenario file.

        ``period`` defaults to the scenario's ``simulation.dt``.
        """
        scenario, built = built_scenario(name_or_file, overrides)
        period = scenario.simulation.dt if period is None else period
        return cls(built.loop, agent, period=period)

    def _mine(self, leaves) -> list:
        """Agent i's rows of the per-agent leaves, the other leaves whole."""
        i = self.agent - 1
        return [a[i] if own else a for a, own in zip(leaves, self._own, strict=True)]

    def _whole(self, mine) -> list:
        """The formation's leaves: the constant state with agent i's rows in place."""
        i = self.agent - 1
        return [
            fill.at[i].set(a) if own else a
            for a, fill, own in zip(mine, self._z_fill, self._own, strict=True)
        ]

    def _measurements(self, values: tuple) -> Measurements:
        full = {k: jnp.full(s, FILL) for k, s in self._full_shapes.items()}
        for (kind, positions), value in zip(self._positions.items(), values, strict=True):
            full[kind] = full[kind].at[positions].set(value)
        return Measurements(full, self._partial)

    def _agent_step(self, t, dt, values, z_packed):
        z_mine = self._packing.unpack(z_packed)
        z = jax.tree_util.tree_unflatten(self._z_tree, self._whole(z_mine))
        u, z_next = self.law.step(t, self._measurements(values), z, dt)
        mine = self._mine(jax.tree_util.tree_leaves(z_next))
        return u[self.agent - 1], self._packing.pack(mine)

    def _agent_init(self, values):
        z = self.law.init(self._measurements(values))
        return self._packing.pack(self._mine(jax.tree_util.tree_leaves(z)))

    def step(self, t: float, measurements: dict, dt: float | None = None) -> np.ndarray:
        """Agent i's command ``(m,)`` to hold from ``t`` (after :meth:`reset`); see
        :meth:`SampledLaw.step`."""
        if self._z is None:
            raise FormationError(
                f"agent {self.agent}: reset(first measurement) before the first step",
                field="measurements",
            )
        return super().step(t, measurements, dt)

    def reset(self, measurements: dict) -> None:
        """Start again: agent i's state from its first measurement (kinds of :attr:`layout`)."""
        self._count = 0
        self._z = self._init(self.values(measurements))

    def local(self, measurements: dict) -> dict:
        """Agent i's rows of the whole formation's measurements (a dict in the layout of
        :attr:`Controller.layout` of the same loop)."""
        out = {}
        for kind, positions in self._positions.items():
            if kind not in measurements:
                raise FormationError(f"missing {kind!r}", field="measurements")
            value = np.asarray(measurements[kind], dtype=np.float64)
            if value.shape != self._full_shapes[kind]:
                raise FormationError(
                    f"must have shape {self._full_shapes[kind]}, got {value.shape}",
                    field=f"measurements.{kind}",
                )
            out[kind] = value[positions]
        return out
