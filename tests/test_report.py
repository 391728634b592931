"""The reproduction report: sections in the thesis's order, counts, findings, the page's links.

Sections are written by hand here (known claims, known verdicts), so every count the
report prints is checked against a number this file computes itself. The page is
read back with the standard library's HTML parser; tests/test_browser.py opens it
in a real browser.
"""

from __future__ import annotations

import json
import os
import stat
from html.parser import HTMLParser
from pathlib import Path

import pytest

from formationkit.analysis import check_claims
from formationkit.analysis.claims import Claim
from formationkit.errors import ScenarioError
from formationkit.report import (
    Section,
    read_sections,
    report_context,
    thesis_order,
    write_report,
    write_section,
)
from formationkit.report.sections import section_key
from formationkit.runner import run_scenario
from formationkit.scenarios import builtin_names
from tests.test_cli import assert_refused, cli


def claim(scenario: str, k: int, holds: bool, text: str = "converges") -> Claim:
    return Claim(
        scenario,
        f"Thm {k}",
        f"{text} {k}",
        f"measured {k} | pipe",
        holds,
        thesis_value=f"value {k}",
    )


def section(name: str, figures: list[str], verdicts: list[bool], text="converges") -> Section:
    return Section(
        name=name,
        kind="scenario",
        description=f"what {name} runs",
        thesis_figures=figures,
        equations=["(5.1)"],
        choices=[f"choice of {name}"],
        parameters={"law x": {"kappa": "10"}},
        seconds=1.5,
        claims=[claim(name, k, v, text) for k, v in enumerate(verdicts)],
        order=thesis_order(name, figures),
    )


class _Page(HTMLParser):
    """Claim rows (id, class), the summary's counts, every href / src, and section ids."""

    def __init__(self):
        super().__init__()
        self.rows, self.links, self.sections, self.counts = [], [], [], {}
        self._count = None

    def handle_starttag(self, tag, attrs):
        a = dict(attrs)
        if tag == "tr" and "claim" in a.get("class", "").split():
            self.rows.append((a["id"], a["class"].split()[1]))
        if tag in ("a", "img") and (a.get("href") or a.get("src")):
            self.links.append(a.get("href") or a.get("src"))
        if tag == "section":
            self.sections.append(a["id"])
        self._count = a.get("id") if a.get("id", "").startswith("count-") else None

    def handle_data(self, data):
        if self._count:
            self.counts[self._count] = int(data)
            self._count = None


def parse(page: Path) -> _Page:
    parser = _Page()
    parser.feed(page.read_text(encoding="utf-8"))
    return parser


@pytest.fixture
def folder(tmp_path):
    """Three hand-written sections: 7 claims, 3 of which fail, one a misprint."""
    write_section(tmp_path / "fig5.10", section("fig5.10", ["5.10", "5.11"], [True, False]))
    write_section(tmp_path / "fig5.4", section("fig5.4", ["5.4"], [True, True, True]))
    misprint = section("fig6.4", ["6.4"], [False, False], text="(6.11) as printed")
    write_section(tmp_path / "fig6.4", misprint)
    (tmp_path / "fig5.4" / "paths.png").write_bytes(b"\x89PNG not really")
    (tmp_path / "fig5.4" / "animation.gif").write_bytes(b"GIF89a")
    (tmp_path / "fig5.4" / "result.nc").write_bytes(b"")
    return tmp_path


def test_thesis_order_reads_chapter_and_figure_numbers():
    names = {
        "fig5.10": ["5.10"],
        "fig5.4": ["5.4"],
        "ch5-3d": [],
        "fig6.4": ["6.4"],
        "ch5-case5-sd": ["5.12"],
        "fig5.12": ["5.12"],
        "fig3.6": ["3.6", "3.7"],
    }
    ordered = sorted(
        (Section(n, "scenario", order=thesis_order(n, f)) for n, f in names.items()),
        key=section_key,
    )
    assert [s.name for s in ordered] == [
        "fig3.6",
        "fig5.4",
        "fig5.10",
        "fig5.12",
        "ch5-case5-sd",
        "ch5-3d",
        "fig6.4",
    ]
    assert thesis_order("fig5.10", ["5.11", "5.10"]) == (5, (5, 10))


def test_section_round_trips_through_json(tmp_path):
    original = section("fig5.4", ["5.4"], [True, False])
    path = write_section(tmp_path / "fig5.4", original)
    (back,) = read_sections(tmp_path)
    assert back == original
    assert json.loads(path.read_text())["claims"][1]["holds"] is False


def test_malformed_section_file_is_refused_naming_it(tmp_path):
    (tmp_path / "x").mkdir()
    (tmp_path / "x" / "section.json").write_text("{not json")
    with pytest.raises(ScenarioError, match="section.json"):
        read_sections(tmp_path)


def test_context_counts_and_findings(folder):
    ctx = report_context(folder)
    s = ctx["summary"]
    assert (s["claims"], s["hold"], s["fail"], s["misprints"]) == (7, 4, 3, 2)
    assert [r["claim"].scenario for r in ctx["findings"]] == ["fig5.10", "fig6.4", "fig6.4"]
    names = [p["section"].name for p in ctx["sections"]]
    assert names.index("fig5.4") < names.index("fig5.10") < names.index("fig6.4")
    assert set(names) == set(builtin_names())  # every built-in, run or not
    assert set(s["missing"]) == set(builtin_names()) - {"fig5.4", "fig5.10", "fig6.4"}
    by_chapter = {c["chapter"]: (c["claims"], c["hold"], c["fail"]) for c in ctx["chapters"]}
    assert by_chapter[5] == (5, 4, 1) and by_chapter[6] == (2, 0, 2)


