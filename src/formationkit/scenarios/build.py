"""Scenario -> ClosedLoop and initial state: the scenario composes the loop.

One path for every law, plant and measurement kind, built-in or registered by a user
(:mod:`formationkit.registry`):

1. ``[law] name`` picks the law class; its ``Params`` check the ``[law]`` table.
2. The law's ``problem`` class reads its tables (``[formation]`` and ``[reference]``,
   or ``[world]``) and ``[initial]``.
3. ``[plant] model`` (default: the law's ``default_plant``) picks the plant class; its
   ``Params`` check the ``[plant]`` table, and it is built for the problem's agents.
   The law's ``input`` must be one the plant takes.
4. The sensor makes the law's ``measurements`` on the sensing graph of
   ``[sensing] edges`` (default: the problem's), with the file's noise and dropouts.
5. The law is built from its parameters, the problem, the sensor and the plant; the
   loop records the problem's constraint edges and the law's tracking.

Every error is a ScenarioError naming the file and the field; a part reports its
field as data (``FormationError.field``), never inside its message.
"""

from __future__ import annotations

from dataclasses import dataclass

from formationkit.errors import FormationError, GraphError, ScenarioError
from formationkit.scenarios.schema import Scenario
from formationkit.scenarios.validation import strict_validate


@dataclass(frozen=True)
class Built:
    """What a scenario builds: the loop, its initial state and the run's keyword arguments."""

    loop: object
    state0: tuple
    run_kwargs: dict


def _validated(model, data: dict, table: str, source: str):
    """A part's ``Params`` from its table, with strict types (:func:`strict_validate`)."""
    try:
        return strict_validate(model, data, (table,))
    except FormationError as err:
        raise ScenarioError(err.detail, source=source, field=err.field) from None


TABLES = (
    "formation", "world", "plant", "sensing", "law", "reference", "initial", "simulation",
    "deployment", "outputs",
)  # fmt: skip
"""The scenario's tables: a part's field outside them is one of ``default_field``'s."""


def _as_scenario_error(err: FormationError, source: str, default_field: str) -> ScenarioError:
    """A part's FormationError as a ScenarioError on its field (``default_field`` if none).

    A field that names no scenario table (a component's own parameter name, ``h``) is
    taken as a field of ``default_field`` (``law.h``).
    """
    if err.field is None:
        return ScenarioError(str(err), source=source, field=default_field)
    field = err.field
    if field.split(".")[0].split("[")[0] not in TABLES:
        field = f"{default_field}.{field}"
    return ScenarioError(err.detail, source=source, field=field)


def law_class(sc: Scenario, source: str = "<scenario>"):
    """The registered law class that ``[law] name`` names; ScenarioError on ``law.name``."""
    from formationkit.registry import LAWS

    try:
        return LAWS.get(sc.law.name)
    except FormationError as err:
        raise ScenarioError(str(err), source=source, field="law.name") from None


def law_params(sc: Scenario, source: str = "<scenario>"):
    """``(law class, validated [law] parameters)`` of a scenario."""
    cls = law_class(sc, source)
    return cls, _validated(cls.Params, sc.law.params(), "law", source)


def build(sc: Scenario, source: str = "<scenario>", *, initial_state=None) -> Built:
    """Check a validated scenario against itself and build its closed loop.

    ``initial_state(loop, x0)``: how the loop's state follows from its plant state ``x0``
    (default :meth:`~formationkit.sim.ClosedLoop.initial_state`, run op by op); a sweep,
    which builds thousands of loops of one structure, passes a compiled one.

    Raises
    ------
    ScenarioError
        Naming the file and field: an unknown law or plant, a plant whose input the law
        does not produce, a graph the law cannot use, a sensing graph that misses an
        edge the law reads, vectors of the wrong dimension, an unsafe or malformed
        reference expression, a reference the law cannot follow, a time grid that is
        not whole.
    """
    from formationkit.control.problems import reference_kind
    from formationkit.registry import PLANTS

    law_cls, params = law_params(sc, source)
    _check_time_grid(sc, source)
    problem = law_cls.problem.from_scenario(sc, law_cls, source)
    if law_cls.references and not {"trajectory", "goal"} & set(law_cls.references):
        kind = reference_kind(problem.motion.reference, float(sc.simulation.duration))
        if kind not in law_cls.references:
            raise ScenarioError(
                f"law {law_cls.name!r} follows a {' or '.join(law_cls.references)} leader "
                f"reference only; this one accelerates (p*''(t) != 0)",
                source=source,
                field="reference.leader",
            )
    plant_name = law_cls.default_plant if sc.plant is None else sc.plant.model
    try:
        plant_cls = PLANTS.get(plant_name)
    except FormationError as err:
        raise ScenarioError(str(err), source=source, field="plant.model") from None
    table = {} if sc.plant is None else sc.plant.params()
    plant_params = _validated(plant_cls.Params, table, "plant", source)
    try:
        plant = plant_cls.build(plant_params, problem.n_agents, problem.dim)
    except FormationError as err:
        raise _with_prefix(err, "plant", source) from None
    plant = _adapted(sc, law_cls, plant, source)
    noise = _scenario_noise(sc, law_cls, source)
    dropout = {k: v for k, v in sc.sensing.dropout.model_dump().items() if v > 0}
    try:
        loop, state0 = compose(
            law_cls,
            problem,
            params,
            plant,
            sensing_edges=sc.sensing.edges,
            noise=noise,
            dropout=dropout,
            initial_state=initial_state,
        )
    except GraphError as err:
        raise ScenarioError(
            f"law {law_cls.name!r} needs an acyclic MPF: {err}",
            source=source,
            field="formation.edges",
        ) from None
    except FormationError as err:
        raise _as_scenario_error(err, source, "law") from None
    if sc.deployment is not None:
        from formationkit.sim.deployment import deployed

        try:
            loop, state0 = deployed(
                loop, state0, sc.deployment, dt=sc.simulation.dt, duration=sc.simulation.duration
            )
        except FormationError as err:
            raise _as_scenario_error(err, source, "deployment") from None
    solver = _solver(sc, loop, source)
    _check_time_grid(sc, source, loop, state0)
    _check_figures(sc, loop, source)
    sim = sc.simulation
    run_kwargs = dict(t1=sim.duration, dt=sim.dt, solver=solver, save_dt=sim.save_dt, seed=sc.seed)
    return Built(loop, state0, run_kwargs)


