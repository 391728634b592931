"""The ``formationkit`` command: list, run, graph, compare, sweep, reproduce, report, show, animate.

A user's mistake (a malformed scenario, an unknown ``--set`` key, a graph a law
cannot use) prints one line on stderr and exits with status 2; a run that
blows up exits with status 1. Neither prints a traceback or leaves a file.
"""

from __future__ import annotations

import sys
from pathlib import Path

import typer

from formationkit.errors import FormationError, ScenarioError, SimulationError

app = typer.Typer(
    add_completion=False, no_args_is_help=True, help="Formation control after Guler 2015."
)

PLUGIN_HELP = (
    "A Python file that registers laws, plants or measurement kinds (repeatable); "
    "it is imported, so its code runs. Scenario files only name registered parts."
)


def _load_plugins(paths: list[Path]) -> None:
    """Import each ``--plugin`` file (:func:`formationkit.registry.load_plugin`)."""
    if paths:
        from formationkit.registry import load_plugins

        load_plugins(paths)


@app.command("list")
def list_scenarios(
    plugin: list[Path] = typer.Option([], "--plugin", help=PLUGIN_HELP),
    law: str | None = typer.Option(None, "--law", help="Show one law's [law] fields."),
    plant: str | None = typer.Option(None, "--plant", help="Show one plant's [plant] fields."),
) -> None:
    """List the built-in scenarios and the registered laws, plants and solvers (--plugin adds)."""
    _load_plugins(plugin)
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
def run(
    scenario: str = typer.Argument(..., help="Built-in scenario name or TOML file."),
    out: Path = typer.Option(..., "--out", help="Output folder for result.nc and the figures."),
    set_: list[str] = typer.Option([], "--set", help="Override a field: key=value (TOML value)."),
    plugin: list[Path] = typer.Option([], "--plugin", help=PLUGIN_HELP),
) -> None:
    """Run a scenario; write OUT/result.nc and its figures as PNG."""
    _load_plugins(plugin)
    from formationkit.runner import run_scenario

    result = run_scenario(scenario, out, set_)
    for path in result.files:
        typer.echo(str(path))


@app.command()
def graph(
    file: str = typer.Argument(..., help="Scenario or formation TOML file, or a built-in name."),
    plugin: list[Path] = typer.Option([], "--plugin", help=PLUGIN_HELP),
) -> None:
    """Report on a formation: roles, DOF, rigidity, persistence, acyclic MPF."""
    _load_plugins(plugin)
    from rich.console import Console

    from formationkit.graphs.report import formation_report
    from formationkit.scenarios import parse_toml, resolve

    source, text = resolve(file)
    data = parse_toml(text, source)
    formation = data.get("formation")
    if not isinstance(formation, dict) or "edges" not in formation:
        raise ScenarioError(
            "needs a [formation] table with edges", source=source, field="formation.edges"
        )
    from rich.table import Table

    from formationkit.errors import GraphError

    try:
        rows = formation_report(formation["edges"], dim=formation.get("dim", 2), source=source)
    except GraphError as err:
        raise ScenarioError(str(err), source=source, field="formation.edges") from None
    table = Table("property", "value", title="formation report")
    for name, value in rows:
        table.add_row(name, value)
    Console().print(table)


