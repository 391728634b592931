"""Run a scenario end to end: resolve, validate, build, simulate, save the result and its figures.

Nothing is written until the run has succeeded: a malformed scenario or a run
that blows up leaves the output folder as it was.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from formationkit.scenarios import load_scenario, resolve
from formationkit.scenarios.build import build
from formationkit.sim import estimating_agents, save_dataset, simulate
from formationkit.sim.variables import annotate, plant_units


@dataclass
class RunResult:
    """A finished run: its scenario, dataset and the files written."""

    scenario: object
    dataset: object
    files: list[Path] = field(default_factory=list)


def with_true_parameters(ds, plant):
    """``ds`` with ``theta_star`` = [alpha_i(t), beta_i] of the Brunovsky ``plant`` (4.22).

    Also ``parameter_error`` = max over entries of abs(theta_hat - theta_star) per
    agent and time: the quantity Lemma 4.3.1 (iv) sends to zero under persistent
    excitation. The truth comes from the plant, never from the law.
    """
    import jax

    times = ds["time"].values
    alpha = np.asarray(jax.vmap(plant.alpha)(jax.numpy.asarray(times)))  # (T, N, m)
    beta = np.broadcast_to(np.asarray(plant.beta), (times.size, *np.shape(plant.beta)))
    theta_star = np.concatenate([alpha[..., None], beta], axis=-1)
    dims = ds["theta_hat"].dims
    ds = ds.assign(theta_star=(dims, theta_star))
    error = np.abs(ds["theta_hat"].values - theta_star).max(axis=(-2, -1))
    return ds.assign(parameter_error=(dims[:2], error))


def with_derived(ds, loop):
    """``ds`` with what a run adds after the simulation, all with units (:func:`annotate`).

    The smallest ``|det beta_hat|`` (attribute), ``theta_star`` and ``parameter_error``
    (:func:`with_true_parameters`) and the stations' truth
    (:func:`formationkit.analysis.stations.with_station_truth`), where the loop has them.
    """
    if "det_beta_hat" in ds:  # Remark 4.3.2: the projection keeps beta_hat nonsingular
        det = estimating_agents(ds)["det_beta_hat"]
        ds.attrs["min_abs_det_beta_hat"] = float(abs(det).min())
    if "theta_hat" in ds and hasattr(loop.plant, "alpha"):
        ds = with_true_parameters(ds, loop.plant)
    if getattr(loop.sensor, "stations", None) is not None:
        from formationkit.analysis.stations import with_station_truth

        ds = with_station_truth(ds, loop)
    return annotate(ds, plant_units(loop.plant))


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

        for name in scenario.outputs.figures:
            fig = FIGURES[name](ds)
            result.files.append(save_figure(fig, out / f"{name}.png"))
    return result
