"""``formationkit list``, ``graph`` and ``show``: what is registered, a formation, a result."""

from __future__ import annotations

from pathlib import Path

import typer

from formationkit.cli.app import PLUGIN_HELP, app, load_plugins
from formationkit.errors import FormationError, ScenarioError


@app.command("list")
def list_scenarios(
    plugin: list[Path] = typer.Option([], "--plugin", help=PLUGIN_HELP),
    law: str | None = typer.Option(None, "--law", help="Show one law's [law] fields."),
    plant: str | None = typer.Option(None, "--plant", help="Show one plant's [plant] fields."),
) -> None:
    """List the built-in scenarios and the registered laws, plants and solvers (--plugin adds)."""
    load_plugins(plugin)
    from rich.console import Console
    from rich.table import Table

    if law is not None or plant is not None:
        _print_parameters(law, plant)
        return

    from formationkit.registry import LAWS, PLANTS, SOLVERS
    from formationkit.scenarios import builtin_names, load_scenario, resolve

    table = Table("scenario", "thesis figures", "description", title="built-in scenarios")
    for name in builtin_names():
        sc = load_scenario(resolve(name)[1], name)
        table.add_row(name, ", ".join(f"Fig. {f}" for f in sc.thesis_figures), sc.description)
    console = Console()
    console.print(table)
    laws = Table("law", "on", "commands", "default plant", "measures", title="laws")
    for law in LAWS.classes():
        laws.add_row(
            law.name,
            law.problem.__name__.removesuffix("Problem").lower(),
            law.input.describe(),
            law.default_plant,
            ", ".join(law.measurements),
        )
    console.print(laws)
    plants = Table("plant", "takes", "adapters (defaults)", title="plants")
    for plant in PLANTS.classes():
        if why := plant.unavailable():
            plants.add_row(plant.name, f"unavailable here: {why}", "")
            continue
        example = plant.build(plant.Params(), 1, 2)
        adapters = ", ".join(f"{a.name} {a.Params().model_dump()}" for a in example.adapters())
        plants.add_row(plant.name, example.input.describe(), adapters)
    console.print(plants)
    solvers = Table("solver (simulation.method)", "batches and gradients", "what it is",
                    title="solvers")  # fmt: skip
    for solver in SOLVERS.classes():
        summary = (solver.__doc__ or "").strip().splitlines()[0]
        solvers.add_row(solver.name, "yes" if solver.batches else "no", summary)
    console.print(solvers)


def _print_parameters(law: str | None, plant: str | None) -> None:
    """The field tables of one law's or plant's parameter model (and the plant's adapters)."""
    from rich.console import Console
    from rich.markup import escape
    from rich.table import Table

    from formationkit.parameters import parameter_rows
    from formationkit.registry import LAWS, PLANTS

    models = []
    if law is not None:
        cls = LAWS.get(law)
        models.append((f"law {cls.name!r}: [law] fields", cls.Params))
    if plant is not None:
        cls = PLANTS.get(plant)
        models.append((f"plant {cls.name!r}: [plant] fields", cls.Params))
        if why := cls.unavailable():
            raise FormationError(why, field="--plant")
        for adapter in cls.build(cls.Params(), 1, 2).adapters():
            models.append((f"adapter {adapter.name!r}: [plant.adapter] fields", adapter.Params))
    console = Console()
    for title, model in models:
        if not model.model_fields:
            console.print(escape(f"{title}: none besides model"))
            continue
        table = Table("field", "type", "default", "meaning", title=escape(title))
        for row in parameter_rows(model):
            table.add_row(row.name, row.type, row.default, row.meaning)
        console.print(table)


