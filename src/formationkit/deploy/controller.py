"""A law in a vehicle's own loop: the whole formation's law, compiled once, NumPy in and out.

:class:`Controller` runs a loop's law as a sampled-data controller: each call of
:meth:`Controller.step` reads one sample of the measurements, returns the command to hold
until the next call, and advances the law's internal state by
:meth:`formationkit.control.Law.step` (an Euler step of ``dz/dt`` over the period, then the
law's jumps). :class:`~formationkit.deploy.agent.AgentController` is one agent's share.

Both compile their programs once, ahead of time, when they are made
(``jax.jit(...).lower(...).compile()``): a step takes NumPy arrays or lists of any float
type and a Python float or int time, and never compiles again (:attr:`SampledLaw.traces`
counts the traces of the programs, one each, all at construction). Make the controller
before the vehicle's loop starts: construction is what costs (its compiles take a few
hundred milliseconds), a step then costs tens of microseconds (benchmarks/controller_benchmark.py).
"""

from __future__ import annotations

import abc

import jax
import jax.numpy as jnp
import numpy as np

from formationkit.dynamics.plant import AdaptedPlant
from formationkit.errors import FormationError
from formationkit.measurements import Measurements, measurement_kind


def as_float64(value, name: str, shape: tuple[int, ...]) -> np.ndarray:
    """``value`` as a float64 array of ``shape`` (any array-like of that size); FormationError
    naming ``name`` otherwise."""
    try:
        array = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise FormationError(
            f"must be numbers of shape {shape}, got {str(value)[:60]}", field=name
        ) from None
    if array.shape == shape:
        return array
    if array.size == int(np.prod(shape, dtype=int)) and array.ndim <= len(shape):
        return array.reshape(shape)
    raise FormationError(f"must have shape {shape}, got {array.shape}", field=name)


def built_scenario(name_or_file: str, overrides: list[str] | None):
    """``(scenario, built)`` of a built-in scenario or a scenario file with ``--set`` overrides."""
    from formationkit.scenarios import load_scenario, resolve
    from formationkit.scenarios.build import build

    source, text = resolve(name_or_file)
    scenario = load_scenario(text, source, overrides)
    return scenario, build(scenario, source)


class Packing:
    """The leaves of a law's state as one float64 vector, and back.

    A compiled call costs about a microsecond an argument: a state of nine leaves passed one by
    one made fig5.4's step 2.5 times slower than the same state packed into one vector.
    """

    def __init__(self, leaves):
        self.specs = [(tuple(np.shape(a)), np.dtype(jnp.result_type(a))) for a in leaves]
        self.sizes = [int(np.prod(shape, dtype=int)) for shape, _ in self.specs]

    def pack(self, leaves):
        """One float64 vector of ``leaves`` (traceable)."""
        if not leaves:
            return jnp.zeros(0)
        return jnp.concatenate([jnp.ravel(a).astype(jnp.float64) for a in leaves])

    def unpack(self, vector, xp=jnp) -> list:
        """The leaves of ``vector``, in their shapes and dtypes (``xp``: jnp or np)."""
        out, offset = [], 0
        for (shape, dtype), size in zip(self.specs, self.sizes, strict=True):
            out.append(xp.reshape(vector[offset : offset + size], shape).astype(dtype))
            offset += size
        return out

    def spec(self) -> jax.ShapeDtypeStruct:
        return jax.ShapeDtypeStruct((sum(self.sizes),), jnp.float64)


