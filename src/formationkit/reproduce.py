"""Regenerate every built-in thesis experiment; report each claim beside its measure.

``formationkit reproduce --out DIR`` runs every built-in scenario into
``DIR/NAME/`` (``result.nc``, ``scenario.toml``, its figures, an animation and
``section.json``), then the :data:`EXPERIMENTS`, and writes ``DIR/manifest.json``,
``DIR/report.md`` and the page ``DIR/index.html``.
"""

from __future__ import annotations

import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

from formationkit.analysis import check_claims
from formationkit.analysis.experiments_ch5 import drift, false_minima
from formationkit.analysis.experiments_ch6 import capture_times
from formationkit.analysis.experiments_deploy import failure, faults, loss, margins
from formationkit.analysis.experiments_quad import regulation_gains
from formationkit.analysis.experiments_quad_adaptive import adaptive_mass
from formationkit.atomic import write_text
from formationkit.report import Section, thesis_order, write_manifest, write_report, write_section
from formationkit.report.sections import ANIMATION_STEM, scenario_section, section_key
from formationkit.runner import run_scenario
from formationkit.scenarios import builtin_names


@dataclass(frozen=True)
class Experiment:
    """An experiment beyond one scenario: its folder, what it reproduces, and its function.

    ``run(out)`` writes under ``out/name/`` and returns its claims.
    """

    name: str
    run: Callable
    description: str
    thesis_figures: list[str] = field(default_factory=list)
    equations: list[str] = field(default_factory=list)
    choices: list[str] = field(default_factory=list)
    order: tuple = ()
    plants: tuple[str, ...] = ()
    """The registered plants it flies besides the integrators (it is skipped where one is
    :meth:`~formationkit.dynamics.Plant.unavailable`)."""


