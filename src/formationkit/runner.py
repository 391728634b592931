"""Run a scenario end to end: resolve, validate, build, simulate, save the result and its figures.

Nothing is written until the run has succeeded: a malformed scenario, an output place that
cannot take the run, or a run that blows up leaves the output folder as it was, and the
folder appears whole or not at all.
"""

from __future__ import annotations

import re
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
    name_or_file: str,
    out_dir: str | Path | None = None,
    overrides: list[str] | None = None,
    *,
    force: bool = False,
    finish=None,
) -> RunResult:
    """Run a built-in scenario or a TOML file; write ``result.nc`` and figures to ``out_dir``.

    The folder is written whole (:func:`formationkit.outputs.output_folder`): it is checked
    before the run (FormationError on ``--out`` for a place that cannot take it; an
    existing folder holding files is refused unless ``force``), the files go to a staging
    folder, and the staging folder takes ``out_dir``'s place only when every file is
    written. ``finish(result, folder)``, if given, writes more files into the staging
    folder first (the report's section, an animation). ``result.files`` name the files
    at their final place.
    """
    source, text = resolve(name_or_file)
    overrides = list(overrides or [])
    scenario = load_scenario(text, source, overrides)
    built = build(scenario, source)
    if out_dir is None:
        return RunResult(scenario, _simulate(scenario, built, text, overrides))
    from formationkit.outputs import output_folder

    with output_folder(out_dir, force=force) as stage:
        result = RunResult(scenario, _simulate(scenario, built, text, overrides))
        drawn = _draw_figures(scenario, built.loop, result.dataset, source)
        written = [save_dataset(result.dataset, stage / "result.nc")]
        from formationkit.plotting import save_figure

        written += [save_figure(fig, stage / f"{name}.png") for name, fig in drawn]
        if finish is not None:
            finish(result, stage)
    result.files = [Path(out_dir) / path.name for path in written]
    return result


def _simulate(scenario, built, text: str, overrides: list[str]):
    """The run's dataset with what it derives (:func:`with_derived`) and its scenario text."""
    attrs = {"scenario": text, "scenario_name": scenario.name, "overrides": "; ".join(overrides)}
    trajectory = simulate(built.loop, built.state0, **built.run_kwargs, attrs=attrs)
    return with_derived(trajectory.to_dataset(), built.loop)


def _draw_figures(scenario, loop, ds, source: str) -> list:
    """``(name, figure)`` of the scenario's figures (default: the law's own), all drawn.

    A figure that needs a variable this run does not record is refused with a
    ScenarioError on its ``outputs.figures`` entry (or on ``law.figures``), before any
    file is written.
    """
    from formationkit.errors import ScenarioError
    from formationkit.plotting import FIGURES, load_pyplot

    asked = scenario.outputs.figures
    names = loop.law.figures if asked is None else asked
    drawn = []
    for k, name in enumerate(names):
        try:
            drawn.append((name, FIGURES[name](ds)))
        except KeyError as err:
            for _, fig in drawn:
                load_pyplot().close(fig)
            field = "law.figures" if asked is None else f"outputs.figures[{k}]"
            missing = str(err.args[0]) if err.args else "a variable"
            named = re.search(r"named '([^']+)'", missing)  # xarray's "No variable named 'x'"
            raise ScenarioError(
                f"figure {name!r} needs {named.group(1) if named else missing!r}, which this run "
                "does not record",
                source=source,
                field=field,
            ) from None
    return drawn