class SampledLaw(abc.ABC):
    """What both controllers share: a layout of measurements, a law state, a compiled step.

    A final subclass sets :attr:`layout` (``{kind: shape}`` of the measurements a step
    takes), the law state's packing, compiles its step program with :meth:`traced`, and
    gives :meth:`reset`.
    """

    layout: dict[str, tuple[int, ...]]
    period: float
    traces: int

    def __init__(self, loop, *, period: float):
        if isinstance(period, bool) or not isinstance(period, int | float):
            raise FormationError(f"must be a number of seconds, got {period!r}", field="period")
        if not (np.isfinite(period) and period > 0):
            raise FormationError(f"must be > 0 and finite, got {period!r}", field="period")
        self.loop = loop
        self.law = loop.law
        self.period = float(period)
        self.n_agents = loop.n_agents
        self.plan = loop.plan()
        self.input = loop.law.input
        self.traces = 0
        self._count = 0  # steps since the last reset

    def traced(self, function):
        """``jax.jit`` of ``function``, counting its traces in :attr:`traces`."""

        def counted(*args):
            self.traces += 1
            return function(*args)

        return jax.jit(counted)

    def kind_shape(self, kind: str, count: int) -> tuple[int, ...]:
        """The shape of ``count`` rows of ``kind``: ``(count, dim)`` or ``(count,)``."""
        return (count, self.loop.plant.dim) if measurement_kind(kind).vector else (count,)

    def values(self, measurements: dict) -> tuple:
        """The measurements as float64 arrays in :attr:`layout` order, each of its shape."""
        if not isinstance(measurements, dict):
            raise FormationError(
                f"must be a dict of kind -> array, got {type(measurements).__name__}",
                field="measurements",
            )
        missing = [k for k in self.layout if k not in measurements]
        extra = [k for k in measurements if k not in self.layout]
        if missing or extra:
            what = f"missing {missing[0]!r}" if missing else f"unknown kind {extra[0]!r}"
            raise FormationError(
                f"{what}; this controller reads {list(self.layout)}", field="measurements"
            )
        return tuple(
            as_float64(measurements[k], f"measurements.{k}", s) for k, s in self.layout.items()
        )

    @abc.abstractmethod
    def reset(self, measurements: dict) -> None:
        """Start again from a first measurement (the law's ``init``)."""

    @property
    def state(self):
        """The law's internal state now (a pytree of NumPy arrays)."""
        leaves = self._packing.unpack(np.asarray(self._z), xp=np)
        return jax.tree_util.tree_unflatten(self._z_tree, leaves)

    def step(self, t: float, measurements: dict, dt: float | None = None) -> np.ndarray:
        """The command to hold from time ``t``; the law's state advances by ``dt``.

        ``measurements`` maps every kind of :attr:`layout` to its rows (arrays or lists of
        the layout's shape); ``dt`` defaults to :attr:`period`.
        """
        values = self.values(measurements)
        dt = self.period if dt is None else dt
        u, self._z = self._step(np.float64(t), np.float64(dt), values, self._z)
        self._count += 1
        return np.asarray(u)