EXPERIMENTS = (
    Experiment(
        "ch5-false-minima",
        false_minima,
        "Section 5.2: where the convex law (5.6) and the gradient law of (5.9) end, from a "
        "40 x 40 grid of starts, for Case 1's target (inside the stations' triangle) and "
        "Case 2's (outside)",
        equations=["(5.6)", "(5.9)"],
        choices=[
            "Starts on a 40 x 40 grid over [-20, 30]^2; (5.9) runs with equal weights and with "
            "the unequal weights (0.1, 10, 2), under which the outside target has a false minimum.",
            "A critical point is classified by scipy's minimiser and a finite-difference Hessian.",
        ],
        order=(5, (5, 2)),
    ),
    Experiment(
        "ch5-drift",
        drift,
        "Remark 5.1.1, beyond the thesis: Case 1 with stations drifting at constant speed, the "
        "rms error of norm(p_A - p_A*) over the second half of the run against the speed",
        equations=["(5.1)"],
        choices=["The sweep scenarios/sweeps/ch5-drift.toml: speeds 0 to 0.2 m/s, one direction."],
        order=(5, (99,)),
    ),
    Experiment(
        "ch6-capture",
        capture_times,
        "Proposition 6.2.1: the phase portrait of (6.12) (Fig. 6.3) for the gains of (6.22), and "
        "the capture time of fig6.4 over 72 initial headings (filtered and true range rate) and "
        "over the filter pole alpha",
        thesis_figures=["6.3"],
        equations=["(6.12)", "(6.15)-(6.16)"],
        choices=["The thesis gives no initial heading: 72 headings 5 degrees apart are swept."],
        order=(6, (6, 3)),
    ),
    Experiment(
        "ch3-margins",
        margins,
        "Beyond the thesis: the delay margin and the largest sampling period of the regulation "
        "law (3.24) on fig3.6, measured on [deployment] runs beside the exact margins of (3.27), "
        "and those of the virtual-leader (3.2), CFSFC (3.5) and hierarchical (3.6)-(3.7) laws",
        equations=["(3.24)", "(3.27)", "(3.2)", "(3.5)", "(3.6)-(3.7)"],
        choices=[
            "Each margin starts from the one-step bracket a full bisection found and checks both "
            "ends (2 runs); an end that fails widens the bracket and the search bisects.",
            "Stable: the gap of two runs from two starts decays (linear loops), the distance "
            "error decays from 0.01 m off the shape (CFSFC), the formation comes to rest "
            "(hierarchical, whose dead zone stops it in finite time).",
            "Steps of 1 ms (fig3.6), 15 ms (virtual leader), 2 and 5 ms (CFSFC), 2 ms "
            "(hierarchical): 0.6-2 % of each margin; a delay runs with the law sampled every step.",
        ],
        order=(3, (99,)),
    ),
    Experiment(
        "ch3-loss",
        loss,
        "Beyond the thesis: the rms distance error of the regulation, virtual-leader, CFSFC and "
        "hierarchical laws against independent message loss and against the mean burst length "
        "of Gilbert-Elliott loss at a stationary loss of 0.3",
        equations=["(3.24)", "(3.2)", "(3.5)", "(3.6)-(3.7)"],
        choices=[
            "Every law sampled every 10 ms (dt 10 ms); a lost message is held. The sweeps "
            "scenarios/sweeps/ch3-loss-*.toml (4 seeds) and ch3-burst-*.toml (3 seeds).",
        ],
        order=(3, (99,)),
    ),
    Experiment(
        "ch3-failure",
        failure,
        "Beyond the thesis: agent 3 of fig3.6 failing at t = 10 s (stop, freeze, vanish): what "
        "its followers 4 and 5 and the rest of the formation do under (3.24)",
        equations=["(3.24)", "(3.17)"],
        choices=["(3.24) sampled every 10 ms, 30 s; Remark 3.5.1's switch to A_{i-2} is not run."],
        order=(3, (99,)),
    ),
    Experiment(
        "ch5-ch6-faults",
        faults,
        "Beyond the thesis: station keeping (fig5.4) and range-only target capture (fig6.4) "
        "against range dropouts and outliers",
        equations=["(5.33)-(5.35)", "(6.15)-(6.16)"],
        choices=[
            "fig5.4 for 30 s at a 2-ms period (rms error over 15-30 s, 2 seeds); fig6.4 for 60 s "
            "at 10 ms (capture time, 3 seeds). The sweeps scenarios/sweeps/ch5-faults-*.toml and "
            "ch6-faults-*.toml.",
        ],
        order=(5, (99,)),
    ),
    Experiment(
        "ch3-quadrotor-gains",
        regulation_gains,
        "Beyond the thesis: fig3.6's regulation law (3.24) on single integrators and on "
        "Crazyflie quadrotors (crazyflow's physics and firmware) over a common scale of the "
        "thesis's gains, and the Crazyflies' gains tuned by gradient through the physics",
        equations=["(3.24)-(3.26)"],
        choices=[
            "Gains s k for 12 scales s from 0.05 to 1 (k the thesis's), one vmapped batch a "
            "plant; 50 s, rms distance error after 10 s; a Crazyflie below 0.2 m has crashed.",
            "Tuning: J = integral of ||zeta||^2 over 10 s, effort E = integral of ||u||^2 at "
            "most the grid's best's, 5 steps of formationkit.analysis.tuning from the grid's "
            "best (least J among the scales that fly).",
        ],
        order=(3, (99,)),
        plants=("crazyflie",),
    ),
    Experiment(
        "ch4-crazyflie-mass",
        adaptive_mass,
        "Beyond the thesis: chapter 4's adaptive virtual-leader law on Crazyflies "
        "(ch4-crazyflies) with no payload, 20 % and 40 % of the identified mass, against the "
        "same law with its estimates held at the firmware's model and at the unloaded drone's "
        "estimates, and with the thesis's c",
        equations=["(4.6)", "(4.9)-(4.11)", "(4.15)", "(4.22)"],
        choices=[
            "True mass 1, 1.2 and 1.4 x crazyflow's identified 0.0434 kg (the firmware keeps "
            "its own), one vmapped batch a law; 40 s, errors after 20 s.",
            "Held estimates: P(0) = 1e-12 I and no resetting, so (4.9) moves them by < 1e-9.",
        ],
        order=(4, (99,)),
        plants=("crazyflie",),
    ),
)
"""Experiments beyond the built-in scenarios, run after them."""


def _animate(ds, folder: Path) -> float:
    """Write ``folder/animation.gif`` (and ``.mp4`` when imageio-ffmpeg is installed)."""
    from formationkit.plotting.animate import animate_many, animation_formats

    start = time.perf_counter()
    animate_many(ds, [folder / f"{ANIMATION_STEM}.{kind}" for kind in animation_formats()])
    return time.perf_counter() - start


def reproduce_scenario(
    name: str, out: str | Path, overrides: list[str] | None = None, animation: bool = True
) -> Section:
    """Run one built-in scenario into ``out/name/`` with its figures, animation and section.

    The folder is replaced whole (an earlier run's files never stay beside the new ones).
    The section's time is the run's and its claims'; the animation's is not counted.
    """
    start = time.perf_counter()
    sections: list[Section] = []

    def finish(result, folder: Path) -> None:
        claims = check_claims(name, result.dataset, result.scenario.outputs.transient)
        seconds = time.perf_counter() - start
        write_text(folder / "scenario.toml", result.dataset.attrs["scenario"])
        section = scenario_section(result.scenario, claims, seconds)
        if animation:
            section.animation_seconds = _animate(result.dataset, folder)
        write_section(folder, section)
        sections.append(section)

    run_scenario(name, Path(out) / name, overrides, force=True, finish=finish)
    return sections[0]


def reproduce_experiment(experiment: Experiment, out: str | Path) -> Section:
    """Run one :class:`Experiment` and write its ``section.json``."""
    start = time.perf_counter()
    claims = experiment.run(Path(out))
    section = Section(
        name=experiment.name,
        kind="experiment",
        description=experiment.description,
        thesis_figures=list(experiment.thesis_figures),
        equations=list(experiment.equations),
        choices=list(experiment.choices),
        seconds=time.perf_counter() - start,
        claims=claims,
        order=experiment.order or thesis_order(experiment.name, experiment.thesis_figures),
    )
    write_section(Path(out) / experiment.name, section)
    return section


