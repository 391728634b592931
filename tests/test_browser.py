"""The report page in a real browser: Debian's headless chromium, driven by Selenium.

A small ``reproduce`` (three built-in scenarios, shortened, with their animations)
is opened as a local file. What the browser shows is checked against what this
file reads from the folder itself: the claims of every ``section.json``, the PNG
and GIF files on disk. ``make test`` installs chromium and chromium-driver.
"""

from __future__ import annotations

import json
from functools import partial

import numpy as np
import pytest
from PIL import Image

from formationkit.reproduce import reproduce_all
from formationkit.scenarios import builtin_names
from tests.browser import view

pytestmark = pytest.mark.slow

RUNS = {
    "fig3.6": ["simulation.duration=20"],  # 2D formation with edges and a leader
    "fig4.2": ["simulation.duration=20"],  # 3D
    "fig5.4": ["simulation.duration=30"],  # a station-keeping vehicle, stations and target
}


FRAMES = 12
"""Frames of each animation here: the page shows an animation whatever its length (120 by
default; the frames themselves are tests/test_animate.py's)."""


@pytest.fixture(scope="module")
def shown(tmp_path_factory):
    from formationkit.plotting import animate

    out = tmp_path_factory.mktemp("results")
    with pytest.MonkeyPatch.context() as patch:
        patch.setattr(animate, "animate_many", partial(animate.animate_many, frames=FRAMES))
        page = reproduce_all(out, list(RUNS), overrides=RUNS, workers=0)  # the patch is ours
    shot = out / "screenshot.png"
    return out, view(page, shot), shot


def _claims_on_disk(out):
    claims = []
    for name in RUNS:
        claims += json.loads((out / name / "section.json").read_text())["claims"]
    return claims


def test_no_console_errors(shown):
    _, seen, _ = shown
    assert [m for m in seen.console if m["level"] in ("SEVERE", "WARNING")] == []


def test_every_figure_and_animation_loads(shown):
    out, seen, _ = shown
    on_disk = sorted(
        f"{name}/{p.name}"
        for name in RUNS
        for pattern in ("*.png", "*.gif")
        for p in (out / name).glob(pattern)
    )
    assert sorted(i["src"] for i in seen.images) == on_disk
    assert all(i["complete"] and i["width"] > 0 for i in seen.images), seen.images
    animations = [i for i in seen.images if i["cls"] == "animation"]
    assert len(animations) == len(RUNS) and all(i["src"].endswith(".gif") for i in animations)


def test_every_claim_row_is_on_the_page(shown):
    out, seen, _ = shown
    claims = _claims_on_disk(out)
    assert len(seen.claim_rows) == len(claims) > 0
    for c, row in zip(claims, seen.claim_rows, strict=True):
        assert c["claim"] in row["text"] and c["measured"] in row["text"], (c, row)
        assert row["cls"].split()[1] == ("holds" if c["holds"] else "fails")


def test_summary_counts_equal_the_rows(shown):
    _, seen, _ = shown
    classes = [row["cls"].split()[1] for row in seen.claim_rows]
    assert seen.counts == {
        "claims": len(classes),
        "hold": classes.count("holds"),
        "fail": classes.count("fails"),
    }
    assert 0 < classes.count("holds") < len(classes)  # short runs: some claims fail


def test_every_builtin_scenario_has_a_section(shown):
    _, seen, _ = shown
    anchors = {"s-" + "".join(c if c.isalnum() else "-" for c in n) for n in builtin_names()}
    assert anchors <= set(seen.section_ids)
    assert not any(link.startswith(("http:", "https:")) for link in seen.links)


def test_screenshot_is_not_blank(shown):
    _, _, shot = shown
    image = np.asarray(Image.open(shot).convert("RGB"), dtype=float)
    assert image.shape[0] >= 1000 and image.shape[1] >= 1000
    grey = image.mean(axis=2)
    assert grey.std() > 20  # text, tables and figures, not one flat colour
    assert (grey < 128).mean() > 0.01  # some dark ink
    assert len(np.unique(image.reshape(-1, 3), axis=0)) > 200  # figures bring many colours
