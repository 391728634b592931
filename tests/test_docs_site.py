"""The documentation site builds under ``mkdocs build --strict`` and renders the docstrings."""

from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
API_PAGES = [
    "graphs",
    "dynamics",
    "sensing",
    "control",
    "estimation",
    "sim",
    "scenarios",
    "sweep",
    "analysis",
]


@pytest.fixture(scope="module")
def site(tmp_path_factory) -> Path:
    pytest.importorskip("mkdocs")  # the docs extra; mkdocs-material and mkdocstrings come with it
    out = tmp_path_factory.mktemp("site")
    env = dict(os.environ, NO_MKDOCS_2_WARNING="1")  # no mkdocs-material banner in the output
    done = subprocess.run(
        [sys.executable, "-m", "mkdocs", "build", "--strict", "--site-dir", str(out)],
        cwd=ROOT,
        env=env,
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert done.returncode == 0, done.stdout + done.stderr
    return out


@pytest.mark.slow
def test_site_has_the_landing_page_and_every_api_page(site):
    assert (site / "index.html").is_file()
    for page in API_PAGES:
        assert (site / "api" / page / "index.html").is_file(), page
    for page in ["equations", "notation", "scenario-format", "range-only", "station-keeping"]:
        assert (site / page / "index.html").is_file(), page


@pytest.mark.slow
def test_api_page_renders_a_docstring(site):
    html = (site / "api" / "graphs" / "index.html").read_text()
    assert 'id="formationkit.graphs.persistence.is_minimally_persistent"' in html
    assert "Whether a directed constraint graph is minimally persistent" in html


@pytest.mark.slow
def test_docstring_roles_become_links_not_raw_rest(site):
    html = (site / "api" / "sim" / "index.html").read_text()
    assert ":func:" not in html and ":class:" not in html and ":meth:" not in html
    assert 'class="autorefs autorefs-internal"' in html


@pytest.mark.slow
def test_equinox_modules_show_their_fields_as_parameters(site):
    html = (site / "api" / "sim" / "index.html").read_text()
    start = html.index('id="formationkit.sim.system.ClosedLoop"')
    text = re.sub(r"<[^>]+>", "", html[start : start + 20_000])  # the entry, tags stripped
    assert "sensor: Sensor," in text  # the signature, from the class's fields
    assert "tracked_agents: tuple[int, ...] = ()" in text


@pytest.mark.slow
def test_referenced_images_are_in_the_site(site):
    for image in ["performance-scaling.png", "ch5-monte-carlo.png", "compare-n5.png"]:
        assert (site / image).is_file(), image


@pytest.mark.slow
def test_the_parameter_tables_are_made_from_the_registered_parts(site):
    """scenario-format.md's markers become every law's, plant's and solver's tables."""
    from formationkit.registry import LAWS, PLANTS, SOLVERS

    html = (site / "scenario-format" / "index.html").read_text()
    assert "<!-- registered:" not in html
    text = re.sub(r"<[^>]+>", "", html)
    for law in LAWS.classes():
        assert f'id="{law.name}"' in html, law.name
        start = text.index(f"default plant {law.default_plant}", text.index(law.name))
        for name in law.Params.model_fields:
            assert name in text[start:], (law.name, name)
    for plant in PLANTS.classes():
        assert f'id="{plant.name}"' in html, plant.name
    for solver in SOLVERS.classes():
        assert solver.name in text
    # a field's description reaches the page: regulation's gains (3.24)
    assert "k_1..k_N (1/s) of K in u = K zeta (3.24)" in text
