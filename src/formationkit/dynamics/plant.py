"""The plant contract: what a vehicle model is, and the inputs a law can give it.

A plant is an :class:`equinox.Module` that simulates all agents at once. Its state is
a dict of arrays whose leading axis is the agent (agent 1 is row 0); every plant has
a ``"position"`` entry of shape ``(N, dim)``. It declares, as data, its name in
scenario files, the model of its ``[plant]`` table, the :class:`Input` it takes and
the variables it records. :func:`formationkit.register_plant` makes it usable by name.
"""

import abc
from dataclasses import dataclass
from typing import ClassVar

import equinox as eqx
import jax.numpy as jnp
import numpy as np
from pydantic import BaseModel, ConfigDict

from formationkit.errors import FormationError
from formationkit.variables import Variable


@dataclass(frozen=True)
class Input:
    """What a plant takes and a law produces.

    Parameters
    ----------
    kind:
        ``"derivative"``: the input is the ``order``-th time derivative of the position
        (through a gain for Brunovsky chains (4.22)); ``"unicycle"``: linear and angular
        speed (2.3)-(2.5).
    order:
        For ``"derivative"``: 1 (velocity, (2.1)), 2 (acceleration, (2.2)), r (4.22).
        ``None`` in a law's declaration means any order.
    names:
        Names of the input's components when they are not the space axes.
    """

    kind: str
    order: int | None = None
    names: tuple[str, ...] = ()
    label: str = ""
    """Words for messages when the kind is neither ``derivative`` nor ``unicycle``."""
    unit: str = ""
    """SI units when the kind is neither ``derivative`` nor ``unicycle``."""

    @property
    def units(self) -> str:
        """SI units of the input, one per component when they differ."""
        if self.unit:
            return self.unit
        if self.kind == "unicycle":
            return "m/s, rad/s"
        if self.order is None:
            return "m/s^r"
        return "m/s" if self.order == 1 else f"m/s^{self.order}"

    def accepts(self, given: "Input") -> bool:
        """True if a law that produces ``self`` can drive a plant that takes ``given``."""
        if self.kind != given.kind:
            return False
        return self.order is None or self.order == given.order

    def describe(self) -> str:
        """Words for messages: ``velocity``, ``acceleration``, ``unicycle (v, omega)``..."""
        if self.label:
            return self.label
        if self.kind == "unicycle":
            return "unicycle (v, omega)"
        return {1: "velocity", 2: "acceleration", None: "r-th derivative"}.get(
            self.order, f"derivative of order {self.order}"
        )


VELOCITY = Input("derivative", 1)
"""u_i = p_i', the single integrator's input (2.1)."""
ACCELERATION = Input("derivative", 2)
"""u_i = p_i'', the double integrator's input (2.2)."""
UNICYCLE = Input("unicycle", None, ("v", "omega"))
"""(v_i, omega_i) of the unicycle (2.3)-(2.5)."""
ANY_DERIVATIVE = Input("derivative", None)
"""A law's declaration: the r-th derivative of the position, for any order r (4.22)."""


def derivative(order: int) -> Input:
    """The input of a chain of ``order`` integrators (4.22): the ``order``-th derivative."""
    return Input("derivative", int(order))


class NoParams(BaseModel):
    """A ``[plant]`` table with no field but ``model``."""

    model_config = ConfigDict(extra="forbid", frozen=True)


