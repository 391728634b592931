"""The law contract: what a distributed law is, and what it declares as data.

A law is an :class:`equinox.Module` (gains are leaves, index arrays static) with its
own internal state ``z`` (estimators, filters). A final subclass declares, as class
variables, everything the rest of formationkit needs to know of it:

``name``
    Its name in ``[law] name`` (and in :func:`formationkit.register_law`).
``Params``
    The pydantic model of its ``[law]`` table (``extra="forbid"``; values checked).
``problem``
    What it is built on: :class:`~formationkit.control.setup.FormationProblem` (a
    constraint graph, a shape and a leader's motion) or
    :class:`~formationkit.control.setup.WorldProblem` (vehicles among stations).
``input``
    The :class:`~formationkit.dynamics.Input` it produces, hence the plants it drives.
``default_plant``
    The registered plant a scenario without a ``[plant]`` table runs it on.
``measurements``
    The measurement kinds it may read; the scenario's sensor makes exactly these, on
    the sensing graph of the file (its rows are declared by :meth:`Law.reads`).
``references``
    The leader motions it can follow (:data:`REFERENCES`); ``()`` for none.
``variables``
    What :meth:`Law.record` records: name -> :class:`~formationkit.variables.Variable`.
``figures``
    Its default figures (names of :data:`formationkit.plotting.FIGURES`).

and implements :meth:`Law.build` (the law from its parameters, the problem, the sensor
and the plant) and :meth:`Law.command`. Agent i's command must read only agent i's row
of the measurements: :func:`formationkit.sim.check_locality` proves it with the
Jacobian. Hybrid parts are ``jnp.where`` in :meth:`command`/:meth:`rate`, or jumps in
:meth:`reset`.
"""

import abc
from dataclasses import dataclass
from typing import ClassVar

import equinox as eqx
import jax
import jax.numpy as jnp
from pydantic import BaseModel

from formationkit.dynamics.plant import Input
from formationkit.measurements import Measurements
from formationkit.variables import Variable

REFERENCES = ("trajectory", "constant_velocity", "goal")
"""Leader motions a formation law may follow: ``"trajectory"`` any smooth p*(t) (its
derivatives by ``jax.jacfwd``); ``"constant_velocity"`` p*(t) = p*(0) + v t only;
``"goal"`` a final point reached through waypoints (``reference.final_point``,
``reference.waypoints``), not a trajectory."""


@dataclass(frozen=True)
class Tracking:
    """What a loop records as ``tracking_error``: ``||p_i - p_i*(t)||`` of ``agents``.

    ``reference`` is a callable ``t -> (N, dim)`` (rows of untracked agents unused);
    ``agents`` are 1-based.
    """

    reference: object
    agents: tuple[int, ...]


