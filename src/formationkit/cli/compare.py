"""``formationkit compare``: every formation law on one formation and leader motion."""

from __future__ import annotations

from pathlib import Path

import typer

from formationkit.cli.app import PLUGIN_HELP, app, load_plugins
from formationkit.errors import FormationError, ScenarioError


@app.command()
def compare(
    out: str = typer.Option(..., "--out", help="Folder for compare.md, compare.csv, compare.png."),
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
    force: bool = typer.Option(False, "--force", help="Replace OUT if it holds a comparison."),
    plugin: list[Path] = typer.Option([], "--plugin", help=PLUGIN_HELP),
) -> None:
    """Run every formation law with comparison parameters on one formation and leader motion."""
    load_plugins(plugin)
    _check_options(duration=duration, dt=dt, transient=transient, tolerance=tolerance)
    if agents and not 3 <= agents <= MAX_AGENTS:
        raise ScenarioError(f"must be 3..{MAX_AGENTS}, got {agents}", field="--agents")
    from formationkit.outputs import output_folder

    with output_folder(out, force=force) as folder:
        _compare(folder, formation, agents, seed, duration, dt, velocity, transient, tolerance, law)


MAX_AGENTS = 10_000
"""Most agents of ``--agents``: every law runs on the random MPF, RK4, for the whole duration."""


def _check_options(**options: float) -> None:
    """Refuse, naming the option, a step, duration, transient or tolerance that cannot be."""
    for name in ("duration", "dt", "tolerance"):
        value = options[name]
        if not value > 0 or value == float("inf"):
            raise ScenarioError(f"must be a finite number > 0, got {value}", field=f"--{name}")
    if not 0 <= options["transient"] < options["duration"]:
        raise ScenarioError(
            f"must be >= 0 and shorter than --duration {options['duration']:g}, got "
            f"{options['transient']:g} (the errors are taken after it)",
            field="--transient",
        )
    if options["dt"] >= options["duration"]:
        raise ScenarioError(
            f"must be shorter than --duration {options['duration']:g}, got {options['dt']:g}",
            field="--dt",
        )


def _compare(out, formation, agents, seed, duration, dt, velocity, transient, tolerance, law):
    """The comparison written into the (staging) folder ``out``."""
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
