"""A scenario built in Python is written as a scenario file and read back equal."""

from __future__ import annotations

import tomllib

import pytest

from formationkit.errors import ScenarioError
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


def test_with_changes_merges_tables_and_validates_like_a_file():
    base = load_scenario(*reversed(resolve("fig3.6")))
    mine = base.with_changes(
        {"name": "mine", "law": {"gains": 3.0}, "simulation": {"duration": 2.0}}
    )
    assert mine.law.params() == {"gains": 3.0, "leader_feedforward": False}
    assert mine.simulation.duration == 2.0
    assert mine.simulation.dt == base.simulation.dt and mine.formation == base.formation
    assert load_scenario(mine.to_toml(), "mine.toml") == mine
    # another law replaces the old law's table whole: regulation's gains do not leak into it
    other = base.with_changes({"law": {"name": "virtual_leader"}})
    assert other.law.name == "virtual_leader" and other.law.params() == {}
    with pytest.raises(ScenarioError, match=r"mine.py: simulation.duration.*(number|float)"):
        base.with_changes({"simulation": {"duration": "2"}}, source="mine.py")
    with pytest.raises(ScenarioError, match=r"simulation.durration.*duration"):
        base.with_changes({"simulation": {"durration": 3.0}})


def test_the_scenario_format_guide_example_writes_a_file_that_runs(tmp_path, monkeypatch):
    """docs/scenario-format.md's "Writing a scenario from Python" block, as written."""
    import re
    from pathlib import Path

    guide = (Path(__file__).parents[1] / "docs" / "scenario-format.md").read_text()
    section = guide.split("## Writing a scenario from Python", 1)[1]
    code = re.search(r"```python\n(.*?)```", section, re.S).group(1)
    monkeypatch.chdir(tmp_path)
    exec(compile(code, "scenario-format.md", "exec"), {})
    written = load_scenario((tmp_path / "mpf200.toml").read_text(), "mpf200.toml")
    assert written.name == "mpf200" and len(written.formation.shape) == 200
    assert len(written.formation.edges) == 2 * 200 - 3  # minimally rigid in 2D
    built = build(written, "mpf200.toml")
    run = simulate(built.loop, built.state0, 0.1, built.run_kwargs["dt"], save_dt=0.05)
    assert run["position"].shape == (3, 200, 2)