class Law(eqx.Module):
    """Abstract base of distributed laws (see the module docstring for what it declares)."""

    name: eqx.AbstractClassVar[str]
    Params: eqx.AbstractClassVar[type[BaseModel]]
    problem: eqx.AbstractClassVar[type]
    input: eqx.AbstractClassVar[Input]
    default_plant: eqx.AbstractClassVar[str]
    measurements: eqx.AbstractClassVar[tuple[str, ...]]
    references: eqx.AbstractClassVar[tuple[str, ...]]
    variables: eqx.AbstractClassVar[dict[str, Variable]]
    figures: eqx.AbstractClassVar[tuple[str, ...]]
    n_agents: eqx.AbstractVar[int]

    has_reset: ClassVar[bool] = False
    """True for laws whose :meth:`reset` jumps after each fixed step."""
    locates_resets: ClassVar[bool] = False
    """The law's jumps are due where :meth:`reset_margin` reaches 0, and the adaptive
    method can locate them as events and apply :meth:`jump` (else it refuses laws with
    ``has_reset``)."""
    has_linear_part: ClassVar[bool] = False
    """The law gives :meth:`linear_part`, its stiff linear relaxation, which the exponential
    method integrates exactly (else that method refuses the law)."""

    @classmethod
    @abc.abstractmethod
    def build(cls, problem, params: BaseModel, sensor, plant) -> "Law":
        """The law for ``problem`` with validated ``params``, reading ``sensor``, driving ``plant``.

        Raises FormationError with its ``field`` set to the scenario field at fault
        (``law.gains``, ``sensing.edges``, ``formation.edges``, ...).
        """

    @classmethod
    def compare_params(cls, n_agents: int, speed: float) -> dict | None:
        """``[law]`` values for ``formationkit compare`` of N agents behind a leader at
        ``speed``; ``None`` (the default) leaves the law out of the comparison."""
        return None

    @abc.abstractmethod
    def command(self, t, y: Measurements, z):
        """Input u, ``(N, input_dim)``."""

    def tracking(self) -> "Tracking | None":
        """What the loop records as ``tracking_error``; ``None`` (default) for nothing."""
        return None

    def initial_plant_state(self, plant, initial) -> dict:
        """The plant's initial state from the scenario's ``initial`` (an ``InitialState``).

        The default passes its positions, velocities and headings to
        :meth:`~formationkit.dynamics.Plant.initial_state`.
        """
        return plant.initial_state(initial.positions, initial.velocities, initial.headings)

    def reads(self) -> dict | None:
        """The measurements the law reads: ``{kind: rows}``, or ``None`` for all of them.

        ``rows`` are the sensing-edge positions (edge kinds) or zero-based agents
        (own kinds) read by :meth:`init`, :meth:`command`, :meth:`rate`,
        :meth:`reset` and :meth:`record`, or ``None`` for every row; kinds left
        out are not read. The sensor then computes, and draws noise for, only
        these rows; the law reads them with :meth:`Measurements.take`, which
        refuses an undeclared row at trace time, so a declaration cannot be
        short. The default ``None`` measures every row of every kind the law
        declares in ``measurements``.
        """
        return None

    def init(self, y0: Measurements):
        """Internal state z0; ``{}`` for a static law."""
        return {}

    def rate(self, t, y: Measurements, z):
        """dz/dt."""
        return jax.tree_util.tree_map(jnp.zeros_like, z)

    def reset(self, t, y: Measurements, z):
        """Jumps applied after each integration step (covariance resetting, projection)."""
        return z

    def reset_margin(self, t, y: Measurements, z):
        """A continuous scalar, positive while no jump is due; a jump is due where it reaches 0.

        Only for laws with ``locates_resets``: the adaptive method locates its zero
        as an event (root finding in time), applies :meth:`jump` and restarts.
        """
        raise NotImplementedError(f"{type(self).__name__} does not locate its resets")

    def linear_part(self, t, y: Measurements, z):
        """The stiff linear part of the law's rate, a
        :class:`formationkit.sim.exponential.LinearPart`: only for laws with
        ``has_linear_part``."""
        raise NotImplementedError(f"{type(self).__name__} declares no linear part")

    def jump(self, t, y: Measurements, z):
        """The jump applied at a located :meth:`reset_margin` event (default: :meth:`reset`)."""
        return self.reset(t, y, z)

    def record(self, t, y: Measurements, z) -> dict:
        """Named quantities worth saving (e.g. ``zeta``), each declared in ``variables``."""
        return {}

    def step(self, t, y: Measurements, z, dt):
        """One sampled-data step for a vehicle's own loop: ``(u, z_next)``.

        The command is held over ``[t, t + dt)`` and the internal state advanced
        by one Euler step, then :meth:`reset` applied, the same code the simulator uses.
        The reset sees ``y``, the measurement taken at the start of the step (a
        vehicle has no later one); the simulator's reset sees the measurement of
        the new state, so the two differ only for resets that read measurements.
        """
        u = self.command(t, y, z)
        dz = self.rate(t, y, z)
        z_next = jax.tree_util.tree_map(lambda a, b: a + dt * b, z, dz)
        return u, self.reset(t + dt, y, z_next)