class Plant(eqx.Module):
    """Abstract base of agent models, all agents at once.

    A final subclass declares ``name`` (its name in ``[plant] model``), ``Params`` (the
    pydantic model of its ``[plant]`` table), the fields ``n_agents`` and ``dim``, and
    implements :meth:`build`, :attr:`input`, :meth:`rate`, :meth:`initial_state` and
    :meth:`variables`.
    """

    name: eqx.AbstractClassVar[str]
    Params: eqx.AbstractClassVar[type[BaseModel]]
    n_agents: eqx.AbstractVar[int]
    dim: eqx.AbstractVar[int]

    discrete: ClassVar[bool] = False
    """True: the plant steps itself by :meth:`advance`, once per engine step, under the law's
    command at the step's start (a vehicle with an onboard controller and its own integrator);
    its :meth:`rate` is zero and only fixed-step solvers run it."""
    integrated_input: ClassVar[str | None] = None
    """The state leaf whose rate is the input itself (``p' = u``, (2.1)), or None: the
    exponential method then takes the law's linear part through the plant too."""

    @classmethod
    def unavailable(cls) -> str | None:
        """Why the plant cannot be built here (an optional dependency is missing), or None."""
        return None

    @classmethod
    @abc.abstractmethod
    def build(cls, params: BaseModel, n_agents: int, dim: int) -> "Plant":
        """The plant of a scenario's ``[plant]`` table (validated ``params``) for N agents."""

    @property
    @abc.abstractmethod
    def input(self) -> Input:
        """The input each agent takes."""

    @abc.abstractmethod
    def rate(self, t, x: dict, u) -> dict:
        """Time derivative of the state ``x`` under input ``u`` of shape ``(N, input_dim)``."""

    @abc.abstractmethod
    def initial_state(self, position, velocity=None, heading=None) -> dict:
        """A state dict from arrays, checked against the plant's shape.

        Raises FormationError naming ``velocity`` or ``heading`` when the plant has no
        such state.
        """

    @abc.abstractmethod
    def variables(self) -> dict[str, Variable]:
        """The recorded state entries other than ``position``, as :class:`Variable` data."""

    def advance(self, t, x: dict, u, dt: float) -> dict:
        """A :attr:`discrete` plant's state at ``t + dt`` from ``x`` at ``t`` under input ``u``.

        ``dt`` is the engine's step, a Python float. A continuous plant has no such step.
        """
        raise FormationError(f"plant {self.name!r} is continuous: its rate is integrated")

    def check_step(self, dt: float) -> None:
        """Refuse an engine step ``dt`` the plant cannot take, FormationError on
        ``simulation.dt`` (default: any step)."""

    def state_records(self, x: dict) -> dict:
        """The state entries recorded besides ``position`` and ``velocity`` (default: all)."""
        return {k: v for k, v in x.items() if k not in ("position", "velocity")}

    @property
    def input_dim(self) -> int:
        """Width of each agent's input."""
        return len(self.input.names) or self.dim

    def position(self, x: dict):
        """Positions ``(N, dim)``."""
        return x["position"]

    def velocity(self, x: dict):
        """Velocities ``(N, dim)`` when the state carries them, else ``None``."""
        return x.get("velocity")

    def input_gain(self):
        """beta_i in ``x^(r) = alpha_i + beta_i u_i`` (4.22), ``(N, m, m)``; ``None`` if none.

        The truth a scenario checks a law's assumptions against (Assumption 4.2.1: the
        signs of beta's diagonal are known); a law never reads it to control. A plant whose
        beta has no closed form (a vehicle's firmware in between) returns a gain with the
        true diagonal signs, all that Assumption 4.2.1 gives a law to know.
        """
        return None

    def derived(self, ds):
        """``ds`` with what only the plant knows and a result should show (default: ``ds``)."""
        return ds

    def records(self, x: dict, u) -> dict:
        """What the plant records at a record time besides its state (default: nothing)."""
        return {}

    def coords(self) -> dict[str, list]:
        """Labels of the dims of the plant's own records (default: none)."""
        return {}

    def sensed(self, x: dict) -> dict:
        """The state as the sensors see it: ``x`` itself, with ``position`` = :meth:`position`.

        An :class:`AdaptedPlant` reports the point its law steers (a point ahead of a
        unicycle's axle), so that measurements and records are of that point.
        """
        return x

    def adapters(self) -> tuple[type, ...]:
        """The :class:`AdaptedPlant` classes that let a law of another input drive this plant.

        The scenario picks the one whose ``input`` the law commands (``[plant.adapter]``
        holds its parameters); default: none.
        """
        return ()


