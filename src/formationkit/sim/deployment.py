"""Deployment effects inside the fixed-step engine: sampling with a hold, delay, loss,
outliers, saturation and agent failure (the scenario's ``[deployment]`` table).

:class:`DeployedLoop` wraps a :class:`~formationkit.sim.ClosedLoop`. Its state is
``(x, (z, d))``: the plant's, the law's and the deployment's ``d`` (the held command, the
message buffers, the loss chains, which agents have failed). Every ``steps_per_sample``
engine steps, before the step (:meth:`DeployedLoop.before_step`), the law samples:

1. the sensor measures the rows the law reads (with the run's noise of that step);
2. on the kinds the effects apply to, each row is a message: an outlier adds a gross
   error of fixed size to a fraction of them; a message is lost (independently with
   ``loss``, in bursts by a Gilbert-Elliott chain per row, or because the agent it
   measures has vanished), or arrives ``delay`` (+ a uniform whole number of periods up to
   ``delay_jitter``) later; the law uses each row's newest message that has arrived, and
   holds the last one it used otherwise;
3. the law steps as in a vehicle (:meth:`formationkit.control.Law.step`: the command,
   an Euler step of its state over the period, its jumps); a failed agent's command is
   zero (``stop``, ``vanish``: the agent halts) or its last one (``freeze``);

and between samples the plant integrates under the held command (zero-order hold),
saturated at the actuator (the vehicle's input, after an adapter). The random draws
(loss, jitter, bursts, outliers) are extra standard normals of the run's noise stream, after
the sensor's: step k's are a function of the run's key and k, so batches, sweeps and seeds
work as for sensor noise, and the sensor's own noise is unchanged.
"""

from __future__ import annotations

from typing import ClassVar

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jax.scipy.special import ndtr

from formationkit.dynamics.plant import AdaptedPlant
from formationkit.errors import FormationError
from formationkit.measurements import Measurements, measurement_kind
from formationkit.noise import standard_normals
from formationkit.sim.deployment_settings import DeploymentSettings
from formationkit.sim.system import ClosedLoop
from formationkit.variables import Variable

NEVER = 1e300
"""The arrival of a lost message, and the send time before the first (finite: the engine
checks that the state is finite)."""

FAILED = Variable(("agent",), "1", "1 once the agent has failed ([deployment] failures)")


def _zeros(tree):
    return jax.tree_util.tree_map(jnp.zeros_like, tree)


