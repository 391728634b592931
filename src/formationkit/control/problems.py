"""What a law is built on: a formation problem or a world problem.

A law declares its ``problem`` class (:class:`formationkit.control.Law`):

* :class:`FormationProblem`: a directed constraint graph with its desired shape
  (:class:`~formationkit.control.setup.FormationSpec`), the leader's motion
  (:class:`~formationkit.control.setup.LeaderMotion`) and the initial state
  (:class:`~formationkit.control.setup.InitialState`); scenario tables ``[formation]``,
  ``[reference]`` and ``[initial]``;
* :class:`WorldProblem`: vehicles among stations (:class:`formationkit.world.Stations`)
  and their initial state; tables ``[world]`` and ``[initial]``.

Each problem reads its own tables from a validated scenario (``from_scenario``), gives the
default sensing graph and what the loop records of it (the constraint edges and their
desired distances), so that one builder serves every law without a case per law.
"""

from __future__ import annotations

from dataclasses import dataclass

import jax.numpy as jnp
import numpy as np

from formationkit.control.setup import FormationSpec, InitialState, LeaderMotion


def _rows(rows, n: int, dim: int, field: str, source: str) -> np.ndarray:
    """``rows`` as an ``(n, dim)`` array; ScenarioError naming ``field`` otherwise."""
    from formationkit.errors import ScenarioError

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
    from formationkit.errors import ScenarioError

    if len(row) != dim:
        raise ScenarioError(
            f"need a vector of dimension {dim}, got {len(row)}", source=source, field=field
        )
    return np.asarray(row, dtype=float)


def _initial(sc, n: int, dim: int, positions: np.ndarray, source: str) -> InitialState:
    """The ``[initial]`` table for ``n`` agents in ``dim``-D (positions already decided)."""
    from formationkit.errors import ScenarioError

    init = sc.initial
    velocities = headings = None
    if init.velocities is not None:
        velocities = _rows(init.velocities, n, dim, "initial.velocities", source)
    if init.headings is not None:
        if len(init.headings) != n:
            raise ScenarioError(
                f"need one heading per agent ({n}), got {len(init.headings)}",
                source=source,
                field="initial.headings",
            )
        headings = np.asarray(init.headings, dtype=float)
    return InitialState(positions, velocities, headings)


def _refuse_tables(sc, tables: tuple[str, ...], law: str, source: str) -> None:
    """ScenarioError for a table among ``formation``, ``reference``, ``world`` given but not
    in ``tables``, or in ``tables`` but missing."""
    from formationkit.errors import ScenarioError

    for table in ("formation", "reference", "world"):
        if getattr(sc, table) is not None and table not in tables:
            raise ScenarioError(
                f"law {law!r} takes no [{table}] table (it needs "
                f"{', '.join(f'[{t}]' for t in tables)})",
                source=source,
                field=table,
            )
    for table in tables:
        if getattr(sc, table) is None:
            raise ScenarioError(f"law {law!r} needs a [{table}] table", source=source, field=table)


@dataclass(frozen=True)
class FormationProblem:
    """A formation to hold: constraint graph and shape, the leader's motion, the start.

    ``spec`` is the :class:`FormationSpec`, ``motion`` the :class:`LeaderMotion` (``None``
    for a law that follows no leader: its scenario has no ``[reference]`` table and gives
    ``initial.positions``) and ``initial`` the :class:`InitialState`.
    """

    spec: FormationSpec
    motion: LeaderMotion | None
    initial: InitialState

    @property
    def n_agents(self) -> int:
        return self.spec.n

    @property
    def dim(self) -> int:
        return self.spec.dim

    @property
    def stations(self):
        """A formation has no stations to range to."""
        return None

    def sensing_edges(self) -> list[tuple[int, int]]:
        """The default sensing graph: both directions of every constraint edge (section 3.2)."""
        return self.spec.bidirectional_edges()

    def loop_fields(self) -> dict:
        """What the loop records of the problem: the constraint edges' distance errors."""
        return {
            "constraint_edges": self.spec.edges,
            "desired_distance": self.spec.desired_distances(),
        }

    @classmethod
    def from_scenario(cls, sc, law_cls, source: str = "<scenario>") -> FormationProblem:
        """The ``[formation]``, ``[reference]`` and ``[initial]`` tables of a validated scenario.

        ``law_cls`` is the law class: the ``[reference]`` table is required if it follows a
        leader (its ``references`` are not empty), refused otherwise.

        Raises ScenarioError naming the file and field: unknown agents in an edge or a
        self-loop, a shape with the wrong number of rows or of the wrong dimension
        (``formation.shape``), a reference of the wrong dimension, an unsafe expression.
        """
        from formationkit.errors import GraphError, ScenarioError
        from formationkit.references import Reference

        law = law_cls.name
        tables = ("formation", "reference") if law_cls.references else ("formation",)
        _refuse_tables(sc, tables, law, source)
        form = sc.formation
        dim = form.dim
        if form.shape is None:
            raise ScenarioError(
                f"law {law!r} needs the desired shape", source=source, field="formation.shape"
            )
        n = form.n_agents if form.n_agents is not None else len(form.shape)
        for k, (i, j) in enumerate(form.edges):
            for a in (i, j):
                if not 1 <= a <= n:
                    field = "formation.shape" if form.n_agents is None else "formation.n_agents"
                    raise ScenarioError(
                        f"has {n} agents, but edge formation.edges[{k}] = ({i}, {j}) names "
                        f"agent {a}",
                        source=source,
                        field=field,
                    )
            if i == j:
                raise ScenarioError(
                    f"self-loop ({i}, {j})", source=source, field=f"formation.edges[{k}]"
                )
        shape = _rows(form.shape, n, dim, "formation.shape", source)
        spec = FormationSpec(tuple(form.edges), shape)
        if sc.reference is None:
            if sc.initial.positions is None:
                raise ScenarioError(
                    f"law {law!r} follows no leader: give the agents' start positions",
                    source=source,
                    field="initial.positions",
                )
            p0 = _rows(sc.initial.positions, n, dim, "initial.positions", source)
            return cls(spec, None, _initial(sc, n, dim, p0, source))
        ref = sc.reference
        if len(ref.leader) != dim:
            raise ScenarioError(
                f"need {dim} components, got {len(ref.leader)}",
                source=source,
                field="reference.leader",
            )
        try:
            reference = Reference.from_strings(ref.leader, field="reference.leader")
        except ScenarioError as err:
            raise ScenarioError(err.detail, source=source, field=err.field) from None
        _finite_at_start(reference, ref.leader, source)
        final = None
        if ref.final_point is not None:
            final = _vector(ref.final_point, dim, "reference.final_point", source)
        waypoints = tuple(
            _vector(w, dim, f"reference.waypoints[{k}]", source)
            for k, w in enumerate(ref.waypoints)
        )
        if final is None:  # documented default: where the reference is at the end of the run
            final = np.asarray(reference(float(sc.simulation.duration)), dtype=float)
        motion = LeaderMotion(reference, final, waypoints)
        if sc.initial.positions is not None:
            p0 = _rows(sc.initial.positions, n, dim, "initial.positions", source)
        else:
            try:
                leader = spec.roles().leader
            except GraphError:
                leader = 1
            p0 = np.asarray(reference(0.0))[None, :] + shape - shape[leader - 1]  # Assumption 3.2.1
        return cls(spec, motion, _initial(sc, n, dim, p0, source))


