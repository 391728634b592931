"""A scenario as the two sides of :func:`formationkit.deploy.runtime.run_deployment`.

:class:`ScenarioWorld` is the world process: the scenario's plant and sensor model. Each period
it measures every row the law reads (the scenario's noise included, step k's draw as in the
simulator), sends each row to the agent that makes it, and integrates the plant under the
commands it got back, held over the period (RK4 steps of the scenario's ``dt``, as the
engine's sampled-data run of ``[deployment] period`` does). :func:`scenario_agent` is the
factory an agent process calls: agent i's :class:`~formationkit.deploy.AgentController`.
Lockstep, the two give the engine's ``[deployment] period`` run (tests/test_deploy.py).
"""

from __future__ import annotations

from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from formationkit.deploy.agent import AgentController, measured_rows
from formationkit.deploy.controller import Controller, built_scenario
from formationkit.errors import FormationError
from formationkit.sim.solvers import RK4


def deployable(name_or_file: str, overrides: list[str] | None, period: float | None):
    """``(scenario, loop, state0, period)`` of a scenario that can be deployed.

    The period is ``period``, else the scenario's ``deployment.period``, else its
    ``simulation.dt``; it must be a whole number of steps ``dt``. A scenario whose
    ``[deployment]`` asks for more than a period (its delays and losses are the
    simulator's; a deployment has its own, given as faults) is refused, and so is the
    adaptive method.
    """
    from formationkit.errors import ScenarioError
    from formationkit.scenarios import resolve
    from formationkit.sim.deployment import DeployedLoop

    scenario, built = built_scenario(name_or_file, overrides)
    source = resolve(name_or_file)[0]
    if scenario.simulation.method == "adaptive":
        raise ScenarioError(
            "a deployment steps the plant in fixed steps: use 'rk4' or 'euler', not 'adaptive'",
            source=source,
            field="simulation.method",
        )
    loop, state0 = built.loop, built.state0
    settings = scenario.deployment
    if isinstance(loop, DeployedLoop):
        others = settings.model_dump(exclude={"period"}, exclude_defaults=True)
        if others:
            raise ScenarioError(
                "a deployment runs the law as it is: give its faults to deploy (--delay, "
                "--loss, ...), and leave only deployment.period in the scenario",
                source=source,
                field=f"deployment.{next(iter(others))}",
            )
        loop, state0 = loop.loop, (state0[0], state0[1][0])
    dt = scenario.simulation.dt
    if period is None:
        period = settings.period if settings is not None and settings.period else dt
    steps = round(period / dt)
    if steps < 1 or abs(steps * dt - period) > 1e-9 * period:
        raise FormationError(
            f"must be a whole multiple of the step dt = {dt:g} s, got {period:g}", field="period"
        )
    return scenario, loop, state0, float(period)


class ScenarioWorld:
    """The world process of a scenario: its plant, its sensor model, the record of the run.

    :meth:`record` keeps, at the start of each step, the time, the plant state, the commands
    applied over the step and the lost messages.
    """

    def __init__(self, loop, state0, *, period: float, dt: float, seed: int = 0):
        self.loop = loop
        self.n_agents = loop.n_agents
        self.period = float(period)
        self.dt = float(dt)
        self.input_dim = loop.plant.input_dim
        self._sensor = Controller(loop, state0, period=period, seed=seed)
        self._x = {k: np.asarray(v) for k, v in state0[0].items()}
        self._plan = dict(loop.plan())
        self._links = [measured_rows(loop, a)[1] for a in range(1, self.n_agents + 1)]
        steps = round(self.period / self.dt)
        plant, solver = loop.plant, RK4()

        def hold(t, x, u):
            def one(k, x):
                return solver.step(lambda tt, xx: plant.rate(tt, xx, u), t + k * dt, x, dt)

            return jax.lax.fori_loop(0, steps, one, x)

        self._hold = jax.jit(hold)
        self.times: list[float] = []
        self.states: list[dict] = []
        self.applied: list[np.ndarray] = []
        self.lost: list[np.ndarray] = []

    @property
    def state(self) -> dict:
        """The plant state now (NumPy)."""
        return dict(self._x)

    def links(self, agent: int) -> list[tuple[str, int]]:
        """The ``(kind, sensor row)`` rows agent ``agent`` (1-based) measures, in its order."""
        return list(self._links[agent - 1])

    def measure(self, t: float) -> dict[tuple[str, int], np.ndarray]:
        """Every row the law reads at ``t``, keyed by ``(kind, sensor row)``."""
        # the noise of the engine's step at t: the sampled-data run measures at t = s period
        values = self._sensor.measure(t, self._x, step=round(t / self.dt))
        out = {}
        for kind, value in values.items():
            rows = self._plan[kind]
            sensor_rows = range(len(value)) if rows is None else rows
            for position, row in enumerate(sensor_rows):
                out[(kind, int(row))] = np.asarray(value[position])
        return out

    def advance(self, t: float, commands: np.ndarray) -> None:
        """Hold ``commands`` (N, m) over ``[t, t + period)``: RK4 steps of ``dt``."""
        x = {k: jnp.asarray(v) for k, v in self._x.items()}
        u = jnp.asarray(np.asarray(commands, dtype=np.float64))
        self._x = {k: np.asarray(v) for k, v in self._hold(np.float64(t), x, u).items()}

    def record(self, t: float, commands: np.ndarray, lost: np.ndarray) -> None:
        """Keep the step at its start: its time, the state, the commands and the lost links."""
        self.times.append(float(t))
        self.states.append(dict(self._x))
        self.applied.append(np.array(commands, dtype=np.float64))
        self.lost.append(np.array(lost, dtype=bool))


class _AgentSide:
    """An :class:`AgentController` as the runtime's agent side."""

    def __init__(self, controller: AgentController):
        self.controller = controller

    def reset(self, t0: float, measurement: dict) -> None:
        self.controller.reset(measurement)

    def step(self, t: float, measurement: dict) -> np.ndarray:
        return self.controller.step(t, measurement)


def scenario_agent(
    *,
    agent: int,
    scenario: str,
    overrides: list[str] | None = None,
    period: float | None = None,
    plugins: list[str] = (),
) -> _AgentSide:
    """Agent ``agent``'s side (1-based) of a scenario file or built-in, as its process builds it
    (after importing the ``--plugin`` files the scenario's parts come from)."""
    if plugins:
        from formationkit.registry import load_plugins

        load_plugins([Path(p) for p in plugins])
    _, loop, _, period = deployable(scenario, overrides, period)
    return _AgentSide(AgentController(loop, agent, period=period))