@app.command()
def compare(
    out: Path = typer.Option(..., "--out", help="Folder for compare.md, compare.csv, compare.png."),
    formation: str = typer.Option(
        "fig3.6", "--formation", help="Scenario or formation TOML (edges and shape), or a built-in."
    ),
    agents: int = typer.Option(
        0, "--agents", help="Use a random Henneberg MPF of N agents instead."
    ),
    seed: int = typer.Option(0, "--seed", help="Seed of the random MPF and the perturbed start."),
    duration: float = typer.Option(50.0, "--duration", help="Seconds of motion."),
    dt: float = typer.Option(0.01, "--dt", help="RK4 step."),
    velocity: str = typer.Option(
        "0.5,0.25", "--velocity", help="Leader velocity, comma-separated."
    ),
    transient: float = typer.Option(10.0, "--transient", help="Seconds left out of the errors."),
    tolerance: float = typer.Option(0.05, "--tolerance", help="Shape tolerance for time to shape."),
    law: list[str] = typer.Option(
        [], "--law", help="Compare only this registered law (repeatable; default: every one)."
    ),
    plugin: list[Path] = typer.Option([], "--plugin", help=PLUGIN_HELP),
) -> None:
    """Run every formation law with comparison parameters on one formation and leader motion."""
    _load_plugins(plugin)
    from formationkit.analysis.compare import compare_laws, to_csv, to_markdown
    from formationkit.atomic import write_text
    from formationkit.plotting import save_figure
    from formationkit.plotting.compare import plot_comparison

    spec, label = _comparison_formation(formation, agents, seed)
    try:
        vel = [float(v) for v in velocity.split(",")]
    except ValueError:
        raise ScenarioError(
            f"expected numbers separated by commas, got {velocity!r}", field="--velocity"
        ) from None
    result = compare_laws(
        spec,
        vel,
        duration=duration,
        dt=dt,
        transient=transient,
        tolerance=tolerance,
        seed=seed,
        laws=list(law) or None,
        progress=lambda name: typer.echo(f"running {name} on {label}", err=True),
    )
    rows = result.rows
    title = f"{label}, leader velocity {vel}, {duration:g} s, RK4 dt = {dt:g}, "
    title += f"transient {transient:g} s"
    write_text(out / "compare.md", to_markdown(rows, title))
    write_text(out / "compare.csv", to_csv(rows))
    figure = plot_comparison(result.datasets, result.leader, result.reference, title)
    save_figure(figure, out / "compare.png")
    typer.echo(to_markdown(rows, title))


def _comparison_formation(formation: str, agents: int, seed: int):
    """The formation of ``compare``: a random Henneberg MPF (median d* scaled to 1) or a file's."""
    import numpy as np

    from formationkit.control.setup import FormationSpec
    from formationkit.scenarios import parse_toml, resolve

    if agents:
        from formationkit.graphs import henneberg_mpf

        if agents < 3:
            raise ScenarioError(f"need at least 3 agents, got {agents}", field="--agents")
        mpf = henneberg_mpf(agents, dim=2, seed=seed)
        spec = FormationSpec(tuple(mpf.edges), mpf.positions)
        scale = float(np.median(spec.desired_distances()))
        return FormationSpec(
            spec.edges, spec.shape / scale
        ), f"Henneberg MPF N = {agents} (seed {seed})"
    source, text = resolve(formation)
    table = parse_toml(text, source).get("formation", {})
    if "edges" not in table or "shape" not in table:
        raise ScenarioError(
            "needs a [formation] table with edges and shape", source=source, field="formation"
        )
    try:
        spec = FormationSpec(
            tuple(tuple(e) for e in table["edges"]), np.asarray(table["shape"], float)
        )
    except (FormationError, ValueError, TypeError) as err:
        raise ScenarioError(str(err), source=source, field="formation") from None
    return spec, f"{source} formation (N = {spec.n})"


@app.command()
def sweep(
    file: Path = typer.Argument(..., help="Sweep file (TOML): a base scenario and what to vary."),
    out: Path = typer.Option(..., "--out", help="Folder for sweep.zarr and summary.csv."),
    workers: int = typer.Option(
        -1, "--workers", help="Local worker processes (default: one per core; 0: in this process)."
    ),
    scheduler: str = typer.Option(
        "", "--scheduler", help="Address of a Dask distributed scheduler to run the chunks on."
    ),
    plugin: list[Path] = typer.Option([], "--plugin", help=PLUGIN_HELP),
) -> None:
    """Run (or resume) a sweep: OUT/sweep.zarr with one row per run, and OUT/summary.csv."""
    _load_plugins(plugin)
    import os

    from rich.console import Console

    from formationkit.sweep import run_sweep, summary_table

    if workers < -1:
        raise ScenarioError(f"must be >= 0, got {workers}", field="--workers")
    outcome = run_sweep(
        file,
        out,
        workers=(os.cpu_count() or 1) if workers == -1 else workers,
        scheduler=scheduler or None,
    )
    console = Console()
    console.print(summary_table(outcome.dataset))
    skipped = f", {outcome.chunks_skipped} already done" if outcome.chunks_skipped else ""
    console.print(
        f"{outcome.plan.n_runs} runs in {len(outcome.plan.chunks)} chunks "
        f"({outcome.chunks_run} run now{skipped}) in {outcome.seconds:.1f} s: "
        f"{outcome.store}, {outcome.summary}"
    )


