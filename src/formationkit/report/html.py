"""``results/index.html`` and ``results/report.md`` from a results folder (Jinja2 templates).

The page is self-contained: local files only, linked relatively, no script and
no network. One section per built-in scenario and experiment in the thesis's
order, each with what it reproduces, its parameters and choices, its figures
and animation, and its claims with verdicts; a summary on top links down to
every claim that does not hold.
"""

from __future__ import annotations

import re
from pathlib import Path
from urllib.parse import quote

from formationkit.atomic import write_text
from formationkit.errors import ScenarioError
from formationkit.report.environment import read_manifest
from formationkit.report.sections import (
    ANIMATION_STEM,
    Section,
    read_sections,
    scenario_section,
    section_key,
)

WIDE_ASPECT = 2.0
"""A figure wider than this (width / height) spans the whole page width."""
MISPRINT_WORDS = ("as printed", "misprint")
"""A failing claim whose text or measure says one of these is a misprint of the thesis."""


def _environment():
    import jinja2

    return jinja2.Environment(
        loader=jinja2.PackageLoader("formationkit.report", "templates"),
        autoescape=jinja2.select_autoescape(["html", "j2"]),
        undefined=jinja2.StrictUndefined,
        trim_blocks=True,
        lstrip_blocks=True,
    )


def _href(path: Path, root: Path) -> str:
    return quote(path.relative_to(root).as_posix())


def _figure_caption(stem: str) -> str:
    """The first paragraph of the figure function's docstring as plain text, without its
    final period: reST literals (double backquotes) and roles (:func: ...) are unwrapped."""
    from formationkit.plotting import FIGURES

    plot = FIGURES.get(stem)
    doc = (plot.__doc__ or "").strip() if plot is not None else ""
    if not doc:
        return stem.replace("_", " ").replace("-", " ")
    first = " ".join(doc.split("\n\n")[0].split())
    first = re.sub(r":[\w:.-]+:`~?([^`]*)`", r"\1", first)  # :func:`x` -> x
    return re.sub(r"`{1,2}([^`]*)`{1,2}", r"\1", first).rstrip(".")


def _files(folder: Path, root: Path) -> tuple[list[dict], dict, list[dict]]:
    """Figures (PNG), the animation (GIF / MP4) and the links to data files of a section."""
    figures = [
        {
            "src": _href(p, root),
            "caption": _figure_caption(p.stem),
            "name": p.name,
            "wide": _aspect(p) > WIDE_ASPECT,
        }
        for p in sorted(folder.glob("*.png"))
    ]
    animation = {}
    for kind in ("gif", "mp4"):
        path = folder / f"{ANIMATION_STEM}.{kind}"
        animation[kind] = _href(path, root) if path.is_file() else None
    data = [folder / "result.nc", folder / "scenario.toml", *sorted(folder.glob("**/*.csv"))]
    links = [{"href": _href(p, root), "label": _href(p, folder)} for p in data if p.is_file()]
    return figures, animation, links


def _aspect(png: Path) -> float:
    """Width over height of an image (its header only is read); 1 if unreadable."""
    from PIL import Image, UnidentifiedImageError

    try:
        with Image.open(png) as image:
            width, height = image.size
    except (OSError, UnidentifiedImageError):
        return 1.0
    return width / max(height, 1)


def _anchor(name: str) -> str:
    return "s-" + "".join(c if c.isalnum() else "-" for c in name)


def _is_misprint(claim) -> bool:
    text = f"{claim.claim} {claim.measured}".lower()
    return any(word in text for word in MISPRINT_WORDS)


def _missing_builtins(sections: list[Section]) -> list[Section]:
    """A stub section for each built-in scenario the folder has no result of."""
    from formationkit.scenarios import builtin_names, load_scenario, resolve

    present = {s.name for s in sections}
    stubs = []
    for name in builtin_names():
        if name not in present:
            stub = scenario_section(load_scenario(resolve(name)[1], name), [], None)
            stub.kind = "missing"
            stubs.append(stub)
    return stubs


def report_context(results: str | Path) -> dict:
    """Everything the page shows, as plain data (the template does no computing)."""
    root = Path(results)
    if not root.is_dir():
        raise ScenarioError(f"is not a folder: {str(root)!r}", field="results")
    sections = read_sections(root)
    ordered = sorted(sections + _missing_builtins(sections), key=section_key)
    env, recorded = read_manifest(root)
    rows, findings, pages = [], [], []
    for section in ordered:
        anchor = _anchor(section.name)
        figures, animation, links = (
            _files(root / section.name, root)
            if section.kind != "missing"
            else ([], {"gif": None, "mp4": None}, [])
        )
        claims = []
        for k, claim in enumerate(section.claims, 1):
            row = {"id": f"{anchor}-c{k}", "claim": claim, "misprint": _is_misprint(claim)}
            claims.append(row)
            rows.append(row)
            if not claim.holds:
                findings.append(row)
        pages.append(
            {
                "section": section,
                "anchor": anchor,
                "figures": figures,
                "animation": animation,
                "links": links,
                "claims": claims,
                "n_hold": sum(r["claim"].holds for r in claims),
            }
        )
    n_hold = sum(r["claim"].holds for r in rows)
    return {
        "sections": pages,
        "env": env,
        "recorded": recorded,
        "summary": {
            "claims": len(rows),
            "hold": n_hold,
            "fail": len(rows) - n_hold,
            "misprints": sum(r["misprint"] for r in findings),
            "scenarios": sum(s.kind == "scenario" for s in ordered),
            "experiments": sum(s.kind == "experiment" for s in ordered),
            "missing": [s.name for s in ordered if s.kind == "missing"],
        },
        "findings": findings,
        "chapters": _chapter_counts(pages),
    }


def _chapter_counts(pages: list[dict]) -> list[dict]:
    counts: dict[int, dict] = {}
    for page in pages:
        chapter = page["section"].order[0] if page["section"].order else 99
        row = counts.setdefault(chapter, {"chapter": chapter, "claims": 0, "hold": 0})
        row["claims"] += len(page["claims"])
        row["hold"] += page["n_hold"]
    return [counts[c] | {"fail": counts[c]["claims"] - counts[c]["hold"]} for c in sorted(counts)]


def write_report(results: str | Path) -> Path:
    """Write ``results/index.html`` and ``results/report.md`` atomically; return the page's path."""
    root = Path(results)
    context = report_context(root)
    page = _environment().get_template("index.html.j2").render(**context)
    write_text(root / "report.md", markdown_report(context))
    return write_text(root / "index.html", page)


def markdown_report(context: dict) -> str:
    """The claims table of :func:`report_context` as Markdown (one row per claim)."""
    s = context["summary"]
    lines = [
        "# formationkit: thesis experiments reproduced",
        "",
        f"{s['claims']} claims: {s['hold']} hold, {s['fail']} do not. The page is index.html.",
        "",
        "| scenario | where | thesis claim | thesis's value | measured | holds |",
        "|---|---|---|---|---|---|",
    ]
    for page in context["sections"]:
        for row in page["claims"]:
            c = row["claim"]
            cells = [c.scenario, c.where, c.claim, c.thesis_value, c.measured]
            cells.append("yes" if c.holds else "NO")
            lines.append("| " + " | ".join(_cell(x) for x in cells) + " |")
    return "\n".join(lines) + "\n"


def _cell(text: str) -> str:
    """A Markdown table cell: a '|' inside the text would end the cell."""
    return str(text).replace("|", "\\|")
