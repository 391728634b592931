"""The commands that write: ``run``, ``sweep``, ``reproduce``, ``report``, ``animate``."""

from __future__ import annotations

from pathlib import Path

import typer

from formationkit.cli.app import PLUGIN_HELP, app, load_plugins
from formationkit.errors import ScenarioError


@app.command()
def run(
    scenario: str = typer.Argument(..., help="Built-in scenario name or TOML file."),
    out: str = typer.Option(..., "--out", help="Output folder for result.nc and the figures."),
    set_: list[str] = typer.Option([], "--set", help="Override a field: key=value (TOML value)."),
    force: bool = typer.Option(
        False, "--force", help="Replace OUT if it holds an earlier run (its files all go)."
    ),
    plugin: list[Path] = typer.Option([], "--plugin", help=PLUGIN_HELP),
) -> None:
    """Run a scenario; write OUT/result.nc and its figures as PNG (OUT is written whole)."""
    load_plugins(plugin)
    from formationkit.runner import run_scenario

    result = run_scenario(scenario, out, set_, force=force)
    for path in result.files:
        typer.echo(str(path))


@app.command()
def sweep(
    file: Path = typer.Argument(..., help="Sweep file (TOML): a base scenario and what to vary."),
    out: str = typer.Option(..., "--out", help="Folder for sweep.zarr and summary.csv."),
    workers: int = typer.Option(
        -1, "--workers", help="Local worker processes (default: one per core; 0: in this process)."
    ),
    scheduler: str | None = typer.Option(
        None, "--scheduler", help="Address of a Dask distributed scheduler to run the chunks on."
    ),
    plugin: list[Path] = typer.Option([], "--plugin", help=PLUGIN_HELP),
) -> None:
    """Run (or resume) a sweep: OUT/sweep.zarr with one row per run, and OUT/summary.csv."""
    load_plugins(plugin)
    import os

    from rich.console import Console

    from formationkit.outputs import check_output_place
    from formationkit.sweep import run_sweep, summary_table

    if workers < -1:
        raise ScenarioError(f"must be >= 0, got {workers}", field="--workers")
    check_output_place(out)
    outcome = run_sweep(
        file,
        out,
        workers=(os.cpu_count() or 1) if workers == -1 else workers,
        scheduler=scheduler,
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
    out: str = typer.Option("results", "--out", help="Folder for every experiment."),
    only: list[str] = typer.Option(
        [], "--only", help="Run only this built-in scenario (repeatable; no experiments then)."
    ),
    no_animations: bool = typer.Option(
        False, "--no-animations", help="Draw no animation (each takes about a second)."
    ),
    animate_only: list[str] = typer.Option(
        [], "--animate", help="Animate only this scenario (repeatable)."
    ),
    workers: int = typer.Option(
        -1, "--workers", help="Worker processes (default: one per core; 0: in this process)."
    ),
    plugin: list[Path] = typer.Option([], "--plugin", help=PLUGIN_HELP),
) -> None:
    """Run every built-in thesis scenario and experiment; write results, index.html, report.md."""
    if workers < -1:
        raise ScenarioError(f"must be >= 0, got {workers}", field="--workers")
    load_plugins(plugin)
    from formationkit.outputs import check_output_place
    from formationkit.reproduce import reproduce_all
    from formationkit.scenarios import builtin_names

    for option, names in (("--only", only), ("--animate", animate_only)):
        unknown = [name for name in names if name not in builtin_names()]
        if unknown:
            raise ScenarioError(
                f"not a built-in scenario: {unknown[0]!r} (formationkit list names them)",
                field=option,
            )
    if no_animations and animate_only:
        raise ScenarioError("give --no-animations or --animate, not both", field="--animate")
    animation = list(animate_only) if animate_only else not no_animations
    out = check_output_place(out)
    page = reproduce_all(
        out,
        list(only) or None,
        animation=animation,
        progress=True,
        workers=None if workers == -1 else workers,
    )
    typer.echo(str(page))


@app.command()
def report(
    results: str = typer.Argument(..., help="A results folder (of reproduce, or of runs)."),
    plugin: list[Path] = typer.Option([], "--plugin", help=PLUGIN_HELP),
) -> None:
    """Write RESULTS/index.html and RESULTS/report.md from the results already in the folder."""
    load_plugins(plugin)
    from formationkit.outputs import check_output_place
    from formationkit.report import write_report

    if not Path(results).is_dir():
        raise ScenarioError(f"{results!r} is not a results folder", field="RESULTS")
    results = check_output_place(results, "RESULTS")

    typer.echo(str(write_report(results)))


@app.command()
def animate(
    result: Path = typer.Argument(..., help="A result file (result.nc) written by `run`."),
    out: str = typer.Option(..., "--out", help="Animation file: FILE.gif or FILE.mp4."),
    frames: int = typer.Option(120, "--frames", help="Frames, spread evenly over the record."),
    fps: float = typer.Option(15.0, "--fps", help="Frames per second of playback."),
    trail: float | None = typer.Option(
        None, "--trail", help="Seconds of path behind each agent (default: a quarter of the run)."
    ),
    plugin: list[Path] = typer.Option([], "--plugin", help=PLUGIN_HELP),
) -> None:
    """Animate a result: the agents, their trails, the formation graph, leader and targets."""
    load_plugins(plugin)
    from formationkit.outputs import check_output_file
    from formationkit.plotting.animate import animate as write_animation
    from formationkit.sim.trajectory import load_dataset

    out = check_output_file(out)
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
