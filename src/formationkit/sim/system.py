"""The closed loop: plant, sensor and a distributed law (docs/architecture.md).

:class:`ClosedLoop` composes the three parts; :func:`check_locality` proves a law
distributed. The law contract itself is :class:`formationkit.control.Law`, re-exported
here.
"""

from __future__ import annotations

from typing import ClassVar

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from formationkit.control.law import Law
from formationkit.dynamics.plant import Plant
from formationkit.errors import FormationError
from formationkit.measurements import measurement_kind
from formationkit.sensing import Measurements, Sensor
from formationkit.variables import LOOP_VARIABLES, Variable


class ClosedLoop(eqx.Module):
    """Plant, sensor and law; the state is ``(x, z)``.

    Parameters
    ----------
    plant, sensor, law:
        The three parts; their agent counts must agree.
    constraint_edges:
        Directed constraint edges ``(i, j)`` (1-based) whose distance error
        ``d_ij - d_ij*`` is recorded as ``distance_error``; empty for none.
    desired_distance:
        ``d_ij*`` for each constraint edge.
    reference:
        Optional callable ``t -> (N, dim)`` desired positions; when given,
        ``tracking_error = ||p_i - p_i*||`` is recorded for agents in
        ``tracked_agents`` (1-based; default all).
    """

    plant: Plant
    sensor: Sensor
    law: Law
    constraint_edges: tuple[tuple[int, int], ...] = eqx.field(static=True, default=())
    desired_distance: jax.Array | None = None
    reference: object = None
    tracked_agents: tuple[int, ...] = eqx.field(static=True, default=())

    samples: ClassVar[bool] = False
    """False: the law runs continuously (a :class:`~formationkit.sim.deployment.DeployedLoop`
    samples it, and only fixed-step solvers run that)."""

    def __check_init__(self):
        if not self.law.input.accepts(self.plant.input):
            raise FormationError(
                f"law {self.law.name!r} commands {self.law.input.describe()}; plant "
                f"{self.plant.name!r} takes {self.plant.input.describe()}",
                field="plant.model",
            )
        self.plan()  # the law's declared reads are measurements this sensor makes
        n = {self.plant.n_agents, self.sensor.n_agents, self.law.n_agents}
        if len(n) != 1:
            raise FormationError(
                f"n_agents: plant, sensor and law disagree ({self.plant.n_agents}, "
                f"{self.sensor.n_agents}, {self.law.n_agents})"
            )
        if self.constraint_edges and (
            self.desired_distance is None
            or np.shape(self.desired_distance) != (len(self.constraint_edges),)
        ):
            raise FormationError("desired_distance: need one d_ij* per constraint edge")
        bad = [a for a in self.tracked_agents if not 1 <= a <= self.plant.n_agents]
        if bad:
            raise FormationError(
                f"tracked_agents: agent {bad[0]} is not one of 1..{self.plant.n_agents}"
            )

    @property
    def n_agents(self) -> int:
        return self.plant.n_agents

    @property
    def tracked(self) -> tuple[int, ...]:
        """Agents (1-based) whose tracking error is recorded: ``tracked_agents``, or all."""
        return self.tracked_agents or tuple(range(1, self.n_agents + 1))

    def plan(self):
        """The sensor's reading plan for this law (:meth:`Sensor.plan` of :meth:`Law.reads`)."""
        return self.sensor.plan(self.law.reads())

    def observe(self, t, x: dict, noise: dict | None = None) -> Measurements:
        """What the law reads of plant state ``x`` under a noise sample of :meth:`draw_noise`."""
        return self.sensor.observe(t, self.plant.sensed(x), noise, self.plan())

    def initial_state(self, x0: dict, key=None):
        """``(x0, z0)`` with the law's internal state initialised from noise-free measurements.

        ``key`` is accepted for backward compatibility and unused: the measurement is noise-free.
        """
        return (x0, self.law.init(self.observe(0.0, x0)))

    @property
    def noisy(self) -> bool:
        """True if a step draws random numbers (the sensor's noise or dropouts)."""
        return self.sensor.noisy

    def noise_size(self) -> int:
        """Standard normals a step draws (:meth:`Sensor.noise_size` of what the law reads)."""
        return self.sensor.noise_size(self.plant.dim, self.plan())

    def before_step(self, t, state, noise: dict):
        """What happens before a fixed step from ``t``: nothing for a continuous loop."""
        return state

    def step_plant(self, t, before, after, noise: dict, dt: float):
        """``after`` with a :attr:`~formationkit.dynamics.Plant.discrete` plant stepped.

        ``before`` is the state at ``t``, ``after`` the solver's at ``t + dt`` (whose plant
        state, of zero rate, is ``before``'s): the plant :meth:`~formationkit.dynamics.Plant.
        advance` s over the step under the law's command at ``t`` (held), while the law's
        state integrated over it with the measurement of ``t``. A continuous plant's
        ``after`` is returned as it is.
        """
        if not self.plant.discrete:
            return after
        x, z = before
        u = self.law.command(t, self.observe(t, x, noise), z)
        return (self.plant.advance(t, x, u, dt), after[1])

    def draw_noise(self, key) -> dict:
        """One step's measurement noise (:meth:`Sensor.draw_noise`); ``{}`` if noise-free."""
        return self.sensor.draw_noise(key, self.plant.dim, self.plan())

    def noise_of_steps(self, key, steps) -> dict:
        """The noise of steps ``steps`` of a run with ``key``, leading axis the step.

        :meth:`Sensor.noise_of_steps` for what this law reads; ``{}`` if noise-free.
        """
        return self.sensor.noise_of_steps(key, steps, self.plant.dim, self.plan())

    def standard_noise(self, key, steps):
        """The float32 standard normals behind :meth:`noise_of_steps`, ``(len(steps), size)``."""
        return self.sensor.standard_noise(key, steps, self.plant.dim, self.plan())

    def scale_noise(self, z) -> dict:
        """One step's noise from its standard normals (:meth:`standard_noise`)."""
        return self.sensor.scale_noise(z, self.plant.dim, self.plan())

    def rate(self, t, state, key):
        """``(dx/dt, dz/dt)`` with the measurement noise drawn from ``key``."""
        return self.rate_with(t, state, self.draw_noise(key))

    def rate_with(self, t, state, noise: dict):
        """``(dx/dt, dz/dt)`` under a given noise sample of :meth:`draw_noise`.

        The fixed-step integrator draws the sample once per step and passes it
        to every stage, so the noise is held within the step.
        """
        x, z = state
        y = self.observe(t, x, noise)
        u = self.law.command(t, y, z)
        return (self.plant.rate(t, x, u), self.law.rate(t, y, z))

    def reset(self, t, state, key):
        """The law's jumps after a step, measuring with noise drawn from ``key``."""
        return self.reset_with(t, state, self.draw_noise(key))

    def reset_with(self, t, state, noise: dict):
        """The law's jumps after a step under a given noise sample; the plant state is kept."""
        x, z = state
        return (x, self.law.reset(t, self.observe(t, x, noise), z))

    def record(self, t, state, key) -> dict:
        """Everything saved at a record time, by the result contract's names."""
        return self.record_with(t, state, self.draw_noise(key))

    def record_with(self, t, state, noise: dict) -> dict:
        """:meth:`record` under a given noise sample of :meth:`draw_noise`."""
        x, z = state
        y = self.observe(t, x, noise)
        u = self.law.command(t, y, z)
        out = {"position": self.plant.position(x), "control": u}
        out.update(self.plant.records(x, u))
        velocity = self.plant.velocity(x)
        if velocity is not None:
            out["velocity"] = velocity
        out.update(self.plant.state_records(x))
        if self.constraint_edges:
            p = self.plant.position(x)
            i = jnp.array([a - 1 for a, _ in self.constraint_edges])
            j = jnp.array([b - 1 for _, b in self.constraint_edges])
            out["distance_error"] = jnp.linalg.norm(p[i] - p[j], axis=-1) - self.desired_distance
        if self.reference is not None:
            agents = jnp.array([a - 1 for a in self.tracked], dtype=jnp.int32)
            p = self.plant.position(x)[agents]
            out["tracking_error"] = jnp.linalg.norm(p - self.reference(t)[agents], axis=-1)
        out.update(self.law.record(t, y, z))
        return out

    def variables(self) -> dict[str, Variable]:
        """Every variable the loop may record, units final: its own, the plant's, the law's.

        ``{input}`` in a unit becomes the plant's input units; ``control`` is labelled by
        the input's component names (``input`` dim) when they are not the space axes.
        """
        out = dict(LOOP_VARIABLES)
        if self.plant.input.names:
            out["control"] = Variable(("agent", "input"), *_units_and_name(out["control"]))
        out.update(self.plant.variables())
        out.update(self.law.variables)
        units = self.plant.input.units
        return {name: v.with_input_units(units) for name, v in out.items()}

    def record_dims(self) -> dict[str, tuple[str, ...]]:
        """Dimension names (after ``time``) of every variable of :meth:`variables`."""
        return {name: v.dims for name, v in self.variables().items()}