def _finite_at_start(reference, texts, source: str) -> None:
    """ScenarioError naming the first component of p_1*(t) or p_1*'(t) not finite at t = 0."""
    from formationkit.errors import ScenarioError

    for what, values in (("", reference(0.0)), ("its rate ", reference.velocity(0.0))):
        for k, value in enumerate(np.asarray(values, dtype=float).reshape(-1)):
            if not np.isfinite(value):
                raise ScenarioError(
                    f"{texts[k]!r}: {what}is {value} at t = 0, where the run starts",
                    source=source,
                    field=f"reference.leader[{k}]",
                )


def reference_kind(reference, duration: float) -> str:
    """``"constant_velocity"`` if p*''(t) vanishes at 33 times over ``[0, duration]``, else
    ``"trajectory"`` (the acceleration by ``jax.jacfwd`` of the velocity)."""
    import jax

    times = jnp.linspace(0.0, duration, 33)
    acceleration = np.asarray(jax.vmap(jax.jacfwd(reference.velocity))(times))
    scale = 1e-9 * max(1.0, float(np.abs(np.asarray(jax.vmap(reference)(times))).max()))
    return "constant_velocity" if np.all(np.abs(acceleration) <= scale) else "trajectory"


@dataclass(frozen=True)
class WorldProblem:
    """Vehicles among stations (thesis ch. 5-6): the ``[world]`` table and the start.

    ``stations`` is a :class:`formationkit.world.Stations`; ``initial`` the vehicles'
    :class:`InitialState`. The vehicles do not sense each other: the default sensing
    graph is empty and a scenario's ``sensing.edges`` is refused.
    """

    stations: object
    initial: InitialState

    @property
    def n_agents(self) -> int:
        return int(np.shape(self.initial.positions)[0])

    @property
    def dim(self) -> int:
        return int(np.shape(self.initial.positions)[1])

    def sensing_edges(self) -> list[tuple[int, int]]:
        """Vehicles among stations sense no other vehicle."""
        return []

    def loop_fields(self) -> dict:
        """A world problem has no constraint edges."""
        return {}

    @classmethod
    def from_scenario(cls, sc, law_cls, source: str = "<scenario>") -> WorldProblem:
        """The ``[world]`` and ``[initial]`` tables of a validated scenario for ``law_cls``."""
        from formationkit.errors import FormationError, ScenarioError
        from formationkit.world import Stations

        law = law_cls.name
        _refuse_tables(sc, ("world",), law, source)
        world = sc.world
        dim = world.dim
        stations = _rows(world.stations, len(world.stations), dim, "world.stations", source)
        velocity = None
        if world.station_velocity is not None:
            velocity = _vector(world.station_velocity, dim, "world.station_velocity", source)
        if sc.initial.positions is None:
            raise ScenarioError(
                "need the vehicles' start positions, one per vehicle",
                source=source,
                field="initial.positions",
            )
        n = len(sc.initial.positions)
        p0 = _rows(sc.initial.positions, n, dim, "initial.positions", source)
        if sc.sensing.edges is not None:
            raise ScenarioError(
                f"law {law!r}: vehicles among stations do not sense each other",
                source=source,
                field="sensing.edges",
            )
        try:
            world_stations = Stations(stations, velocity)
        except FormationError as err:
            raise ScenarioError(str(err), source=source, field="world") from None
        return cls(world_stations, _initial(sc, n, dim, p0, source))
