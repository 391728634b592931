"""``formationkit deploy``: a scenario run as one world process and one process per agent.

:func:`deploy_scenario` builds the scenario's world (:class:`ScenarioWorld`: its plant and
sensor model), starts one agent process per agent (each an
:class:`~formationkit.deploy.AgentController` of the same scenario) over zenoh on loopback
(:func:`formationkit.deploy.runtime.run_deployment`), and writes the run as a result folder:
``result.nc`` (the positions, the commands applied, which commands came in time, the loop's
latency, the lost messages and the failed agents) and, with ``mcap``, an MCAP log of it.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from formationkit.errors import FormationError
from formationkit.variables import Variable

DEPLOY_VARIABLES = {
    "received": Variable(("agent",), "1", "1 if the agent's command of the step came in time"),
    "latency": Variable((), "s", "wall time from the step's first message to its last command"),
    "failed": Variable(("agent",), "1", "1 once the agent has failed (its process died or hung)"),
}


@dataclass
class Deployed:
    """A finished deployment: its dataset, the runtime's measurements, the files written."""

    dataset: object
    run: object
    files: list[Path]


def faults_from(
    *, period: float, delay: float = 0.0, jitter: float = 0.0, loss: float = 0.0,
    burst: tuple[float, float] | None = None, seed: int = 0,
):  # fmt: skip
    """The runtime's :class:`~formationkit.deploy.runtime.Faults` on every link, from seconds
    (whole periods) and probabilities; FormationError naming the option otherwise."""
    from formationkit.deploy.runtime import Faults, GilbertElliott, LinkFaults

    steps = {}
    for name, value in (("delay", delay), ("jitter", jitter)):
        count = round(value / period)
        if value < 0 or abs(count * period - value) > 1e-9 * max(period, value):
            raise FormationError(
                f"must be a whole number of periods ({period:g} s) >= 0, got {value:g}",
                field=f"--{name}",
            )
        steps[name] = count
    chain = None if burst is None else GilbertElliott(float(burst[0]), float(burst[1]))
    link = LinkFaults(delay=steps["delay"], random_delay=steps["jitter"], loss=loss, burst=chain)
    return Faults(default=link, seed=seed)


def deploy_scenario(
    name_or_file: str,
    out: str | Path,
    *,
    overrides: list[str] | None = None,
    mode: str = "lockstep",
    period: float | None = None,
    duration: float | None = None,
    faults=None,
    port: int | None = None,
    mcap: str | Path | None = None,
    force: bool = False,
    plugins: tuple[str, ...] = (),
    **runtime,
) -> Deployed:
    """Deploy a scenario: its world here, one process per agent; write ``out/result.nc``.

    ``period`` defaults to the scenario's ``deployment.period`` or ``simulation.dt``,
    ``duration`` to its ``simulation.duration`` (a whole number of periods). ``faults`` is a
    :class:`~formationkit.deploy.runtime.Faults`, or a function of the period that makes one
    (as the command line's seconds need the period to become steps). ``plugins``
    are the ``--plugin`` files the agent processes import too. Every agent process has ended
    when this returns or raises.
    """
    from formationkit.deploy.runtime import run_deployment
    from formationkit.deploy.scenario_sides import ScenarioWorld, deployable
    from formationkit.outputs import check_output_file, output_folder

    overrides = list(overrides or [])
    scenario, loop, state0, period = deployable(name_or_file, overrides, period)
    if callable(faults):
        faults = faults(period)
    duration = scenario.simulation.duration if duration is None else float(duration)
    steps = round(duration / period)
    if steps < 1 or abs(steps * period - duration) > 1e-9 * duration:
        raise FormationError(
            f"must be a whole number of periods ({period:g} s), got {duration:g}",
            field="--duration",
        )
    if mcap is not None:  # refused before the run, as export_result would after it
        path = check_output_file(mcap, "--mcap")
        if path.suffix.lower() != ".mcap":
            raise FormationError(f"must end in .mcap, got {str(path)!r}", field="--mcap")
        if path.exists() and not force:
            raise FormationError(f"{path} exists; add --force to replace it", field="--mcap")
    world = ScenarioWorld(
        loop, state0, period=period, dt=scenario.simulation.dt, seed=scenario.seed
    )
    spec = {
        "factory": "formationkit.deploy.scenario_sides:scenario_agent",
        "args": {
            "scenario": str(Path(name_or_file).resolve())
            if Path(name_or_file).exists()
            else name_or_file,
            "overrides": overrides,
            "period": period,
            "plugins": [str(Path(p).resolve()) for p in plugins],
        },
    }
    with output_folder(out, force=force) as stage:
        run = run_deployment(world, spec, steps, mode=mode, faults=faults, port=port, **runtime)
        ds = deployment_dataset(scenario, loop, world, run, name_or_file, overrides)
        from formationkit.sim import save_dataset

        files = [save_dataset(ds, stage / "result.nc")]
    files = [Path(out) / f.name for f in files]
    if mcap is not None:
        from formationkit.cli.export import export_result

        files.append(Path(export_result(files[0], mcap, force=force)))
    return Deployed(ds, run, files)


