"""How a closed loop is integrated: solver objects, as diffrax's are.

:func:`formationkit.sim.simulate` takes one: ``simulate(loop, state0, 20.0, 0.01,
solver=RK4())``, ``solver=Euler()`` or ``solver=Adaptive(rtol=1e-9)``. A scenario file
names one by its ``name`` (``[simulation] method = "rk4"``); the name is looked up in
:data:`formationkit.registry.SOLVERS`, where formationkit's own solvers are registered
through their entry points as a user's would be.

* :class:`FixedStep` solvers step ``dt`` at a time under ``lax.scan``
  (:mod:`formationkit.sim.scan`): the measurement noise is drawn once a step and held
  through the stages, the law's ``reset`` is applied after every step. They run single
  runs, vmapped batches (:func:`formationkit.sim.simulate_batch`) and differentiable
  traces (:func:`formationkit.sim.simulate_records`).
* :class:`Adaptive` solves with diffrax under error control
  (:mod:`formationkit.sim.adaptive`), locating the law's jumps as events; noise-free loops
  only.
"""

import abc
from typing import Any, ClassVar

import diffrax
import equinox as eqx
import jax
import numpy as np
from equinox import AbstractClassVar

from formationkit.errors import FormationError, SimulationError
from formationkit.sim.adaptive import run_adaptive
from formationkit.sim.exponential import check_loop, controlled_step, etd_step, sub_steps
from formationkit.sim.scan import blow_up, leaf_names, noise_draws, run_fixed, unpack

__all__ = ["RK4", "Adaptive", "Euler", "Exponential", "FixedStep", "Solver", "as_solver"]


def _axpy(a, x, y):
    """``y + a * x`` leaf by leaf."""
    return jax.tree_util.tree_map(lambda xi, yi: yi + a * xi, x, y)


class Solver(eqx.Module):
    """How :func:`formationkit.sim.simulate` integrates a loop (abstract).

    A solver declares its ``name`` (what a scenario's ``simulation.method`` says) and
    gives :meth:`from_simulation` (itself from a scenario's ``[simulation]`` table),
    :meth:`check` (refusing a loop it cannot run) and :meth:`run`.
    """

    name: AbstractClassVar[str]
    """The name a scenario file gives in ``simulation.method``."""
    batches: AbstractClassVar[bool]
    """True if the solver steps a fixed grid that batches (``simulate_batch``, sweeps) and
    traces (``simulate_records``) can vmap and differentiate: a :class:`FixedStep`."""

    @classmethod
    @abc.abstractmethod
    def from_simulation(cls, simulation) -> "Solver":
        """The solver a scenario's validated ``[simulation]`` table asks for."""

    @abc.abstractmethod
    def check(self, loop) -> None:
        """Raise FormationError (field ``method``) if this solver cannot run ``loop``."""

    @abc.abstractmethod
    def run(self, loop, state0, key, t0: float, t1: float, dt: float, n_save: int, steps: int):
        """``(times, records, attrs)`` of a run recorded at ``n_save + 1`` even times.

        ``steps`` is the number of ``dt`` steps between records; ``attrs`` describe the
        integration for the result (``integrator`` is the solver's name).
        """


