"""Regenerate every built-in thesis experiment; report each claim beside its measure."""

from __future__ import annotations

from pathlib import Path

from formationkit.analysis import check_claims
from formationkit.analysis.experiments_ch5 import drift, false_minima
from formationkit.analysis.experiments_ch6 import capture_times
from formationkit.atomic import write_text
from formationkit.runner import run_scenario
from formationkit.scenarios import builtin_names

EXPERIMENTS = (false_minima, drift, capture_times)
"""Experiments beyond the built-in scenarios, run after them (each writes under ``out``)."""


def reproduce_all(out: str | Path, names: list[str] | None = None) -> Path:
    """Run the built-in scenarios into ``out/NAME/``, write ``out/report.md``, return its path.

    With ``names`` left out, the :data:`EXPERIMENTS` run too.
    """
    out = Path(out)
    lines = ["# formationkit: thesis experiments reproduced", ""]
    lines += ["| scenario | where | thesis claim | measured | holds |", "|---|---|---|---|---|"]
    claims = []
    for name in names or builtin_names():
        result = run_scenario(name, out / name)
        claims += check_claims(name, result.dataset, result.scenario.outputs.transient)
    if names is None:
        for experiment in EXPERIMENTS:
            claims += experiment(out)
    for c in claims:
        cells = [c.scenario, c.where, c.claim, c.measured, "yes" if c.holds else "NO"]
        lines.append("| " + " | ".join(_cell(x) for x in cells) + " |")
    lines.append("")
    return write_text(out / "report.md", "\n".join(lines))


def _cell(text: str) -> str:
    """A Markdown table cell: a '|' inside the text would end the cell."""
    return str(text).replace("|", "\\|")