def _units_and_name(v: Variable) -> tuple[str, str, bool]:
    return v.units, v.long_name, v.error


def _check_reads_own_rows(loop, state, t, atol: float) -> None:
    """FormationError naming the measurement when agent i's outputs read a row i does not make."""
    n = loop.n_agents
    x, z = state
    y = loop.observe(t, x)
    plan = dict(loop.plan())

    def outputs(values):
        yy = Measurements(values, y.partial)
        rates = jax.tree_util.tree_leaves(loop.law.rate(t, yy, z))
        per_agent = [r for r in rates if jnp.ndim(r) and r.shape[0] == n]
        return [loop.law.command(t, yy, z), *per_agent]

    jac = jax.jit(jax.jacfwd(outputs))(y.values)
    for k, by_kind in enumerate(jac):
        what = "command" if k == 0 else "internal state"
        for kind, block in by_kind.items():
            value = y.values[kind]
            out_rank = block.ndim - value.ndim
            dep = np.abs(np.asarray(block))
            dep = dep.reshape(n, -1, value.shape[0], _size(value.shape[1:])).max(axis=(1, 3))
            dep = np.where(np.isfinite(dep), dep, 0.0)  # non-finite: the state check names it
            who = loop.sensor.measurers(kind, plan.get(kind))
            foreign = dep * (who[None, :] != np.arange(n)[:, None])
            if out_rank >= 1 and foreign.max(initial=0.0) > atol:
                i, r = np.unravel_index(int(np.argmax(foreign)), foreign.shape)
                row = ""
                if measurement_kind(kind).rows == "edge":
                    edge = int(plan[kind][r]) if plan.get(kind) else int(r)
                    row = f" on sensing edge {loop.sensor.edges[edge]}"
                raise FormationError(
                    f"locality: agent {i + 1}'s {what} reads {kind}{row} measured by agent "
                    f"{int(who[r]) + 1} (|derivative| = {foreign[i, r]:.3g}), not its own"
                )