class FixedStep(Solver):
    """A solver of fixed steps ``dt`` (abstract): gives :meth:`step`."""

    batches: ClassVar[bool] = True

    @property
    def schedule(self) -> tuple[tuple[float, int, bool], ...]:
        """Phases ``(until, sub_steps, fine)`` in time order: a step that starts before a
        phase's ``until`` (and after the one before) is ``sub_steps`` sub-steps, by
        :meth:`fine_advance` if ``fine``, else by :meth:`sub_advance`; later steps are
        :meth:`advance`. None by default."""
        return ()

    @abc.abstractmethod
    def step(self, rate, t, state, dt):
        """The state one step of ``dt`` after ``(t, state)`` of ``state' = rate(t, state)``."""

    def advance(self, loop, t, state, noise: dict, dt):
        """``loop``'s state one step after ``(t, state)`` under the step's noise (before the
        plant's own step and the law's reset): :meth:`step` of the loop's rate."""
        return self.step(lambda t_stage, s: loop.rate_with(t_stage, s, noise), t, state, dt)

    def fine_advance(self, loop, t, state, noise: dict, dt):
        """A sub-step of a ``fine`` phase of the :attr:`schedule`: :meth:`advance` by default."""
        return self.advance(loop, t, state, noise, dt)

    def sub_advance(self, loop, t, state, noise: dict, dt):
        """A sub-step of another phase of the :attr:`schedule`: :meth:`advance` by default."""
        return self.advance(loop, t, state, noise, dt)

    @classmethod
    def from_simulation(cls, simulation) -> "FixedStep":
        """A fixed-step solver has no settings: the step is ``simulation.dt``."""
        return cls()

    def check(self, loop) -> None:
        """Any loop runs under fixed steps (noise and resets after each step included)."""

    def run(self, loop, state0, key, t0: float, t1: float, dt: float, n_save: int, steps: int):
        """The fixed-step scan; a run that blew up raises SimulationError naming the step."""
        draws = noise_draws(loop, n_save, steps, whole_run=True)
        packed, _, bad_save = run_fixed(
            loop, state0, key, t0, dt, n_save, steps, self, False, draws
        )
        if int(bad_save) >= 0:
            names = leaf_names(state0)
            time, name, agent = blow_up(
                loop, state0, key, t0, dt, int(bad_save), steps, self, names
            )
            raise SimulationError(
                f"simulation blew up at t = {time:.6g}: {name} of agent {agent} is not finite "
                "(try a smaller dt or smaller gains)",
                time=time,
                variable=name,
            )
        times = t0 + dt * steps * np.arange(n_save + 1)
        return times, unpack(packed), {"integrator": self.name}


class Euler(FixedStep):
    """The explicit Euler step x + dt f(t, x)."""

    name: ClassVar[str] = "euler"

    def step(self, rate, t, state, dt):
        """``state + dt * rate(t, state)``."""
        return _axpy(dt, rate(t, state), state)


class RK4(FixedStep):
    """The classical fourth-order Runge-Kutta step."""

    name: ClassVar[str] = "rk4"

    def step(self, rate, t, state, dt):
        """The classical RK4 combination ``(k1 + 2 k2 + 2 k3 + k4) / 6`` of four stages."""
        k1 = rate(t, state)
        k2 = rate(t + dt / 2, _axpy(dt / 2, k1, state))
        k3 = rate(t + dt / 2, _axpy(dt / 2, k2, state))
        k4 = rate(t + dt, _axpy(dt, k3, state))
        incr = jax.tree_util.tree_map(
            lambda a, b, c, d: (a + 2 * b + 2 * c + d) / 6, k1, k2, k3, k4
        )
        return _axpy(dt, incr, state)