class DeployedLoop(eqx.Module):
    """A closed loop as deployed: see the module docstring. Build with :func:`deployed`."""

    loop: ClosedLoop
    steps_per_sample: int = eqx.field(static=True)
    period: float = eqx.field(static=True)
    lag: int = eqx.field(static=True)  # constant delay, in samples
    jitter: int = eqx.field(static=True)  # largest random extra delay, in samples
    channel: tuple[str, ...] = eqx.field(static=True)  # kinds the message effects apply to
    has_loss: bool = eqx.field(static=True)
    has_burst: bool = eqx.field(static=True)
    has_outliers: bool = eqx.field(static=True)
    saturation: str | None = eqx.field(static=True)  # "norm", "axis" or None
    failure_agents: tuple[int, ...] = eqx.field(static=True)  # zero-based
    failure_modes: tuple[str, ...] = eqx.field(static=True)
    loss: jax.Array
    burst: jax.Array  # enter, leave, loss_good, loss_bad
    outliers: jax.Array  # fraction, size
    limit: jax.Array
    failure_times: jax.Array

    samples: ClassVar[bool] = True
    """The law runs at sample instants on held messages: fixed-step solvers only."""

    # -- the parts, as the engine and the analysis see them --------------------------------

    law = property(lambda self: self.loop.law)
    plant = property(lambda self: self.loop.plant)
    sensor = property(lambda self: self.loop.sensor)
    n_agents = property(lambda self: self.loop.n_agents)
    reference = property(lambda self: self.loop.reference)
    constraint_edges = property(lambda self: self.loop.constraint_edges)
    tracked = property(lambda self: self.loop.tracked)

    def plan(self):
        return self.loop.plan()

    def observe(self, t, x, noise=None):
        return self.loop.observe(t, x, noise)

    def variables(self) -> dict[str, Variable]:
        out = self.loop.variables()
        if self.failure_agents:
            out["failed"] = FAILED
        return out

    def record_dims(self) -> dict[str, tuple[str, ...]]:
        return {name: v.dims for name, v in self.variables().items()}

    # -- the random draws: the sensor's, then the deployment's -----------------------------

    def _per_row(self, kind: str) -> tuple[int, int]:
        """(uniforms, normals) a row of ``kind`` draws at a sample."""
        vector = measurement_kind(kind).vector
        uniforms = self.has_loss + 2 * self.has_burst + (self.jitter > 0)
        uniforms += self.has_outliers * (1 if vector else 2)
        normals = self.loop.plant.dim if (self.has_outliers and vector) else 0
        return uniforms, normals

    def _rows(self, kind: str) -> int:
        rows = dict(self.plan())[kind]
        return self.sensor.rows(kind) if rows is None else len(rows)

    def _extra_sizes(self) -> dict[str, int]:
        return {k: self._rows(k) * sum(self._per_row(k)) for k in self.channel}

    def noise_size(self) -> int:
        return self.loop.noise_size() + sum(self._extra_sizes().values())

    @property
    def noisy(self) -> bool:
        return self.noise_size() > 0

    def standard_noise(self, key, steps):
        return standard_normals(key, jnp.asarray(steps), self.noise_size())

    def scale_noise(self, z) -> dict:
        base = self.loop.noise_size()
        z = jnp.asarray(z)
        out = {"sensor": self.loop.scale_noise(z[..., :base]) if base else {}, "deployment": {}}
        offset = base
        for kind, size in self._extra_sizes().items():
            part = z[..., offset : offset + size].astype(jnp.float64)
            out["deployment"][kind] = part.reshape(*z.shape[:-1], self._rows(kind), -1)
            offset += size
        return out

    def noise_of_steps(self, key, steps) -> dict:
        if not self.noisy:
            return {}
        return self.scale_noise(self.standard_noise(key, steps))

    def draw_noise(self, key) -> dict:
        noise = self.noise_of_steps(key, jnp.zeros((1,), jnp.uint32))
        return jax.tree_util.tree_map(lambda a: a[0], noise)

    # -- the state ----------------------------------------------------------------------

    def initial_state(self, x0: dict, z0=None):
        """``(x0, (z0, d0))``: the law's state from noise-free measurements, and the
        deployment's: every buffer holding the first measurement, no agent failed."""
        if z0 is None:
            z0 = self.loop.initial_state(x0)[1]
        y0 = self.loop.observe(0.0, x0)
        u0 = jax.eval_shape(self.loop.law.command, 0.0, y0, z0)
        d0 = {
            "k": jnp.zeros(()),
            "s": jnp.zeros(()),
            "u": jnp.zeros(u0.shape),
            "failed": jnp.zeros(self.n_agents),
            "channel": {},
        }
        for kind in self.channel:
            value = jnp.asarray(y0.values[kind], dtype=jnp.float64)
            rows = value.shape[0]
            d0["channel"][kind] = {
                "buffer": jnp.broadcast_to(value, (self.lag + self.jitter + 1, *value.shape)),
                "arrival": jnp.zeros((self.lag + self.jitter + 1, rows)),
                "last": value,
                "last_sent": jnp.full(rows, -NEVER),
                "bad": jnp.zeros(rows),
            }
        return (x0, (z0, d0))

    def before_step(self, t, state, noise: dict):
        """The law's sample at ``t`` when a sample is due, then the step counter."""
        x, (z, d) = state
        due = jnp.mod(d["k"], self.steps_per_sample) == 0
        z, d = jax.lax.cond(due, lambda: self._sample(t, x, z, d, noise), lambda: (z, d))
        return (x, (z, {**d, "k": d["k"] + 1}))

    def _sample(self, t, x, z, d, noise):
        y = self.loop.observe(t, x, noise.get("sensor", {}))
        failed = d["failed"]
        for agent, when in zip(self.failure_agents, self.failure_times, strict=True):
            failed = failed.at[agent].set(jnp.where(t >= when - 1e-9, 1.0, failed[agent]))
        values = dict(y.values)
        channel = {}
        for kind in self.channel:
            draws = noise.get("deployment", {}).get(kind)
            values[kind], channel[kind] = self._messages(kind, values[kind], d, failed, draws)
        u, z_next = self.loop.law.step(t, Measurements(values, y.partial), z, self.period)
        for agent, mode in zip(self.failure_agents, self.failure_modes, strict=True):
            held = d["u"][agent] if mode == "freeze" else jnp.zeros_like(u[agent])
            u = u.at[agent].set(jnp.where(failed[agent] > 0, held, u[agent]))
        return z_next, {**d, "s": d["s"] + 1, "u": u, "failed": failed, "channel": channel}

    def _messages(self, kind, value, d, failed, draws):
        """The rows the law uses of ``kind`` at this sample, and the channel's new state."""
        state = d["channel"][kind]
        s = d["s"]
        rows = value.shape[0]
        n_u, _ = self._per_row(kind)
        u = ndtr(draws[:, :n_u]) if draws is not None else jnp.zeros((rows, 0))
        col = 0
        lost = jnp.zeros(rows, dtype=bool)
        if self.has_loss:
            lost = lost | (u[:, col] < self.loss)
            col += 1
        bad = state["bad"]
        if self.has_burst:
            enter, leave, loss_good, loss_bad = self.burst
            bad = jnp.where(bad > 0, u[:, col] >= leave, u[:, col] < enter).astype(jnp.float64)
            lost = lost | (u[:, col + 1] < jnp.where(bad > 0, loss_bad, loss_good))
            col += 2
        lag = jnp.full(rows, float(self.lag))
        if self.jitter:
            lag = lag + jnp.floor(u[:, col] * (self.jitter + 1)).clip(0, self.jitter)
            col += 1
        if self.has_outliers:
            fraction, size = self.outliers
            hit = u[:, col] < fraction
            if measurement_kind(kind).vector:
                direction = draws[:, n_u:]
                direction = direction / jnp.linalg.norm(direction, axis=-1, keepdims=True)
                value = value + jnp.where(hit[:, None], size * direction, 0.0)
            else:
                value = value + jnp.where(hit, size * jnp.sign(u[:, col + 1] - 0.5), 0.0)
        lost = lost | self._vanished(kind, failed)
        depth = self.lag + self.jitter + 1
        slot = jnp.mod(s, depth).astype(jnp.int32)
        buffer = state["buffer"].at[slot].set(value)
        arrival = state["arrival"].at[slot].set(jnp.where(lost, NEVER, s + lag))
        sent = s - jnp.mod(s - jnp.arange(depth), depth)  # when each slot's message was made
        candidate = jnp.where(arrival <= s, sent[:, None], -NEVER)
        best = jnp.argmax(candidate, axis=0)
        best_sent = jnp.max(candidate, axis=0)
        newer = best_sent > state["last_sent"]
        chosen = buffer[best, jnp.arange(rows)]
        mask = newer.reshape(rows, *([1] * (value.ndim - 1)))
        used = jnp.where(mask, chosen, state["last"])
        last_sent = jnp.where(newer, best_sent, state["last_sent"])
        new = {"buffer": buffer, "arrival": arrival, "last": used, "last_sent": last_sent}
        return used, {**new, "bad": bad}

    def _vanished(self, kind: str, failed):
        """Rows of an edge kind that measure an agent that has vanished."""
        vanish = [
            a for a, m in zip(self.failure_agents, self.failure_modes, strict=True) if m == "vanish"
        ]
        rows = dict(self.plan())[kind]
        if not vanish or measurement_kind(kind).rows != "edge":
            return jnp.zeros(self._rows(kind), dtype=bool)
        target = self.sensor.target if rows is None else self.sensor.target[np.asarray(rows)]
        gone = jnp.zeros(self.n_agents, dtype=bool)
        for agent in vanish:
            gone = gone.at[agent].set(failed[agent] > 0)
        return gone[jnp.asarray(target)]

    # -- what the engine calls ----------------------------------------------------------

    def _applied(self, x, u):
        """The wrapped vehicle's input (adapted plants) or ``u``, saturated; and whether it is
        the wrapped plant's."""
        plant = self.loop.plant
        adapted = isinstance(plant, AdaptedPlant)
        v = plant.wrapped_command(x, u) if adapted else u
        if self.saturation == "norm":
            norm = jnp.linalg.norm(v, axis=-1, keepdims=True)
            v = v * jnp.minimum(1.0, self.limit / jnp.maximum(norm, 1e-300))
        elif self.saturation == "axis":
            v = jnp.clip(v, -self.limit, self.limit)
        return v, adapted

    def rate_with(self, t, state, noise: dict):
        x, (z, d) = state
        v, adapted = self._applied(x, d["u"])
        plant = self.loop.plant
        dx = plant.plant.rate(t, x, v) if adapted else plant.rate(t, x, v)
        halted = jnp.zeros(self.n_agents, dtype=bool)
        for agent, mode in zip(self.failure_agents, self.failure_modes, strict=True):
            if mode != "freeze":
                halted = halted.at[agent].set(d["failed"][agent] > 0)

        def halt(leaf):
            if jnp.ndim(leaf) and leaf.shape[0] == self.n_agents:
                return jnp.where(halted.reshape(-1, *([1] * (leaf.ndim - 1))), 0.0, leaf)
            return leaf

        if self.failure_agents:
            dx = jax.tree_util.tree_map(halt, dx)
        return (dx, (_zeros(z), _zeros(d)))

    def rate(self, t, state, key):
        return self.rate_with(t, state, self.draw_noise(key))

    def step_plant(self, t, before, after, noise: dict, dt: float):
        """A :attr:`~formationkit.dynamics.Plant.discrete` plant's step under the held command
        (a failed agent's is zero or its last, as in :meth:`rate_with`); else ``after``."""
        plant = self.loop.plant
        if not plant.discrete:
            return after
        x, (_, d) = before
        return (plant.advance(t, x, d["u"], dt), after[1])

    def reset_with(self, t, state, noise: dict):
        return state  # the law's jumps are part of its sample

    def record_with(self, t, state, noise: dict) -> dict:
        """The loop's records, with ``control`` the held command as applied (saturated; an
        adapted plant's ``vehicle_input`` saturated) and ``failed`` when agents fail."""
        x, (z, d) = state
        out = self.loop.record_with(t, (x, z), noise.get("sensor", {}) if noise else {})
        v, adapted = self._applied(x, d["u"])
        out["control"] = d["u"] if adapted else v
        if adapted:
            out["vehicle_input"] = v
        if self.failure_agents:
            out["failed"] = d["failed"]
        return out

    def record(self, t, state, key) -> dict:
        return self.record_with(t, state, self.draw_noise(key))


