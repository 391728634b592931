"""Run a scenario end to end: resolve, validate, build, simulate, save the result and its figures.

Nothing is written until the run has succeeded: a malformed scenario or a run
that blows up leaves the output folder as it was.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from formationkit.scenarios import load_scenario, resolve
from formationkit.scenarios.build import build
from formationkit.sim import estimating_agents, save_dataset, simulate


@dataclass
class RunResult:
    """A finished run: its scenario, dataset and the files written."""

    scenario: object
    dataset: object
    files: list[Path] = field(default_factory=list)


def with_derived(ds, loop):
    """``ds`` with what a run adds after the simulation, each with its units.

    The smallest ``|det beta_hat|`` (attribute), what only the plant knows
    (:meth:`formationkit.dynamics.Plant.derived`: chapter 4's ``theta_star`` and
    ``parameter_error``) and the stations' truth
    (:func:`formationkit.analysis.stations.with_station_truth`), where the loop has them.
    """
    if "det_beta_hat" in ds:  # Remark 4.3.2: the projection keeps beta_hat nonsingular
        det = estimating_agents(ds)["det_beta_hat"]
        ds.attrs["min_abs_det_beta_hat"] = float(abs(det).min())
    ds = loop.plant.derived(ds)
    if loop.sensor.stations is not None:
        from formationkit.analysis.stations import with_station_truth

        ds = with_station_truth(ds, loop)
    return ds


def run_scenario(
    name_or_file: str, out_dir: str | Path | None = None, overrides: list[str] | None = None
) -> RunResult:
    """Run a built-in scenario or a TOML file; write ``result.nc`` and figures to ``out_dir``."""
    source, text = resolve(name_or_file)
    overrides = list(overrides or [])
    scenario = load_scenario(text, source, overrides)
    built = build(scenario, source)
    attrs = {"scenario": text, "scenario_name": scenario.name, "overrides": "; ".join(overrides)}
    trajectory = simulate(built.loop, built.state0, **built.run_kwargs, attrs=attrs)
    ds = with_derived(trajectory.to_dataset(), built.loop)
    result = RunResult(scenario, ds)
    if out_dir is not None:
        out = Path(out_dir)
        result.files.append(save_dataset(ds, out / "result.nc"))
        from formationkit.plotting import FIGURES, save_figure

        figures = scenario.outputs.figures
        for name in built.loop.law.figures if figures is None else figures:
            fig = FIGURES[name](ds)
            result.files.append(save_figure(fig, out / f"{name}.png"))
    return result