def test_page_rows_counts_and_links(folder):
    page = write_report(folder)
    parsed = parse(page)
    assert len(parsed.rows) == 7
    assert [c for _, c in parsed.rows].count("fails") == 3
    assert parsed.counts == {
        "count-claims": 7,
        "count-hold": 4,
        "count-fail": 3,
        "count-misprints": 2,
    }
    assert len(set(r for r, _ in parsed.rows)) == 7  # anchors are unique
    local = [link for link in parsed.links if not link.startswith("#")]
    assert local and not any(link.startswith(("http:", "https:", "//")) for link in local)
    for link in local:
        assert (folder / link).is_file(), link
    anchors = {r for r, _ in parsed.rows} | set(parsed.sections)
    assert all(link[1:] in anchors for link in parsed.links if link.startswith("#"))
    assert {"fig5.4/animation.gif", "fig5.4/paths.png", "fig5.4/result.nc"} <= set(local)


def test_markdown_report_has_one_row_per_claim_and_escapes_pipes(folder):
    write_report(folder)
    rows = [
        line for line in (folder / "report.md").read_text().splitlines() if line.startswith("| fig")
    ]
    assert len(rows) == 7
    assert all(row.count("|") - row.count("\\|") == 7 for row in rows)
    assert sum(row.endswith("| NO |") for row in rows) == 3


def test_folder_of_plain_runs_gets_its_claims_checked_afresh(tmp_path):
    result = run_scenario("fig3.6", tmp_path / "fig3.6", ["simulation.duration=20"])
    run_scenario("fig3.6", tmp_path / "short", ["simulation.duration=2"])
    run_scenario("fig3.6", tmp_path / "shorter-than-period", ["simulation.duration=12"])
    ctx = report_context(tmp_path)
    (page,) = [p for p in ctx["sections"] if p["section"].name == "fig3.6"]
    expected = check_claims("fig3.6", result.dataset, result.scenario.outputs.transient)
    assert [r["claim"] for r in page["claims"]] == expected
    assert page["section"].seconds is None and page["section"].kind == "scenario"
    assert ctx["recorded"] is False  # no manifest: the page names its own environment
    (short,) = [p["section"] for p in ctx["sections"] if p["section"].name == "short"]
    assert short.claims == [] and short.note.endswith(
        "the run (2 s) ends within its transient (10 s)"
    )
    (mid,) = [p["section"] for p in ctx["sections"] if p["section"].name == "shorter-than-period"]
    assert mid.claims == [] and "not checked" in mid.note and "period" in mid.note


def test_cli_report_refuses_a_missing_folder(monkeypatch, capsys, tmp_path):
    code, _, err = cli(monkeypatch, capsys, "report", tmp_path / "nowhere")
    assert_refused(code, err, ["results", "nowhere"], tmp_path / "nowhere")


def test_cli_report_refuses_a_broken_section(monkeypatch, capsys, tmp_path):
    (tmp_path / "a").mkdir()
    (tmp_path / "a" / "section.json").write_text("[]")
    code, _, err = cli(monkeypatch, capsys, "report", tmp_path)
    assert_refused(code, err, ["section.json"], tmp_path / "index.html")


def test_cli_report_writes_the_page(monkeypatch, capsys, folder):
    code, out, _ = cli(monkeypatch, capsys, "report", folder)
    assert code == 0 and out.strip() == str(folder / "index.html")
    assert len(parse(folder / "index.html").rows) == 7


def test_written_files_follow_the_umask_not_mkstemps_0600(tmp_path):
    old = os.umask(0o022)
    try:
        path = write_section(tmp_path / "fig5.4", section("fig5.4", ["5.4"], [True]))
    finally:
        os.umask(old)
    assert stat.S_IMODE(path.stat().st_mode) == 0o644


def test_cli_reproduce_refuses_an_unknown_scenario(monkeypatch, capsys, tmp_path):
    code, _, err = cli(
        monkeypatch, capsys, "reproduce", "--out", tmp_path / "r", "--only", "fig9.9"
    )
    assert_refused(code, err, ["--only", "fig9.9"], tmp_path / "r")


def test_cli_reproduce_only_runs_that_scenario(monkeypatch, capsys, tmp_path):
    from functools import partial

    from formationkit.plotting import animate

    # a short animation: drawing its 120 frames was most of this test (frames: test_animate.py)
    monkeypatch.setattr(animate, "animate_many", partial(animate.animate_many, frames=12))
    out = tmp_path / "r"
    code, stdout, err = cli(monkeypatch, capsys, "reproduce", "--out", out, "--only", "ch3-cfsfc")
    assert code == 0 and stdout.strip() == str(out / "index.html")
    assert sorted(p.name for p in out.iterdir() if p.is_dir()) == ["ch3-cfsfc"]
    section = json.loads((out / "ch3-cfsfc" / "section.json").read_text())
    assert "2/2 claims hold" in err and len(section["claims"]) == 2  # progress on stderr
    assert "claims checked" in err  # the closing summary table