class Controller(SampledLaw):
    """The whole formation's law as a compiled sampled-data controller.

    Parameters
    ----------
    loop:
        A :class:`~formationkit.sim.ClosedLoop` (its law, its sensor's reading plan, its
        plant's input): :meth:`from_scenario` makes one from a scenario file.
    state0:
        ``(x0, z0)``: the plant state :meth:`reset` measures by default.
    period:
        The sampling period (s): the command is held over it, and the law's state is
        advanced by it unless a step is given its own ``dt``.
    seed:
        Seed of the sensor noise :meth:`measure` adds (the scenario's noise model): the
        k-th measurement since :meth:`reset` has the simulator's noise of step k.

    Attributes
    ----------
    layout:
        ``{kind: shape}`` of the measurements :meth:`step` takes, the sensor's reading plan
        for this law; ``rows[kind]`` says which rows (sensing-edge positions, zero-based
        agents or (agent, station) pairs), ``None`` for every row.
    input, vehicle_input:
        The :class:`~formationkit.dynamics.Input` that :meth:`step` commands (the law's)
        and that :meth:`step_state` returns (the vehicle's, through the scenario's adapter).
    """

    def __init__(self, loop, state0, *, period: float, seed: int = 0):
        super().__init__(loop, period=period)
        self.rows = dict(self.plan)
        self.layout = {
            kind: self.kind_shape(kind, loop.sensor.rows(kind) if rows is None else len(rows))
            for kind, rows in self.plan
        }
        plant = loop.plant
        self.vehicle_input = (plant.plant if isinstance(plant, AdaptedPlant) else plant).input
        self._x0 = state0[0]
        self._key = jax.random.PRNGKey(seed)
        z_leaves, self._z_tree = jax.tree_util.tree_flatten(state0[1])
        self._packing = Packing(z_leaves)
        t = jax.ShapeDtypeStruct((), jnp.float64)
        k = jax.ShapeDtypeStruct((), jnp.uint32)
        y = tuple(jax.ShapeDtypeStruct(s, jnp.float64) for s in self.layout.values())
        z = self._packing.spec()
        x = {n: jax.ShapeDtypeStruct(jnp.shape(a), jnp.float64) for n, a in self._x0.items()}
        self._step = self.traced(self._law_step).lower(t, t, y, z).compile()
        self._sense_program = self.traced(self._sense).lower(t, x, k).compile()
        self._vehicle_program = self.traced(self._vehicle_step).lower(t, t, x, k, z).compile()
        self.reset()

    @classmethod
    def from_scenario(
        cls,
        name_or_file: str,
        overrides: list[str] | None = None,
        *,
        period: float | None = None,
        seed: int | None = None,
    ) -> Controller:
        """The controller of a built-in scenario or a scenario file (``--set`` ``overrides``).

        ``period`` defaults to the scenario's ``simulation.dt``, ``seed`` to its ``seed``.
        """
        scenario, built = built_scenario(name_or_file, overrides)
        period = scenario.simulation.dt if period is None else period
        seed = scenario.seed if seed is None else seed
        return cls(built.loop, built.state0, period=period, seed=seed)

    def measurements(self, values: tuple) -> Measurements:
        """A :class:`Measurements` of values in :attr:`layout` order (the sensor's layout)."""
        partial = tuple((kind, rows) for kind, rows in self.plan if rows is not None)
        return Measurements(dict(zip(self.layout, values, strict=True)), partial)

    def _law_step(self, t, dt, values, z_packed):
        z = jax.tree_util.tree_unflatten(self._z_tree, self._packing.unpack(z_packed))
        u, z_next = self.law.step(t, self.measurements(values), z, dt)
        return u, self._packing.pack(jax.tree_util.tree_leaves(z_next))

    def _sense(self, t, x, k) -> tuple:
        noise = {}
        if self.loop.sensor.noisy:
            steps = jnp.reshape(k, (1,))
            noise = {n: v[0] for n, v in self.loop.noise_of_steps(self._key, steps).items()}
        y = self.loop.observe(t, x, noise)
        return tuple(y.values[kind] for kind in self.layout)

    def _vehicle_step(self, t, dt, x, k, z_packed):
        u, z_next = self._law_step(t, dt, self._sense(t, x, k), z_packed)
        if isinstance(self.loop.plant, AdaptedPlant):
            u = self.loop.plant.wrapped_command(x, u)
        return u, z_next

    def reset(self, measurements: dict | None = None, t0: float = 0.0) -> None:
        """Start again: the law's state from ``measurements`` (default: the scenario's
        initial state, measured noise-free), and the noise of :meth:`measure` from step 0."""
        self._count = 0
        if measurements is None:
            y0 = self.loop.observe(t0, self._x0)
        else:
            y0 = self.measurements(self.values(measurements))
        self._z = self._packing.pack(jax.tree_util.tree_leaves(self.law.init(y0)))

    def state_of(self, state: dict) -> dict:
        """A plant state dict of the initial state's entries and shapes, as float64."""
        if not isinstance(state, dict):
            raise FormationError(f"must be a dict, got {type(state).__name__}", field="state")
        missing = [k for k in self._x0 if k not in state]
        extra = [k for k in state if k not in self._x0]
        if missing or extra:
            what = f"missing {missing[0]!r}" if missing else f"unknown entry {extra[0]!r}"
            raise FormationError(f"{what}; the plant's state has {list(self._x0)}", field="state")
        return {k: as_float64(state[k], f"state.{k}", np.shape(v)) for k, v in self._x0.items()}

    def measure(self, t: float, state: dict, step: int | None = None) -> dict:
        """What the scenario's sensor measures of plant ``state`` at ``t``, in :attr:`layout`,
        with the noise and dropouts of the simulator's step ``step`` of this seed (default:
        the number of steps since :meth:`reset`)."""
        k = self._count if step is None else int(step)
        k = np.uint32(k % (1 << 32))
        values = self._sense_program(np.float64(t), self.state_of(state), k)
        return dict(zip(self.layout, (np.asarray(v) for v in values), strict=True))

    def step_state(self, t: float, state: dict, dt: float | None = None) -> np.ndarray:
        """:meth:`step` on :meth:`measure` of the vehicles' ``state`` (a plant state dict:
        ``position``, and ``heading`` or ``velocity`` where the plant has them), in one
        program; returns the vehicles' input ``(N, m)`` (through the scenario's adapter)."""
        x = self.state_of(state)
        dt = self.period if dt is None else dt
        u, self._z = self._vehicle_program(
            np.float64(t), np.float64(dt), x, np.uint32(self._count % (1 << 32)), self._z
        )
        self._count += 1
        return np.asarray(u)

    def step_positions(self, t: float, positions, velocities=None, headings=None) -> np.ndarray:
        """:meth:`step_state` of the state made of ``positions`` ``(N, dim)`` (and
        ``velocities`` ``(N, dim)``, ``headings`` ``(N,)`` where the plant has them).

        A state entry a vehicle does not report (a crazyflie's attitude, rotor speeds and
        firmware memory) is the plant's :meth:`~formationkit.dynamics.Plant.initial_state`
        at these positions: a vehicle at rest there. The law and the setpoint adapters
        that start from the measured state (a crazyflie's ``"feedforward"`` and
        ``"measured"``) read none of them; an ``"integrated"`` setpoint restarts at the
        reported position on every call (its memory is the caller's to keep)."""
        given = {"position": positions, "velocity": velocities, "heading": headings}
        given = {k: v for k, v in given.items() if v is not None}
        extra = [k for k in given if k not in self._x0]
        if extra:
            raise FormationError(
                f"the plant {self.loop.plant.name!r} has no {extra[0]} state", field=f"{extra[0]}s"
            )
        if any(k not in given for k in self._x0):
            filled = self.loop.plant.initial_state(positions, velocities, headings)
            given = {**filled, **given}
        return self.step_state(t, given)