def deployment_dataset(scenario, loop, world, run, source: str, overrides: list[str]):
    """The run as a result dataset: what the world recorded, labelled as a simulation's."""
    import jax.numpy as jnp

    from formationkit import __version__
    from formationkit.scenarios import resolve
    from formationkit.sim.trajectory import AXES, Trajectory
    from formationkit.variables import LOOP_VARIABLES

    n = loop.n_agents
    states = [*world.states, world.state]  # before each step, and after the last
    times = np.concatenate([run.times, [run.times[-1] + world.period]])
    plant = loop.plant
    data = {"position": np.stack([np.asarray(plant.position(s)) for s in states])}
    for name in states[0]:
        if name != "position":
            data[name] = np.stack([s[name] for s in states])
    # as the engine records a sampled run: at t_k the command held over the step that ended
    data["control"] = np.concatenate([np.zeros_like(run.commands[:1]), run.commands])
    if loop.constraint_edges:
        i = np.array([a - 1 for a, _ in loop.constraint_edges])
        j = np.array([b - 1 for _, b in loop.constraint_edges])
        p = data["position"]
        desired = np.asarray(loop.desired_distance)
        data["distance_error"] = np.linalg.norm(p[:, i] - p[:, j], axis=-1) - desired
    if loop.reference is not None:
        agents = np.array([a - 1 for a in loop.tracked])
        ref = np.stack([np.asarray(loop.reference(jnp.asarray(t)))[agents] for t in times])
        data["tracking_error"] = np.linalg.norm(data["position"][:, agents] - ref, axis=-1)
    received = np.concatenate([run.received.astype(float), run.received[-1:].astype(float)])
    data["received"] = received
    data["latency"] = np.concatenate([run.latency, [np.nan]])
    failed = np.zeros((len(times), n))
    for failure in run.failures:
        failed[times >= failure.t - 1e-12, failure.agent - 1] = 1.0
    data["failed"] = failed
    variables = {**LOOP_VARIABLES, **plant.variables(), **DEPLOY_VARIABLES}
    variables = {k: v.with_input_units(plant.input.units) for k, v in variables.items()}
    data = {k: v for k, v in data.items() if k in variables}
    coords = {"agent": list(range(1, n + 1)), "axis": list(AXES[: plant.dim])}
    if loop.constraint_edges:
        coords["edge"] = [f"{a}-{b}" for a, b in loop.constraint_edges]
    if loop.reference is not None:
        coords["tracked_agent"] = list(loop.tracked)
    if plant.input.names:
        coords["input"] = list(plant.input.names)
        control = variables["control"]
        variables["control"] = Variable(
            ("agent", "input"), control.units, control.long_name, control.error
        )
    attrs = {
        "formationkit_version": __version__,
        "scenario": resolve(source)[1],
        "scenario_name": scenario.name,
        "overrides": "; ".join(overrides),
        "deployment_mode": run.mode,
        "deployment_period": world.period,
        "missed_deadlines": run.missed_deadlines,
        "failures": "; ".join(
            f"agent {f.agent} at t = {f.t:g} s: {f.reason}" for f in run.failures
        ),
        "lost_messages": int(np.asarray(run.lost).sum()),
        "links": len(run.links),
    }
    dims = {name: variables[name].dims for name in data}
    return Trajectory(times, data, dims, coords, attrs, variables).to_dataset()
