"""The reproduction report: ``results/index.html`` (Jinja2) and ``results/report.md``."""

from formationkit.report.environment import read_manifest, write_manifest
from formationkit.report.html import markdown_report, report_context, write_report
from formationkit.report.sections import (
    Section,
    read_sections,
    scenario_section,
    thesis_order,
    write_section,
)

__all__ = [
    "Section",
    "markdown_report",
    "read_manifest",
    "read_sections",
    "report_context",
    "scenario_section",
    "thesis_order",
    "write_manifest",
    "write_report",
    "write_section",
]
