"""The sections of a results folder: one per built-in scenario or experiment, in the thesis's order.

``formationkit reproduce`` writes ``NAME/section.json`` beside each scenario's
``result.nc`` and each experiment's figures: what the section reproduces, its
parameters, the seconds it took and its checked claims. A folder holding only a
``result.nc`` (written by ``formationkit run``) still makes a section: its
scenario comes from the result's attributes and its claims are checked afresh.
"""

from __future__ import annotations

import dataclasses
import json
import re
from dataclasses import dataclass, field
from pathlib import Path

from formationkit.analysis.claims_base import Claim
from formationkit.atomic import write_text
from formationkit.errors import ScenarioError
from formationkit.scenarios import natural_key

SECTION_FILE = "section.json"
ANIMATION_STEM = "animation"


@dataclass
class Section:
    """One reproduced experiment, as the report shows it.

    Attributes
    ----------
    name:
        The folder's name: a built-in scenario (``fig6.4``) or an experiment
        (``ch5-false-minima``).
    kind:
        ``"scenario"`` or ``"experiment"``.
    description, thesis_figures, equations, choices:
        What it reproduces, and what formationkit chose where the thesis is silent.
    parameters:
        Group name -> {parameter -> value as text} (the law's gains, the integrator).
    seconds:
        Wall-clock seconds of the run and its claims (``None`` if unknown).
    animation_seconds:
        Wall-clock seconds of writing its animations (``None`` if none were written).
    claims:
        The checked claims (:class:`~formationkit.analysis.claims_base.Claim`).
    order:
        Sort key in the thesis's order: (chapter, first figure's numbers).
    note:
        Why the claims could not be checked, if they could not.
    """

    name: str
    kind: str
    description: str = ""
    thesis_figures: list[str] = field(default_factory=list)
    equations: list[str] = field(default_factory=list)
    choices: list[str] = field(default_factory=list)
    parameters: dict[str, dict[str, str]] = field(default_factory=dict)
    seconds: float | None = None
    animation_seconds: float | None = None
    claims: list[Claim] = field(default_factory=list)
    order: tuple = ()
    note: str = ""

    def to_json(self) -> str:
        """The section as JSON (claims as objects)."""
        data = dataclasses.asdict(self)
        data["order"] = list(self.order)
        return json.dumps(data, indent=1)

    @classmethod
    def from_json(cls, text: str, source: str) -> Section:
        """Read :meth:`to_json`'s text back; ``ScenarioError`` naming ``source`` if malformed."""
        try:
            data = json.loads(text)
            if not isinstance(data, dict):
                raise TypeError(f"expected an object, got {type(data).__name__}")
            data["claims"] = [Claim(**c) for c in data.get("claims", [])]
            data["order"] = tuple(tuple(o) if isinstance(o, list) else o for o in data["order"])
            return cls(**data)
        except (ValueError, TypeError, KeyError) as err:
            raise ScenarioError(f"not a formationkit section file ({err})", source=source) from None


def thesis_order(name: str, thesis_figures: list[str]) -> tuple:
    """Sort key: the chapter named in ``name``, then the first thesis figure, then the name.

    Scenarios beyond the thesis's figures come after the chapter's figures.
    """
    match = re.match(r"(?:fig|ch)(\d+)", name)
    chapter = int(match.group(1)) if match else 99
    figures = sorted(tuple(int(p) for p in f.split(".") if p.isdigit()) for f in thesis_figures)
    return (chapter, figures[0] if figures else (99,))


def write_section(folder: str | Path, section: Section) -> Path:
    """Write ``folder/section.json`` atomically."""
    return write_text(Path(folder) / SECTION_FILE, section.to_json())


def scenario_section(scenario, claims: list[Claim], seconds: float | None) -> Section:
    """The section of a validated built-in scenario: its metadata, gains and integrator."""
    from formationkit.registry import SOLVERS

    sim = scenario.simulation
    solver = SOLVERS.get(sim.method).from_simulation(sim)
    integrator = {"method": solver.name, "duration [s]": f"{sim.duration:g}"}
    for setting in dataclasses.fields(solver):  # the solver's own settings (rtol, ...)
        value = getattr(solver, setting.name)
        plain = isinstance(value, int | float | str | list | tuple)
        integrator[setting.name] = _text(value) if plain else type(value).__name__.lower()
    integrator["dt [s]" if solver.batches else "first step [s]"] = f"{sim.dt:g}"
    if sim.save_dt is not None:
        integrator["save_dt [s]"] = f"{sim.save_dt:g}"
    integrator["seed"] = str(scenario.seed)
    law = {k: _text(v) for k, v in scenario.law.params().items()}
    return Section(
        name=scenario.name,
        kind="scenario",
        description=scenario.description,
        thesis_figures=list(scenario.thesis_figures),
        equations=list(getattr(scenario, "equations", [])),
        choices=list(getattr(scenario, "choices", [])),
        parameters={f"law {scenario.law.name}": law, "integrator": integrator},
        seconds=seconds,
        claims=list(claims),
        order=thesis_order(scenario.name, scenario.thesis_figures),
    )


def _text(value) -> str:
    """A parameter as short text: numbers with 6 significant digits, lists compactly."""
    if isinstance(value, float):
        return f"{value:.6g}"
    if isinstance(value, list | tuple):
        return "[" + ", ".join(_text(v) for v in value) + "]"
    return str(value)


def section_from_result(folder: Path) -> Section:
    """A section for a folder holding only ``result.nc``: claims checked afresh, time unknown.

    ``ScenarioError`` naming the file if it is not a formationkit result.
    """
    from formationkit.show import claim_rows, load_result, scenario_of

    path = folder / "result.nc"
    ds = load_result(path)
    scenario, why = scenario_of(ds)
    if scenario is None:
        raise ScenarioError(f"has no valid scenario text ({why or 'none'})", source=str(path))
    claims, note = claim_rows(ds)
    section = scenario_section(scenario, claims, None)
    section.name, section.note = folder.name, note
    return section


def read_sections(results: str | Path) -> list[Section]:
    """Every section under ``results`` (one per sub-folder), in the thesis's order."""
    results = Path(results)
    sections = []
    for folder in sorted(p for p in results.iterdir() if p.is_dir()):
        if (folder / SECTION_FILE).is_file():
            path = folder / SECTION_FILE
            sections.append(Section.from_json(path.read_text(encoding="utf-8"), str(path)))
        elif (folder / "result.nc").is_file():
            sections.append(section_from_result(folder))
    return sorted(sections, key=section_key)


def section_key(section: Section) -> tuple:
    """Thesis order; among sections of one figure, the thesis's own (``fig...``) first."""
    return (section.order, not section.name.startswith("fig"), natural_key(section.name))