def _size(shape) -> int:
    return int(np.prod(shape, dtype=int))


def check_locality(loop: ClosedLoop, state, t: float = 0.0, atol: float = 1e-12) -> dict:
    """Prove a law distributed: agent i's command and state read agent j only if i senses j.

    Differentiates, with ``jax.jacfwd`` through the noise-free sensor (measuring the
    rows the law declares in :meth:`Law.reads`, as the simulator does), the
    command ``u`` and the law's state rate ``dz/dt`` with respect to every
    per-agent plant variable (position, velocity, heading, ...) and every
    per-agent entry of the law's state ``z`` (leaves whose leading axis is the
    agent), at ``state``. Each block ``(i, j)`` with ``j`` outside ``{i} | N_i``
    (the sensing neighbours of i) must be zero to ``atol``. Leaves of ``z``
    without a leading agent axis are not per-agent and are not checked.

    First, the same derivatives are taken with respect to the measurements themselves:
    agent i may read only the rows it measures (its own rows of own kinds, the
    sensing edges ``(i, j)`` of edge kinds, its own ranges), so a law that reads
    another agent's reading is refused naming the measurement, even where the
    sensing graph would let agent i sense that agent.

    Returns
    -------
    dict
        ``{"max_violation": float, "dependencies": {agent: sorted agents it depends on}}``.

    Raises
    ------
    FormationError
        Naming the first agent whose command or internal state reads a measurement
        another agent makes, or depends on an agent it cannot sense, or whose
        derivative is not finite.
    """
    _check_reads_own_rows(loop, state, t, atol)
    n = loop.n_agents
    leaves, treedef = jax.tree_util.tree_flatten(state)
    agent_idx = [k for k, leaf in enumerate(leaves) if jnp.ndim(leaf) and leaf.shape[0] == n]

    def outputs(*agent_leaves):
        full = list(leaves)
        for k, leaf in zip(agent_idx, agent_leaves, strict=True):
            full[k] = leaf
        xx, zz = jax.tree_util.tree_unflatten(treedef, full)
        y = loop.observe(t, xx)  # noise-free, the rows the law declares
        rates = jax.tree_util.tree_leaves(loop.law.rate(t, y, zz))
        per_agent = [r for r in rates if jnp.ndim(r) and r.shape[0] == n]
        return [loop.law.command(t, y, zz), *per_agent]

    inputs = [leaves[k] for k in agent_idx]
    out_shapes = [o.shape for o in jax.eval_shape(outputs, *inputs)]
    # one compiled program instead of op-by-op dispatch
    jac = jax.jit(jax.jacfwd(outputs, argnums=tuple(range(len(inputs)))))(*inputs)
    by_output = []  # the command's dependencies, then each per-agent state rate's
    for out_shape, row in zip(out_shapes, jac, strict=True):
        dep = np.zeros((n, n), dtype=float)
        for block in row:  # shape out_shape + input leaf shape, both led by the agent axis
            rest = _size(block.shape[len(out_shape) + 1 :])
            dep = np.maximum(
                dep, np.abs(np.asarray(block)).reshape(n, -1, n, rest).max(axis=(1, 3))
            )
        by_output.append(dep)
    depends = np.maximum.reduce(by_output)
    if not np.all(np.isfinite(depends)):
        i, j = np.argwhere(~np.isfinite(depends))[0]
        raise FormationError(
            f"locality: agent {i + 1}'s command has a non-finite derivative with respect to "
            f"agent {j + 1}; the check cannot prove it local (guard norms at zero)"
        )
    allowed = np.eye(n, dtype=bool)
    for i, j in loop.sensor.edges:
        allowed[i - 1, j - 1] = True
    violation = np.where(allowed, 0.0, depends)
    worst = float(violation.max(initial=0.0))
    if worst > atol:
        i, j = np.unravel_index(int(np.argmax(violation)), violation.shape)
        what = "command" if by_output[0][i, j] == depends[i, j] else "internal state"
        raise FormationError(
            f"locality: agent {i + 1}'s {what} depends on agent {j + 1} "
            f"(|derivative| = {worst:.3g}), which it does not sense"
        )
    deps = {i + 1: sorted(int(j) + 1 for j in np.nonzero(depends[i] > atol)[0]) for i in range(n)}
    return {"max_violation": worst, "dependencies": deps}
