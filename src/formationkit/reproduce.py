"""Regenerate every built-in thesis experiment; report each claim beside its measure.

``formationkit reproduce --out DIR`` runs every built-in scenario into
``DIR/NAME/`` (``result.nc``, ``scenario.toml``, its figures, an animation and
``section.json``) and the :data:`EXPERIMENTS`, and writes ``DIR/manifest.json``,
``DIR/report.md`` and the page ``DIR/index.html``. The sections run on one worker process
per core (:func:`formationkit.workers.worker_pool`), the longest first. Run from the
``formationkit`` command, the workers keep their compiled programs in the persistent
compilation cache (:mod:`formationkit.compilation_cache`), so a second reproduce loads
them instead of compiling.
"""

from __future__ import annotations

import sys
import time
from collections.abc import Iterator
from dataclasses import dataclass
from functools import partial
from pathlib import Path

from formationkit.analysis import check_claims
from formationkit.analysis.experiments import EXPERIMENTS, Experiment
from formationkit.atomic import write_text
from formationkit.errors import FormationError
from formationkit.report import Section, thesis_order, write_manifest, write_report, write_section
from formationkit.report.sections import (
    ANIMATION_STEM,
    SECTION_FILE,
    scenario_section,
    section_key,
)
from formationkit.runner import run_scenario
from formationkit.scenarios import builtin_names
from formationkit.workers import default_workers, worker_pool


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
    workers: int | None = None,
) -> Path:
    """Run the built-in scenarios (all, or ``names``) into ``out``; write the report; its page.

    With ``names`` left out, the :data:`EXPERIMENTS` run too. ``overrides`` maps a
    scenario's name to its ``--set`` overrides. ``animation`` is True (every scenario's),
    False (none) or the names of the scenarios to animate. With ``progress``, a rich
    progress bar on stderr shows the sections as they finish and the claims so far.

    ``workers`` processes (default: one per core, no more than there are sections; 0, or a
    single section: this process) run the sections, the longest first
    (:func:`longest_first`). Each section is computed alone in its process, so the results
    are those of a run in this process.
    """
    out = Path(out)
    start = time.perf_counter()

    def animate(name: str) -> bool:
        return animation if isinstance(animation, bool) else name in animation

    chosen = names or thesis_ordered(builtin_names())
    skipped = {n: why for n in chosen if (why := unavailable(scenario_plants(n)))}
    jobs = [
        Job(n, overrides=tuple((overrides or {}).get(n) or ()), animation=animate(n))
        for n in chosen
        if n not in skipped
    ]
    if names is None:
        for e in EXPERIMENTS:
            if why := unavailable(e.plants):
                skipped[e.name] = why
            else:
                jobs.insert(sum(j.experiment is not None for j in jobs), Job(e.name, e))
    if progress:
        for name, why in skipped.items():
            print(f"  {name:<22} skipped: {why}", file=sys.stderr)
    jobs = longest_first(jobs, out)
    if workers is None:
        workers = default_workers(len(jobs))
    if len(jobs) < 2:  # one section: starting a worker for it would only add its start-up
        workers = 0
    sections = _run_jobs(jobs, out, progress, workers)
    write_manifest(out, time.perf_counter() - start)
    page = write_report(out)
    if progress:
        _print_summary(sections, page)
    return page


@dataclass(frozen=True)
class Job:
    """One section of a reproduce: a built-in scenario (``experiment`` None) or an experiment."""

    name: str
    experiment: Experiment | None = None
    overrides: tuple[str, ...] = ()
    animation: bool = True

    def __call__(self, out: Path) -> Section:
        if self.experiment is not None:
            return reproduce_experiment(self.experiment, out)
        return reproduce_scenario(self.name, out, list(self.overrides) or None, self.animation)


def longest_first(jobs: list[Job], out: Path) -> list[Job]:
    """``jobs`` ordered for a pool of workers: the longest first, by the seconds (animation
    included) of an earlier run's ``section.json`` in ``out``; without one, in the order
    given, which puts the experiments (listed longest first) before the scenarios.

    A stable sort: jobs without an earlier time keep their places after the timed ones.
    """

    def earlier(job: Job) -> float:
        path = out / job.name / SECTION_FILE
        try:
            section = Section.from_json(path.read_text(encoding="utf-8"), str(path))
        except (OSError, UnicodeDecodeError, FormationError):
            return -1.0
        return (section.seconds or 0.0) + (section.animation_seconds or 0.0)

    return sorted(jobs, key=lambda job: -earlier(job))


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


def _run(job: Job, out: Path) -> Section:
    return job(out)


def _finished(jobs: list[Job], out: Path, workers: int) -> Iterator[Section]:
    """The sections of ``jobs`` as they finish, on ``workers`` processes (0: this one)."""
    if workers == 0:
        for job in jobs:
            yield job(out)
        return
    with worker_pool(workers) as pool:
        yield from pool.imap_unordered(partial(_run, out=out), jobs)


def _run_jobs(jobs: list[Job], out: Path, progress: bool, workers: int) -> list[Section]:
    if not progress:
        return list(_finished(jobs, out, workers))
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
    where = "this process" if workers == 0 else f"{workers} worker processes"
    with Progress(*columns, console=Console(stderr=True)) as bar:
        task = bar.add_task(f"reproduce on {where}", total=len(jobs), claims="")
        for last in _finished(jobs, out, workers):
            sections.append(last)
            n = sum(len(s.claims) for s in sections)
            fail = sum(not c.holds for s in sections for c in s.claims)
            drawn = last.animation_seconds
            bar.console.print(
                f"  {last.name:<22} {last.seconds:6.1f} s"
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