def deployed(loop: ClosedLoop, state0, settings: DeploymentSettings, *, dt: float, duration: float):
    """``(DeployedLoop, state0)`` of ``loop`` under ``settings`` for a run of step ``dt``.

    Raises FormationError naming the ``deployment`` field whose value does not fit the run.
    """
    kinds = [kind for kind, _ in loop.plan()]
    settings.check_against(dt=dt, duration=duration, n_agents=loop.n_agents, kinds=kinds)
    if settings == DeploymentSettings():  # nothing on: the loop as it is, bit for bit
        return loop, state0
    period = dt if settings.period is None else settings.period
    lag = round(settings.delay / period)
    jitter = round(settings.delay_jitter / period)
    has_loss = settings.loss > 0
    messages = has_loss or settings.burst or settings.outliers or lag or jitter
    vanish = any(f.mode == "vanish" for f in settings.failures)
    channel = tuple(settings.kinds or kinds) if (messages or vanish) else ()
    burst = settings.burst
    outliers = settings.outliers
    saturation = settings.saturation
    if saturation is not None and loop.plant.discrete:
        raise FormationError(
            f"plant {loop.plant.name!r} steps itself under its onboard controller, whose "
            "input is not saturated here: bound the law's command ([plant.adapter] limit)",
            field="deployment.saturation",
        )
    limit = 0.0 if saturation is None else (saturation.norm or saturation.axis)
    failures = settings.failures
    out = DeployedLoop(
        loop,
        steps_per_sample=round(period / dt),
        period=float(period),
        lag=lag,
        jitter=jitter,
        channel=channel,
        has_loss=has_loss,
        has_burst=burst is not None,
        has_outliers=outliers is not None,
        saturation=None if saturation is None else ("norm" if saturation.norm else "axis"),
        failure_agents=tuple(f.agent - 1 for f in failures),
        failure_modes=tuple(f.mode for f in failures),
        loss=jnp.asarray(settings.loss),
        burst=jnp.asarray(
            [0.0] * 4
            if burst is None
            else [burst.enter, burst.leave, burst.loss_good, burst.loss_bad]
        ),
        outliers=jnp.asarray(
            [0.0, 0.0] if outliers is None else [outliers.fraction, outliers.size]
        ),
        limit=jnp.asarray(float(limit)),
        failure_times=jnp.asarray([f.time for f in failures], dtype=jnp.float64),
    )
    return out, out.initial_state(state0[0], state0[1])