def reproduce_all(
    out: str | Path,
    names: list[str] | None = None,
    *,
    overrides: dict[str, list[str]] | None = None,
    animation: bool | list[str] = True,
    progress: bool = False,
) -> Path:
    """Run the built-in scenarios (all, or ``names``) into ``out``; write the report; its page.

    With ``names`` left out, the :data:`EXPERIMENTS` run too. ``overrides`` maps a
    scenario's name to its ``--set`` overrides. ``animation`` is True (every scenario's),
    False (none) or the names of the scenarios to animate. With ``progress``, a rich
    progress bar on stderr shows the scenario running and the claims so far.
    """
    out = Path(out)
    start = time.perf_counter()

    def animate(name: str) -> bool:
        return animation if isinstance(animation, bool) else name in animation

    chosen = names or thesis_ordered(builtin_names())
    skipped = {n: why for n in chosen if (why := unavailable(scenario_plants(n)))}
    jobs = [
        (n, lambda n=n: reproduce_scenario(n, out, (overrides or {}).get(n), animate(n)))
        for n in chosen
        if n not in skipped
    ]
    if names is None:
        for e in EXPERIMENTS:
            if why := unavailable(e.plants):
                skipped[e.name] = why
            else:
                jobs.append((e.name, lambda e=e: reproduce_experiment(e, out)))
    if progress:
        for name, why in skipped.items():
            print(f"  {name:<22} skipped: {why}", file=sys.stderr)
    sections = _run_jobs(jobs, progress)
    write_manifest(out, time.perf_counter() - start)
    page = write_report(out)
    if progress:
        _print_summary(sections, page)
    return page


def scenario_plants(name: str) -> tuple[str, ...]:
    """The plant built-in scenario ``name`` flies (its ``[plant] model``)."""
    from formationkit.scenarios import load_scenario, resolve

    sc = load_scenario(resolve(name)[1], name)
    return () if sc.plant is None else (sc.plant.model,)


def unavailable(plants) -> str | None:
    """Why one of the registered ``plants`` cannot be built here, or None."""
    from formationkit.registry import PLANTS

    for plant in plants:
        if why := PLANTS.get(plant).unavailable():
            return f"plant {plant!r}: {why}"
    return None


def thesis_ordered(names: list[str]) -> list[str]:
    """Built-in scenario ``names`` in the thesis's order (that of the report's sections)."""
    from formationkit.scenarios import load_scenario, resolve

    def key(name: str) -> tuple:
        figures = load_scenario(resolve(name)[1], name).thesis_figures
        return section_key(Section(name, "scenario", order=thesis_order(name, figures)))

    return sorted(names, key=key)


def _run_jobs(jobs: list, progress: bool) -> list[Section]:
    if not progress:
        return [job() for _, job in jobs]
    from rich.console import Console
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

    sections: list[Section] = []
    columns = (
        TextColumn("[bold]{task.description}"),
        BarColumn(),
        MofNCompleteColumn(),
        TimeElapsedColumn(),
        TextColumn("{task.fields[claims]}"),
    )
    with Progress(*columns, console=Console(stderr=True)) as bar:
        task = bar.add_task("reproduce", total=len(jobs), claims="")
        for name, job in jobs:
            bar.update(task, description=f"{name:<22}")
            sections.append(job())
            n = sum(len(s.claims) for s in sections)
            fail = sum(not c.holds for s in sections for c in s.claims)
            last = sections[-1]
            drawn = last.animation_seconds
            bar.console.print(
                f"  {name:<22} {last.seconds:6.1f} s"
                + (f" (+ {drawn:4.1f} s animation)" if drawn is not None else " " * 21)
                + f"  {sum(c.holds for c in last.claims)}/{len(last.claims)} claims hold",
                highlight=False,
            )
            bar.update(task, advance=1, claims=f"{n} claims, {fail} do not hold")
    return sections


def _print_summary(sections: list[Section], page: Path) -> None:
    from rich.console import Console
    from rich.table import Table

    table = Table("chapter", "sections", "claims", "hold", "do not hold", title="claims checked")
    chapters = sorted({s.order[0] for s in sections})
    for chapter in [*chapters, "all"]:
        part = [s for s in sections if chapter == "all" or s.order[0] == chapter]
        claims = [c for s in part for c in s.claims]
        hold = sum(c.holds for c in claims)
        style = "bold" if chapter == "all" else None
        table.add_row(
            str(chapter),
            str(len(part)),
            str(len(claims)),
            f"[green]{hold}",
            f"[red]{len(claims) - hold}",
            style=style,
        )
    console = Console(stderr=True)
    console.print(table)
    console.print(f"report: {page}")
