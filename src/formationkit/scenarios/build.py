"""Scenario -> ClosedLoop and initial state: the semantic checks pydantic cannot make."""

from __future__ import annotations

import re
from dataclasses import dataclass

import numpy as np
from pydantic import ValidationError

from formationkit.errors import FormationError, GraphError, ScenarioError
from formationkit.scenarios.schema import Scenario, _field_path, _message


@dataclass(frozen=True)
class Built:
    """What a scenario builds: the loop, its initial state and the run's keyword arguments."""

    loop: object
    state0: tuple
    run_kwargs: dict


def _agents(sc: Scenario, source: str) -> int:
    edges = sc.formation.edges
    n = sc.formation.n_agents
    if n is None:
        n = len(sc.formation.shape) if sc.formation.shape else max(max(e) for e in edges)
    for k, (i, j) in enumerate(edges):
        for a in (i, j):
            if not 1 <= a <= n:
                raise ScenarioError(
                    f"agent {a} in edge ({i}, {j}) is not one of 1..{n}",
                    source=source,
                    field=f"formation.edges[{k}]",
                )
        if i == j:
            raise ScenarioError(
                f"self-loop ({i}, {j})", source=source, field=f"formation.edges[{k}]"
            )
    return n


def _matrix(rows, n: int, dim: int, field: str, source: str) -> np.ndarray:
    if len(rows) != n:
        raise ScenarioError(
            f"need {n} rows (one per agent), got {len(rows)}", source=source, field=field
        )
    for k, row in enumerate(rows):
        if len(row) != dim:
            raise ScenarioError(
                f"need a vector of dimension {dim}, got {len(row)}",
                source=source,
                field=f"{field}[{k}]",
            )
    return np.asarray(rows, dtype=float)


def _vector(row, dim: int, field: str, source: str) -> np.ndarray:
    if len(row) != dim:
        raise ScenarioError(
            f"need a vector of dimension {dim}, got {len(row)}", source=source, field=field
        )
    return np.asarray(row, dtype=float)


_FIELD = re.compile(r"^([A-Za-z_][\w.\[\]]*): (.*)$")


def _as_scenario_error(err: FormationError, source: str, default_field: str) -> ScenarioError:
    """A FormationError 'field: detail' from a law's builder as a ScenarioError on that field."""
    m = _FIELD.match(str(err))
    if m and "." in m.group(1):
        return ScenarioError(m.group(2), source=source, field=m.group(1))
    return ScenarioError(str(err), source=source, field=default_field)


def build(sc: Scenario, source: str = "<scenario>") -> Built:
    """Check a validated scenario against itself and build its closed loop.

    Raises
    ------
    ScenarioError
        Naming the file and field: unknown agents, a graph the law cannot use,
        vectors of the wrong dimension, a plant the law does not drive, an
        unsafe or malformed reference expression, a time grid that is not whole.
    """
    from formationkit.control import LAWS

    if sc.law.name not in LAWS:
        raise ScenarioError(
            f"unknown law {sc.law.name!r}, expected one of {sorted(LAWS)}",
            source=source,
            field="law.name",
        )
    module = LAWS[sc.law.name]
    if sc.plant is not None and sc.plant.model != module.PLANT:
        raise ScenarioError(
            f"law {sc.law.name!r} drives {module.PLANT} agents, got {sc.plant.model!r}",
            source=source,
            field="plant.model",
        )
    try:
        params = module.Params.model_validate(sc.law.params())
    except ValidationError as exc:
        err = exc.errors()[0]
        raise ScenarioError(
            _message(err), source=source, field=_field_path(("law", *err["loc"]))
        ) from None
    _check_time_grid(sc, source)
    needs = getattr(module, "NEEDS", "formation")
    for table, wanted in (
        ("formation", "formation"),
        ("reference", "formation"),
        ("world", "world"),
    ):
        given = getattr(sc, table) is not None
        if given and needs != wanted:
            raise ScenarioError(
                f"law {sc.law.name!r} takes no [{table}] table (it needs [{needs}])",
                source=source,
                field=table,
            )
        if not given and needs == wanted:
            raise ScenarioError(
                f"law {sc.law.name!r} needs a [{table}] table", source=source, field=table
            )
    if needs == "world":
        loop, state0 = _build_world(sc, module, params, source)
    else:
        loop, state0 = _build_formation(sc, module, params, source)
    sim = sc.simulation
    run_kwargs = dict(
        t1=sim.duration,
        dt=sim.dt,
        method=sim.method,
        save_dt=sim.save_dt,
        seed=sc.seed,
        rtol=sim.rtol,
        atol=sim.atol,
    )
    return Built(loop, state0, run_kwargs)