def compose(
    law,
    problem,
    params,
    plant=None,
    *,
    sensing_edges=None,
    noise: dict | None = None,
    dropout: dict | None = None,
    initial_state=None,
):
    """``(ClosedLoop, state0)`` of a law on a problem: the Python path of a scenario file.

    Parameters
    ----------
    law:
        A registered law's name or a final :class:`formationkit.control.Law` subclass.
    problem:
        A :class:`~formationkit.control.FormationProblem` or
        :class:`~formationkit.control.WorldProblem`, as the law declares.
    params:
        The law's ``Params`` model, or a dict of its fields.
    plant:
        A plant for the problem's agents (default: the law's ``default_plant``).
    sensing_edges:
        The sensing graph, 1-based ``(i, j)``: agent i measures agent j (default: the
        problem's, the bidirectional constraint graph of a formation).
    noise, dropout:
        Standard deviation by measurement kind; dropout probability by kind.
    initial_state:
        ``initial_state(loop, x0)``, the loop's state from its plant state (default
        :meth:`ClosedLoop.initial_state <formationkit.sim.ClosedLoop.initial_state>`).

    Raises
    ------
    FormationError
        With ``field`` set to the scenario field at fault: ``plant.model`` for a plant
        whose input the law does not produce, ``sensing.edges`` for a sensing graph
        that misses an edge the law reads, ``law.*`` for its parameters.
    """
    from formationkit.registry import LAWS, PLANTS
    from formationkit.sensing import Sensor
    from formationkit.sim.system import ClosedLoop

    law_cls = LAWS.get(law) if isinstance(law, str) else law
    if not isinstance(problem, law_cls.problem):
        raise FormationError(
            f"law {law_cls.name!r} is built on a {law_cls.problem.__name__}, got "
            f"{type(problem).__name__}",
            field="problem",
        )
    if isinstance(params, dict):
        params = strict_validate(law_cls.Params, params, ("law",))
    if plant is None:
        plant_cls = PLANTS.get(law_cls.default_plant)
        plant = plant_cls.build(plant_cls.Params(), problem.n_agents, problem.dim)
    if not law_cls.input.accepts(plant.input):
        raise FormationError(
            f"law {law_cls.name!r} commands {law_cls.input.describe()}; plant "
            f"{plant.name!r} takes {plant.input.describe()}",
            field="plant.model",
        )
    edges = problem.sensing_edges() if sensing_edges is None else sensing_edges
    try:
        sensor = Sensor(
            problem.n_agents,
            edges,
            kinds=law_cls.measurements,
            noise=noise or {},
            stations=problem.stations,
            dropout=dropout or {},
        )
    except FormationError as err:
        if err.field is not None:
            raise
        raise FormationError(str(err), field="sensing") from None
    law_instance = law_cls.build(problem, params, sensor, plant)
    tracking = law_instance.tracking()
    loop = ClosedLoop(
        plant,
        sensor,
        law_instance,
        **problem.loop_fields(),
        reference=None if tracking is None else tracking.reference,
        tracked_agents=() if tracking is None else tuple(tracking.agents),
    )
    x0 = law_instance.initial_plant_state(plant, problem.initial)
    return loop, loop.initial_state(x0) if initial_state is None else initial_state(loop, x0)