class Exponential(FixedStep):
    """ETDRK4 on the stiff linear part a law declares, on a graded schedule of steps.

    Each step is Cox and Matthews' fourth-order exponential time differencing on
    ``L = [[-kappa, kappa - A], [0, -A]]`` over the plant's position and the law's relaxing
    leaf (station keeping: the trajectory generator (5.33) with ``A = A_hat`` of (5.25),
    followed through the command (5.34)), frozen at the step's start, and classical RK4
    weights on every other leaf (:mod:`formationkit.sim.exponential`). The schedule grades
    the steps, each sub-step followed by the law's reset: a step that starts before
    ``fine_until`` is ``fine_steps`` classical RK4 sub-steps (the estimator's stiff start,
    (5.14)-(5.15) with P large, which the linear part does not cover), one that starts
    before ``medium_until`` is ``medium_steps`` ETDRK4 sub-steps (the first meetings of the
    bound (5.15) and the resets (5.16)), later ones are single ETDRK4 steps of ``dt``. A bare
    rate (a plant alone) is stepped by classical RK4.

    With tolerances (``rtol`` or ``atol`` > 0) every ETDRK4 step of ``dt`` (after
    ``medium_until``) is under error control
    (:func:`formationkit.sim.exponential.controlled_step`): a run whose step fails its
    embedded third-order estimate takes it in 2, 4, ... sub-steps, at most ``2^halvings``,
    while the other runs of its batch go on. This covers the fast modes the declared linear
    part leaves out: in station keeping, the loop from the vehicle through the filtered
    models (5.19)-(5.23) and the estimator (5.14), (5.21), (5.24) to the generator (5.33),
    whose gain grows with ``P`` (largest, ``rho_max``, where the bound (5.15) holds) and with
    the estimation error: on poorly estimated layouts it oscillates at up to ~100 rad/s,
    beyond ETDRK4's explicit reach at steps of 0.1 s (``|h lambda| < 2.8``), within it at the
    medium sub-steps of 0.01 s, which are not controlled (controlling them too made the
    Monte Carlo 1.9x as costly, benchmarks/results-ch5.md).

    Parameters
    ----------
    fine_steps, fine_until:
        RK4 sub-steps of the earliest steps (``dt / simulation.fine_dt``), and the time (s)
        until which they are taken, a whole number of steps.
    medium_steps, medium_until:
        ETDRK4 sub-steps of the steps after ``fine_until`` (``dt / simulation.medium_dt``),
        and the time (s) until which they are taken (0, or >= ``fine_until``).
    rtol, atol:
        Tolerances of the error control of the ETDRK4 steps: a (sub-)step is accepted where
        ``|new - third| <= atol + rtol max(|x|, |new|)`` in every entry of the state (``third``
        its embedded third-order solution). Both 0 (the default): no control.
    halvings:
        Most times the error control halves a step (``dt / 2^halvings`` the shortest).
    """

    name: ClassVar[str] = "exponential"
    fine_steps: int = eqx.field(static=True, default=1)
    fine_until: float = eqx.field(static=True, default=0.0)
    medium_steps: int = eqx.field(static=True, default=1)
    medium_until: float = eqx.field(static=True, default=0.0)
    rtol: float = eqx.field(static=True, default=0.0)
    atol: float = eqx.field(static=True, default=0.0)
    halvings: int = eqx.field(static=True, default=6)

    def __check_init__(self):
        for field in ("fine_steps", "medium_steps"):
            value = getattr(self, field)
            if not (isinstance(value, int) and value >= 1):
                raise FormationError(f"must be an integer >= 1, got {value!r}", field=field)
        if not (isinstance(self.halvings, int) and 0 <= self.halvings <= 20):
            raise FormationError(
                f"must be an integer in 0..20, got {self.halvings!r}", field="halvings"
            )
        for field in ("fine_until", "medium_until", "rtol", "atol"):
            value = getattr(self, field)
            if not (np.isfinite(value) and value >= 0):
                raise FormationError(f"must be a finite number >= 0, got {value!r}", field=field)
        if 0 < self.medium_until < self.fine_until:
            raise FormationError(
                f"must be 0 or >= fine_until = {self.fine_until:g}, got {self.medium_until:g}",
                field="medium_until",
            )

    @property
    def schedule(self) -> tuple[tuple[float, int, bool], ...]:
        """RK4 sub-steps until ``fine_until``, ETDRK4 sub-steps until ``medium_until``."""
        phases = []
        if self.fine_until > 0:
            phases.append((self.fine_until, self.fine_steps, True))
        if self.medium_until > self.fine_until:
            phases.append((self.medium_until, self.medium_steps, False))
        return tuple(phases)

    @classmethod
    def from_simulation(cls, simulation) -> "Exponential":
        """RK4 sub-steps of ``simulation.fine_dt`` until ``simulation.fine_until``, ETDRK4
        sub-steps of ``simulation.medium_dt`` until ``simulation.medium_until``, then ``dt``;
        the error control at ``simulation.rtol`` and ``simulation.atol`` if the table gives
        either (their defaults are the adaptive method's), none otherwise."""
        dt = float(simulation.dt)
        fine = sub_steps(dt, simulation.fine_dt, float(simulation.fine_until), "fine")
        medium = sub_steps(dt, simulation.medium_dt, float(simulation.medium_until), "medium")
        if not {"rtol", "atol"} & set(simulation.model_fields_set):
            return cls(*fine, *medium)
        return cls(*fine, *medium, rtol=float(simulation.rtol), atol=float(simulation.atol))

    def check(self, loop) -> None:
        """Refuse a law without a linear part, a plant that steps itself, a sampled law."""
        check_loop(self.name, loop)

    def step(self, rate, t, state, dt):
        """A bare rate has no declared linear part: the classical RK4 step."""
        return RK4().step(rate, t, state, dt)

    def advance(self, loop, t, state, noise: dict, dt):
        """One ETDRK4 step of the loop (:func:`formationkit.sim.exponential.etd_step`), under
        error control if there are tolerances (:func:`~formationkit.sim.exponential.
        controlled_step`)."""
        if self.rtol == 0 and self.atol == 0:
            return etd_step(loop, t, state, noise, dt)
        return controlled_step(loop, t, state, noise, dt, self.rtol, self.atol, self.halvings)

    def sub_advance(self, loop, t, state, noise: dict, dt):
        """A medium sub-step is one ETDRK4 step, not under error control."""
        return etd_step(loop, t, state, noise, dt)

    def fine_advance(self, loop, t, state, noise: dict, dt):
        """A fine sub-step is classical RK4 (no stiffness to remove at ``fine_dt``; half the
        cost of an ETDRK4 step)."""
        return FixedStep.advance(self, loop, t, state, noise, dt)