def _check_time_grid(sc: Scenario, source: str) -> None:
    from formationkit.sim.integrate import time_grid

    sim = sc.simulation
    try:
        time_grid(0.0, sim.duration, sim.dt, sim.save_dt)
    except FormationError as err:
        name, _, detail = str(err).partition(": ")
        field = {"t1": "simulation.duration"}.get(name, f"simulation.{name}")
        raise ScenarioError(detail, source=source, field=field) from None


def _build_world(sc: Scenario, module, params, source: str):
    """Vehicles among stations: the ``[world]`` table, ``initial.positions`` and the law's table."""
    import equinox as eqx

    from formationkit.sensing import Sensor
    from formationkit.world import Stations

    world = sc.world
    dim = world.dim
    stations = _matrix(world.stations, len(world.stations), dim, "world.stations", source)
    velocity = None
    if world.station_velocity is not None:
        velocity = _vector(world.station_velocity, dim, "world.station_velocity", source)
    if sc.initial.positions is None:
        raise ScenarioError(
            "need the vehicles' start positions, one per vehicle",
            source=source,
            field="initial.positions",
        )
    p0 = _matrix(sc.initial.positions, len(sc.initial.positions), dim, "initial.positions", source)
    if sc.sensing.edges is not None:
        raise ScenarioError(
            f"law {sc.law.name!r}: vehicles among stations do not sense each other",
            source=source,
            field="sensing.edges",
        )
    extra = {}
    if sc.initial.headings is not None:
        if module.PLANT != "unicycle":
            raise ScenarioError(
                f"law {sc.law.name!r} drives {module.PLANT} vehicles, which have no heading",
                source=source,
                field="initial.headings",
            )
        if len(sc.initial.headings) != len(p0):
            raise ScenarioError(
                f"need one heading per vehicle ({len(p0)}), got {len(sc.initial.headings)}",
                source=source,
                field="initial.headings",
            )
        extra["headings"] = np.asarray(sc.initial.headings, dtype=float)
    try:
        loop, state0 = module.build_world(Stations(stations, velocity), params, p0, **extra)
        noise = _scenario_noise(sc, loop.sensor, source)
        dropout = {k: v for k, v in sc.sensing.dropout.model_dump().items() if v > 0}
        if noise or dropout:
            old = loop.sensor
            kinds = {k: (k in old.kinds) for k in Sensor.KINDS}
            sensor = Sensor(
                old.n_agents, (), noise=noise, stations=old.stations, dropout=dropout, **kinds
            )
            loop = eqx.tree_at(lambda lp: lp.sensor, loop, sensor)
    except ScenarioError as err:
        raise ScenarioError(err.detail, source=source, field=err.field) from None
    except FormationError as err:
        raise _as_scenario_error(err, source, "law") from None
    if sc.simulation.method == "adaptive" and loop.sensor.noisy:
        raise ScenarioError(
            "the adaptive solver needs a noise-free sensor: use 'rk4' with noise",
            source=source,
            field="simulation.method",
        )
    return loop, state0


