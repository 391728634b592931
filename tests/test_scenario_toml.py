"""A scenario built in Python is written as a scenario file and read back equal."""

from __future__ import annotations

import tomllib

import pytest

from formationkit.scenarios import Scenario, builtin_names, load_scenario, resolve
from formationkit.scenarios.build import build
from formationkit.sim import simulate


@pytest.mark.parametrize("name", builtin_names())
def test_every_builtin_round_trips_through_to_toml(name):
    source, text = resolve(name)
    scenario = load_scenario(text, source)
    written = scenario.to_toml()
    assert load_scenario(written, "written.toml") == scenario
    assert tomllib.loads(written)["law"]["name"] == scenario.law.name


def test_a_scenario_made_in_python_runs_from_its_file(tmp_path):
    source, text = resolve("fig3.6")
    base = load_scenario(text, source)
    data = base.model_dump(exclude_none=True)
    data["name"] = "mine"
    data["law"] = {"name": "regulation", "gains": 3.0}
    data["simulation"] = {**data["simulation"], "duration": 2.0}
    mine = Scenario.model_validate(data)
    path = tmp_path / "mine.toml"
    path.write_text(mine.to_toml())
    again = load_scenario(path.read_text(), str(path))
    assert again == mine and again.law.params() == {"gains": 3.0}
    built = build(again, str(path))
    run = simulate(built.loop, built.state0, 2.0, built.run_kwargs["dt"], save_dt=0.5)
    assert run["position"].shape == (5, 5, 2)