class Adaptive(Solver):
    """diffrax under a PID step-size controller; the law's jumps located as events.

    Parameters
    ----------
    rtol, atol:
        The controller's tolerances (positive).
    solver:
        A diffrax adaptive solver (default ``diffrax.Tsit5()``; ``diffrax.Kvaerno5()`` for
        a stiff loop). The run's first step is the ``dt`` given to ``simulate``.
    """

    name: ClassVar[str] = "adaptive"
    batches: ClassVar[bool] = False
    rtol: float = 1e-8
    atol: float = 1e-10
    solver: Any = eqx.field(default_factory=diffrax.Tsit5)

    def __check_init__(self):
        for field in ("rtol", "atol"):
            value = getattr(self, field)
            if not (isinstance(value, int | float) and np.isfinite(value) and value > 0):
                raise FormationError(f"must be a finite number > 0, got {value!r}", field=field)
        if not isinstance(self.solver, diffrax.AbstractAdaptiveSolver):
            raise FormationError(
                f"must be a diffrax adaptive solver such as diffrax.Tsit5(), got {self.solver!r}",
                field="solver",
            )

    @classmethod
    def from_simulation(cls, simulation) -> "Adaptive":
        """Tsit5 at the table's ``rtol`` and ``atol``."""
        return cls(rtol=float(simulation.rtol), atol=float(simulation.atol))

    def check(self, loop) -> None:
        """Refuse a sampled loop (deployment effects), a noisy one, and a law with jumps after
        each step that it cannot locate."""
        if loop.plant.discrete:
            raise FormationError(
                f"plant {loop.plant.name!r} steps itself (an onboard controller at fixed "
                "rates): use 'rk4' or 'euler' at a step its rates divide",
                field="method",
            )
        if loop.samples:
            raise FormationError(
                "the adaptive solver cannot run deployment effects (a law sampled on held "
                "messages): use 'rk4' or 'euler'",
                field="method",
            )
        if loop.sensor.noisy:
            raise FormationError(
                "the adaptive solver needs a noise-free sensor: use 'rk4' with noise",
                field="method",
            )
        if loop.law.has_reset and not loop.law.locates_resets:
            can_turn_off = "resetting" in loop.law.Params.model_fields
            hint = " or set law.resetting = 'none'" if can_turn_off else ""
            raise FormationError(
                f"law {loop.law.name!r} jumps after each step, which the adaptive solver "
                f"cannot apply: use 'rk4'{hint}",
                field="method",
            )

    def run(self, loop, state0, key, t0: float, t1: float, dt: float, n_save: int, steps: int):
        """diffrax's solve between located jumps; SimulationError naming what diverged."""
        records, jumps = run_adaptive(
            loop, state0, key, t0, t1, dt, n_save, self.rtol, self.atol, self.solver
        )
        times = t0 + (t1 - t0) * np.arange(n_save + 1) / n_save
        attrs = {
            "integrator": self.name,
            "rtol": self.rtol,
            "atol": self.atol,
            "solver": type(self.solver).__name__.lower(),
            "located_jumps": jumps,
        }
        return times, records, attrs


def as_solver(solver, *, batches: bool = False) -> Solver:
    """``solver`` checked to be a :class:`Solver` (one whose ``batches`` is True if asked).

    Raises FormationError naming the field ``solver`` otherwise (a string such as
    ``"rk4"`` is refused with the object to pass instead).
    """
    if isinstance(solver, Solver) and (solver.batches or not batches):
        return solver
    hint = " (fixed steps only)" if batches else ""
    raise FormationError(
        f"must be a solver object such as RK4(), Euler()"
        f"{'' if batches else ' or Adaptive()'}{hint}, got {solver!r}",
        field="solver",
    )