def _adapted(sc: Scenario, law_cls, plant, source: str):
    """``plant``, or the adapter of ``plant.adapters()`` whose input the law commands.

    Where several adapters take the law's input (a law of any order on a plant with a
    velocity and an acceleration adapter), ``[plant.adapter] model`` names the one
    (its ``name``); default: the first.

    ScenarioError on ``plant.adapter`` for adapter parameters the loop does not need, or
    that the adapter's ``Params`` refuse; on ``plant.adapter.model`` for a name that is
    none of the plant's adapters for the law; on ``plant.model`` when the law commands an
    input neither the plant nor any of its adapters takes.
    """
    table = None if sc.plant is None else sc.plant.adapter
    if law_cls.input.accepts(plant.input):
        if table is not None:
            raise ScenarioError(
                f"plant {plant.name!r} takes the {law_cls.input.describe()} law "
                f"{law_cls.name!r} commands: it needs no adapter",
                source=source,
                field="plant.adapter",
            )
        return plant
    fields = dict(table or {})
    chosen = fields.pop("model", None)
    fitting = [
        adapter
        for adapter in plant.adapters()
        if law_cls.input.accepts(adapter.wrap(adapter.Params(), plant).input)
    ]
    if not fitting:
        raise ScenarioError(
            f"law {law_cls.name!r} commands {law_cls.input.describe()}; plant {plant.name!r} "
            f"takes {plant.input.describe()}, and has no adapter from it",
            source=source,
            field="plant.model",
        )
    if chosen is not None:
        named = [adapter for adapter in fitting if adapter.name == chosen]
        if not named:
            raise ScenarioError(
                f"must be one of {', '.join(a.name for a in fitting)}, got {chosen!r}",
                source=source,
                field="plant.adapter.model",
            )
        fitting = named
    adapter = fitting[0]
    params = _validated(adapter.Params, fields, "plant.adapter", source)
    try:
        return adapter.wrap(params, plant)
    except FormationError as err:
        raise _as_scenario_error(err, source, "plant.adapter") from None


def _with_prefix(err: FormationError, table: str, source: str) -> ScenarioError:
    """A plant's FormationError on its own field name as the scenario's ``table.field``."""
    if err.field is not None:
        field = err.field if err.field.startswith(f"{table}.") else f"{table}.{err.field}"
        return ScenarioError(err.detail, source=source, field=field)
    name, sep, detail = str(err).partition(": ")
    if sep and name.replace("[", "").replace("]", "").replace(".", "").isidentifier():
        return ScenarioError(detail, source=source, field=f"{table}.{name}")
    return ScenarioError(str(err), source=source, field=table)


def _solver(sc: Scenario, loop, source: str):
    """The registered solver ``simulation.method`` names, made from ``[simulation]``; checked
    against the loop (a noisy sensor, resets it cannot locate) naming ``simulation.method``."""
    from formationkit.registry import SOLVERS

    try:
        solver = SOLVERS.get(sc.simulation.method).from_simulation(sc.simulation)
        solver.check(loop)
    except FormationError as err:
        raise ScenarioError(err.detail, source=source, field="simulation.method") from None
    return solver


def _check_figures(sc: Scenario, loop, source: str) -> None:
    from formationkit.plotting import FIGURES

    for k, name in enumerate(sc.outputs.figures or ()):
        if name not in FIGURES:
            raise ScenarioError(
                f"unknown figure {name!r}, expected one of {sorted(FIGURES)}",
                source=source,
                field=f"outputs.figures[{k}]",
            )


_GRID_FIELDS = {"t1": "simulation.duration", "dt": "simulation.dt", "save_dt": "simulation.save_dt"}


def _check_time_grid(sc: Scenario, source: str, loop=None, state0=None) -> None:
    """The time grid whole and not too long (and, given the loop, its records fitting in
    memory), ScenarioError on the ``simulation`` field at fault."""
    from formationkit.sim.scan import check_records_fit, time_grid

    sim = sc.simulation
    try:
        n_save, _ = time_grid(0.0, sim.duration, sim.dt, sim.save_dt)
        if loop is not None:
            loop.plant.check_step(sim.dt)
            check_records_fit(loop, state0, n_save)
    except FormationError as err:
        field = _GRID_FIELDS.get(err.field or "", "simulation")
        raise ScenarioError(err.detail, source=source, field=field) from None


def _scenario_noise(sc: Scenario, law_cls, source: str) -> dict:
    """The non-zero noise deviations; ScenarioError for a kind the law does not measure."""
    noise = {k: v for k, v in sc.sensing.noise.model_dump().items() if v > 0}
    unused = sorted(set(noise) - set(law_cls.measurements))
    if unused:
        raise ScenarioError(
            f"law {law_cls.name!r} does not measure {unused[0]}",
            source=source,
            field=f"sensing.noise.{unused[0]}",
        )
    return noise