class AdaptedPlant(Plant):
    """Abstract base of adapters: a plant driven through another plant's input.

    A law that commands an :class:`Input` the vehicle does not take (a velocity, for a
    unicycle) drives the vehicle through an adapter: the adapter's ``input`` is the law's,
    :meth:`wrapped_command` turns it into the wrapped plant's input, and its state is the
    wrapped plant's. A final adapter declares ``name``, ``Params`` (its ``[plant.adapter]``
    table) and ``input``, holds ``plant``, and implements :meth:`wrap`,
    :meth:`wrapped_command` and what of :class:`Plant` it changes.
    """

    plant: eqx.AbstractVar[Plant]

    @classmethod
    @abc.abstractmethod
    def wrap(cls, params: BaseModel, plant: Plant) -> "AdaptedPlant":
        """The adapter with validated ``params`` around ``plant``."""

    @abc.abstractmethod
    def wrapped_command(self, x: dict, u):
        """The wrapped plant's input that realises this plant's input ``u``."""

    def rate(self, t, x: dict, u) -> dict:
        """The wrapped plant's rate under :meth:`wrapped_command` of ``u``."""
        return self.plant.rate(t, x, self.wrapped_command(x, u))

    def advance(self, t, x: dict, u, dt: float) -> dict:
        """The wrapped discrete plant's step under :meth:`wrapped_command` of ``u``."""
        return self.plant.advance(t, x, self.wrapped_command(x, u), dt)

    def state_records(self, x: dict) -> dict:
        return self.plant.state_records(x)

    def check_step(self, dt: float) -> None:
        self.plant.check_step(dt)

    def input_gain(self):
        return None

    def variables(self) -> dict[str, Variable]:
        """The wrapped plant's states and ``vehicle_input``, the input it was given."""
        dims = ("agent", "input") if self.plant.input.names else ("agent", "axis")
        applied = Variable(
            dims,
            self.plant.input.units,
            "input the wrapped vehicle was given by the adapter (control: the law's command)",
        )
        return {**self.plant.variables(), "vehicle_input": applied}

    def records(self, x: dict, u) -> dict:
        return {"vehicle_input": self.wrapped_command(x, u)}

    def coords(self) -> dict[str, list]:
        names = self.plant.input.names
        return {**self.plant.coords(), **({"input": list(names)} if names else {})}


def positive_scalar(name: str, value) -> jnp.ndarray:
    """``value`` as a float64 scalar, refused unless finite and > 0 (FormationError on ``name``).

    A traced value (built inside ``jax.vmap``, ``jax.grad`` or ``jax.jit``) cannot be
    inspected and is passed through unchecked.
    """
    import jax

    try:
        array = jnp.asarray(value, dtype=jnp.float64)
    except (TypeError, ValueError):
        raise FormationError(f"must be a number > 0, got {value!r}", field=name) from None
    if array.shape != ():
        raise FormationError(f"must be a scalar, got shape {tuple(array.shape)}", field=name)
    try:
        concrete = float(np.asarray(array))
    except (jax.errors.TracerArrayConversionError, jax.errors.ConcretizationTypeError):
        return array
    if not (np.isfinite(concrete) and concrete > 0.0):
        raise FormationError(f"must be > 0, got {concrete}", field=name)
    return array


def as_agents(value, n_agents: int, dim: int, name: str):
    """``value`` as a finite float ``(n_agents, dim)`` array; FormationError naming ``name``."""
    arr = np.array(value, dtype=float)  # a copy on the host: a state is built, not traced
    if arr.shape != (n_agents, dim):
        raise FormationError(
            f"{name}: expected shape ({n_agents}, {dim}) for {n_agents} agents in {dim}D, "
            f"got {tuple(arr.shape)}"
        )
    if not np.all(np.isfinite(arr)):
        raise FormationError(f"every entry must be finite, got {arr.tolist()}", field=name)
    return arr


def is_int(value) -> bool:
    """True for a Python or NumPy integer that is not a bool."""
    return isinstance(value, (int, np.integer)) and not isinstance(value, (bool, np.bool_))


def check_size(n_agents: int, dim: int, dims: tuple[int, ...]) -> None:
    """Refuse an agent count below 1 or a dimension outside ``dims``, naming the field."""
    if not is_int(n_agents) or int(n_agents) < 1:
        raise FormationError(f"n_agents: must be an integer >= 1, got {n_agents!r}")
    if not is_int(dim) or int(dim) not in dims:
        raise FormationError(f"dim: must be one of {dims}, got {dim!r}")


def refuse_state(name: str, value, plant: str, has: str) -> None:
    """FormationError if a state the plant lacks (``velocity``, ``heading``) was given.

    Its field is the scenario's (``initial.velocities``, ``initial.headings``), where such a
    start comes from.
    """
    if value is not None:
        field = {"velocity": "initial.velocities", "heading": "initial.headings"}[name]
        raise FormationError(f"a {plant}'s state is {has}, it has no {name}", field=field)