@app.command()
def graph(
    file: str = typer.Argument(..., help="Scenario or formation TOML file, or a built-in name."),
    plot: str | None = typer.Option(
        None, "--plot", help="Draw the graph with its roles (and its flexes) to FILE.png."
    ),
    plugin: list[Path] = typer.Option([], "--plugin", help=PLUGIN_HELP),
) -> None:
    """Report on a formation: roles, DOF, rigidity, persistence, acyclic MPF, flexes."""
    load_plugins(plugin)
    from rich.console import Console
    from rich.table import Table

    from formationkit.errors import GraphError
    from formationkit.graphs.report import formation_report
    from formationkit.scenarios import parse_toml, resolve

    if plot is not None:
        from formationkit.outputs import check_output_file

        plot = check_output_file(plot, "--plot")
    source, text = resolve(file)
    formation = parse_toml(text, source).get("formation")
    if not isinstance(formation, dict) or "edges" not in formation:
        raise ScenarioError(
            "needs a [formation] table with edges", source=source, field="formation.edges"
        )
    dim = formation.get("dim", 2)
    try:
        rows = formation_report(formation["edges"], dim=dim, source=source)
    except GraphError as err:
        raise ScenarioError(str(err), source=source, field="formation.edges") from None
    shape, flexes = _flexes(formation, dim, source)
    if shape is None:
        rows.append(("infinitesimal motions", "give formation.shape to see them"))
    else:
        count = f"no: {len(flexes)} flex{'es' if len(flexes) > 1 else ''}" if len(flexes) else "yes"
        rows.append(("infinitesimally rigid at formation.shape", count))
    table = Table("property", "value", title="formation report")
    for name, value in rows:
        table.add_row(name, value)
    console = Console()
    console.print(table)
    if len(flexes):
        motions = Table("flex", *(f"agent {a + 1}" for a in range(flexes.shape[1])),
                        title="flexes: agent velocities that keep every constraint length, to "
                        "first order (an orthonormal basis, trivial motions left out)")  # fmt: skip
        for k, flex in enumerate(flexes):
            motions.add_row(f"flex {k + 1}", *("(" + ", ".join(f"{v:+.3f}" for v in row) + ")"
                                               for row in flex))  # fmt: skip
        console.print(motions)
    if plot is not None:
        _plot_graph(formation["edges"], dim, shape, flexes, plot)
        typer.echo(str(plot))


def _flexes(formation: dict, dim: int, source: str):
    """``(shape or None, flexes (k, N, d))`` of the file's formation.shape."""
    import numpy as np

    from formationkit.errors import GraphError
    from formationkit.graphs import as_edge_list, nontrivial_flexes, num_agents
    from formationkit.graphs.formation import as_positions

    n = num_agents(as_edge_list(formation["edges"]), formation.get("n_agents"))
    if formation.get("shape") is None:
        return None, np.zeros((0, n, dim))
    try:
        shape = as_positions(formation["shape"], n=n, dim=dim)
        return shape, nontrivial_flexes(formation["edges"], shape)
    except (GraphError, ValueError, TypeError) as err:
        raise ScenarioError(str(err), source=source, field="formation.shape") from None


def _plot_graph(edges, dim: int, shape, flexes, path) -> None:
    from formationkit.errors import GraphError
    from formationkit.graphs import as_edge_list, mpf_roles, num_agents
    from formationkit.plotting import save_figure
    from formationkit.plotting.graph import plot_formation_graph

    pairs = as_edge_list(edges)
    try:
        roles = mpf_roles(pairs, dim=dim)
    except GraphError:
        roles = None
    fig = plot_formation_graph(pairs, num_agents(pairs), shape, roles, flexes)
    save_figure(fig, path)


@app.command()
def show(
    result: Path = typer.Argument(..., help="A result file (result.nc), or its folder."),
    plugin: list[Path] = typer.Option([], "--plugin", help=PLUGIN_HELP),
) -> None:
    """Print a result: the run, its dimensions, variables with units, claims, final errors."""
    load_plugins(plugin)
    from rich.console import Console

    from formationkit.show import load_result, show_result

    ds = load_result(result)
    console = Console()
    for renderable in show_result(ds, str(result)):
        console.print(renderable)