@app.command()
def reproduce(
    out: Path = typer.Option(Path("results"), "--out", help="Folder for every experiment."),
    only: list[str] = typer.Option(
        [], "--only", help="Run only this built-in scenario (repeatable; no experiments then)."
    ),
    plugin: list[Path] = typer.Option([], "--plugin", help=PLUGIN_HELP),
) -> None:
    """Run every built-in thesis scenario and experiment; write results, index.html, report.md."""
    _load_plugins(plugin)
    from formationkit.reproduce import reproduce_all
    from formationkit.scenarios import builtin_names

    unknown = [name for name in only if name not in builtin_names()]
    if unknown:
        raise ScenarioError(
            f"not a built-in scenario: {unknown[0]!r} (formationkit list names them)",
            field="--only",
        )
    page = reproduce_all(out, list(only) or None, progress=True)
    typer.echo(str(page))


@app.command()
def report(
    results: Path = typer.Argument(..., help="A results folder (of reproduce, or of runs)."),
    plugin: list[Path] = typer.Option([], "--plugin", help=PLUGIN_HELP),
) -> None:
    """Write RESULTS/index.html and RESULTS/report.md from the results already in the folder."""
    _load_plugins(plugin)
    from formationkit.report import write_report

    typer.echo(str(write_report(results)))


@app.command()
def animate(
    result: Path = typer.Argument(..., help="A result file (result.nc) written by `run`."),
    out: Path = typer.Option(..., "--out", help="Animation file: FILE.gif or FILE.mp4."),
    frames: int = typer.Option(120, "--frames", help="Frames, spread evenly over the record."),
    fps: float = typer.Option(15.0, "--fps", help="Frames per second of playback."),
    trail: float | None = typer.Option(
        None, "--trail", help="Seconds of path behind each agent (default: a quarter of the run)."
    ),
    plugin: list[Path] = typer.Option([], "--plugin", help=PLUGIN_HELP),
) -> None:
    """Animate a result: the agents, their trails, the formation graph, leader and targets."""
    _load_plugins(plugin)
    from formationkit.plotting.animate import animate as write_animation
    from formationkit.sim.trajectory import load_dataset

    if not result.is_file():
        raise ScenarioError("no such file", source=str(result))
    try:
        ds = load_dataset(result)
    except Exception as err:  # h5netcdf/h5py raise OSError, ValueError or their own errors
        reason = str(err).splitlines()[0] if str(err) else type(err).__name__
        raise ScenarioError(f"not a NetCDF result file ({reason})", source=str(result)) from None
    try:
        path = write_animation(ds, out, frames=frames, fps=fps, trail=trail)
    except ScenarioError as err:  # name the result file when the dataset is at fault
        source = None if (err.field or "").startswith("--") else str(result)
        raise ScenarioError(err.detail, source=source, field=err.field) from None
    typer.echo(str(path))


@app.command()
def show(
    result: Path = typer.Argument(..., help="A result file (result.nc), or its folder."),
    plugin: list[Path] = typer.Option([], "--plugin", help=PLUGIN_HELP),
) -> None:
    """Print a result: the run, its dimensions, variables with units, claims, final errors."""
    _load_plugins(plugin)
    from rich.console import Console

    from formationkit.show import load_result, show_result

    ds = load_result(result)
    console = Console()
    for renderable in show_result(ds, str(result)):
        console.print(renderable)


def main() -> None:
    """Entry point: user mistakes become one line on stderr, never a traceback."""
    try:
        app(standalone_mode=False)
    except SimulationError as err:
        print(f"formationkit: {err}", file=sys.stderr)
        sys.exit(1)
    except FormationError as err:
        print(f"formationkit: {err}", file=sys.stderr)
        sys.exit(2)
    except typer.Exit as err:
        sys.exit(err.exit_code)
    except typer.Abort:
        sys.exit(1)
    except Exception as err:
        # Usage errors (unknown option, missing argument) are click's ClickException,
        # which newer typer releases vendor: recognised by its interface, not its module.
        if callable(getattr(err, "show", None)) and isinstance(
            getattr(err, "exit_code", None), int
        ):
            err.show()
            sys.exit(err.exit_code)
        raise


if __name__ == "__main__":  # pragma: no cover
    main()