def _build_formation(sc: Scenario, module, params, source: str):
    """A formation law: the ``[formation]`` and ``[reference]`` tables."""
    from formationkit.control.setup import FormationSpec, InitialState, LeaderMotion
    from formationkit.references import Reference

    n = _agents(sc, source)
    dim = sc.formation.dim
    if sc.formation.shape is None:
        raise ScenarioError(
            f"law {sc.law.name!r} needs the desired shape", source=source, field="formation.shape"
        )
    shape = _matrix(sc.formation.shape, n, dim, "formation.shape", source)
    spec = FormationSpec(tuple(sc.formation.edges), shape)

    if len(sc.reference.leader) != dim:
        raise ScenarioError(
            f"need {dim} components, got {len(sc.reference.leader)}",
            source=source,
            field="reference.leader",
        )
    try:
        reference = Reference.from_strings(sc.reference.leader, field="reference.leader")
    except ScenarioError as err:
        raise ScenarioError(err.detail, source=source, field=err.field) from None
    final = (
        None
        if sc.reference.final_point is None
        else _vector(sc.reference.final_point, dim, "reference.final_point", source)
    )
    waypoints = tuple(
        _vector(w, dim, f"reference.waypoints[{k}]", source)
        for k, w in enumerate(sc.reference.waypoints)
    )
    if final is None:  # documented default: where the reference is at the end of the run
        final = np.asarray(reference(float(sc.simulation.duration)), dtype=float)
    motion = LeaderMotion(reference, final, waypoints)

    if sc.initial.positions is not None:
        p0 = _matrix(sc.initial.positions, n, dim, "initial.positions", source)
    else:
        try:
            leader = spec.roles().leader
        except GraphError:
            leader = 1
        p0 = np.asarray(reference(0.0))[None, :] + shape - shape[leader - 1]  # Assumption 3.2.1
    v0 = (
        None
        if sc.initial.velocities is None
        else _matrix(sc.initial.velocities, n, dim, "initial.velocities", source)
    )

    sim = sc.simulation
    try:
        extra = {"plant": sc.plant} if getattr(module, "PLANT_FROM_SCENARIO", False) else {}
        loop, state0 = module.build_loop(spec, motion, params, InitialState(p0, v0), **extra)
    except GraphError as err:
        raise ScenarioError(
            f"law {sc.law.name!r} needs an acyclic MPF: {err}",
            source=source,
            field="formation.edges",
        ) from None
    except ScenarioError as err:
        raise ScenarioError(err.detail, source=source, field=err.field) from None
    except FormationError as err:
        raise _as_scenario_error(err, source, "law") from None
    if sim.method == "adaptive" and loop.law.has_reset:
        raise ScenarioError(
            f"law {sc.law.name!r} jumps after each step, which the adaptive solver "
            "cannot apply: use 'rk4'"
            + (
                " or set law.resetting = 'none'" if "resetting" in type(params).model_fields else ""
            ),
            source=source,
            field="simulation.method",
        )
    if any(v > 0 for v in sc.sensing.dropout.model_dump().values()):
        raise ScenarioError(
            f"law {sc.law.name!r} has no station ranges to drop",
            source=source,
            field="sensing.dropout",
        )
    if sc.sensing.edges is not None or any(v > 0 for v in sc.sensing.noise.model_dump().values()):
        loop = _with_sensing(loop, sc, n, source)
    return loop, state0


def _scenario_noise(sc: Scenario, sensor, source: str) -> dict:
    """The non-zero noise deviations; ScenarioError for a kind the law's sensor does not make."""
    noise = {k: v for k, v in sc.sensing.noise.model_dump().items() if v > 0}
    unused = sorted(set(noise) - set(sensor.kinds))
    if unused:
        raise ScenarioError(
            f"the law does not measure {unused[0]}",
            source=source,
            field=f"sensing.noise.{unused[0]}",
        )
    return noise


def _with_sensing(loop, sc: Scenario, n: int, source: str):
    """The loop with the scenario's sensing edges and noise on the law's own measurement kinds."""
    import equinox as eqx

    from formationkit.sensing import Sensor

    old = loop.sensor
    edges = old.edges if sc.sensing.edges is None else sc.sensing.edges
    noise = _scenario_noise(sc, old, source)
    if tuple(map(tuple, edges)) != old.edges:
        raise ScenarioError(
            "custom sensing edges are not supported by this law yet; "
            "it senses both directions of every constraint edge",
            source=source,
            field="sensing.edges",
        )
    kinds = {k: (k in old.kinds) for k in Sensor.KINDS}
    try:
        sensor = Sensor(n, edges, noise=noise, **kinds)
    except FormationError as err:
        raise _as_scenario_error(err, source, "sensing") from None
    return eqx.tree_at(lambda lp: lp.sensor, loop, sensor)
