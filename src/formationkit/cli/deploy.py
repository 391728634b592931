"""``formationkit deploy``: a scenario as one world process and one OS process per agent."""

from __future__ import annotations

from pathlib import Path

import typer

from formationkit.cli.app import PLUGIN_HELP, app, load_plugins
from formationkit.errors import FormationError

__all__ = ["deploy"]


def _burst(text: str | None) -> tuple[float, float] | None:
    if text is None:
        return None
    try:
        enter, leave = (float(v) for v in text.split(","))
    except ValueError:
        raise FormationError(
            f"must be ENTER,LEAVE (two probabilities), got {text!r}", field="--burst"
        ) from None
    return enter, leave


@app.command()
def deploy(
    scenario: str = typer.Argument(..., help="Built-in scenario name or TOML file."),
    out: str = typer.Option(..., "--out", help="Output folder for result.nc (written whole)."),
    mode: str = typer.Option(
        "lockstep", "--mode", help="lockstep (the world waits for every command) or realtime."
    ),
    period: float | None = typer.Option(
        None, "--period", help="Control period in s (default: deployment.period, else dt)."
    ),
    duration: float | None = typer.Option(
        None, "--duration", help="Run time in s (default: simulation.duration)."
    ),
    delay: float = typer.Option(0.0, "--delay", help="Delay of every message, s (whole periods)."),
    jitter: float = typer.Option(
        0.0, "--jitter", help="Largest random extra delay of a message, s (whole periods)."
    ),
    loss: float = typer.Option(0.0, "--loss", help="Probability a message is lost."),
    burst: str | None = typer.Option(
        None, "--burst", help="Bursty loss ENTER,LEAVE: a Gilbert-Elliott chain per link."
    ),
    seed: int = typer.Option(0, "--seed", help="Seed of the faults."),
    port: int | None = typer.Option(
        None, "--port", help="Port the world listens on at 127.0.0.1 (default: a free one)."
    ),
    endpoint: str | None = typer.Option(
        None,
        "--endpoint",
        help="The world's zenoh endpoint, tcp/HOST:PORT (default: tcp/127.0.0.1:--port).",
    ),
    allow_remote: bool = typer.Option(
        False, "--allow-remote", help="Let --endpoint be off the loopback interface, on purpose."
    ),
    mcap: str | None = typer.Option(None, "--mcap", help="Also write the run as FILE.mcap."),
    set_: list[str] = typer.Option([], "--set", help="Override a field: key=value (TOML value)."),
    force: bool = typer.Option(False, "--force", help="Replace OUT (and the --mcap file)."),
    plugin: list[Path] = typer.Option([], "--plugin", help=PLUGIN_HELP),
) -> None:
    """Deploy a scenario: its plant and sensors here, one process per agent over zenoh on
    127.0.0.1 (nothing leaves the loopback interface); write OUT/result.nc."""
    load_plugins(plugin)
    from formationkit.deploy.runtime import MODES
    from formationkit.deploy.session import deploy_scenario, faults_from

    if mode not in MODES:
        raise FormationError(f"must be one of {', '.join(MODES)}, got {mode!r}", field="--mode")
    if not 0.0 <= loss <= 1.0:
        raise FormationError(f"must be a probability in [0, 1], got {loss:g}", field="--loss")

    chain = _burst(burst)

    def faults(used_period: float):
        return faults_from(
            period=used_period, delay=delay, jitter=jitter, loss=loss, burst=chain, seed=seed
        )

    done = deploy_scenario(
        scenario,
        out,
        overrides=set_,
        mode=mode,
        period=period,
        duration=duration,
        faults=faults,
        port=port,
        endpoint=endpoint,
        allow_remote=allow_remote,
        mcap=mcap,
        force=force,
        plugins=tuple(str(p) for p in plugin),
    )
    run = done.run
    used_period = float(done.dataset.attrs["deployment_period"])
    failures = "; ".join(f"agent {f.agent} at {f.t:g} s ({f.reason})" for f in run.failures)
    typer.echo(
        f"{run.mode}: {len(run.times)} steps of {used_period:g} s, {run.commands.shape[1]} agent "
        f"processes; latency p50 {1e3 * run.latency_percentile(50):.2f} ms, p99 "
        f"{1e3 * run.latency_percentile(99):.2f} ms; {run.missed_deadlines} missed deadlines; "
        f"{int(run.lost.sum())} messages lost; failed: {failures or 'none'}"
    )
    for path in done.files:
        typer.echo(str(path))
