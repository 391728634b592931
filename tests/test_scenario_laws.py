"""Each chapter-3 law from a scenario file, and the bad input a user of each law can give.

Also the provenance fields of every scenario, ``equations`` and ``choices``: each built-in
cites the thesis equations it runs (every number listed in docs/equations.md) and says what
formationkit chose where the thesis is silent; a malformed entry is refused by name.
"""

from __future__ import annotations

import re
import sys
from pathlib import Path

import pytest

from formationkit.cli import main
from formationkit.errors import ScenarioError
from formationkit.scenarios import Scenario, builtin_names, load_scenario, resolve, validate
from formationkit.scenarios.schema import equation_ends

ROOT = Path(__file__).resolve().parents[1]

BASE = """
name = "t"
[formation]
edges = {edges}
shape = {shape}
[law]
name = "{law}"
{params}
[reference]
leader = ["0.5*t", "0.25*t"]
{initial}
[simulation]
duration = 1.0
dt = 0.01
"""
FIG35_EDGES = "[[2, 1], [3, 1], [3, 2], [4, 2], [4, 3], [5, 3], [5, 4]]"
FIG35_SHAPE = "[[0, 0], [-1, 1], [-1, 0], [-2, 1], [-2, 0]]"
CYCLIC_EDGES = "[[1, 2], [2, 3], [3, 1], [4, 1], [4, 2], [5, 3], [5, 4]]"
PARAMS = {
    "regulation": "gains = [1, 1, 1, 1, 1]",
    "virtual_leader": "gains = [1.0]",
    "sliding_mode": "beta = 2.0",
    "hierarchical": "speeds = [1.0, 2.0, 2.0, 2.0, 2.0]",
    "cfsfc": "",
}


def scenario(law, edges=FIG35_EDGES, shape=FIG35_SHAPE, params=None, initial=""):
    return BASE.format(
        edges=edges,
        shape=shape,
        law=law,
        params=PARAMS[law] if params is None else params,
        initial=initial,
    )


def run(tmp_path, monkeypatch, capsys, text):
    path = tmp_path / "s.toml"
    path.write_text(text)
    out = tmp_path / "out"
    monkeypatch.setattr(sys, "argv", ["formationkit", "run", str(path), "--out", str(out)])
    try:
        main()
        code = 0
    except SystemExit as exc:
        code = exc.code
    return code, capsys.readouterr().err, out


@pytest.mark.parametrize("law", sorted(PARAMS))
def test_every_law_runs_from_a_scenario(law, tmp_path, monkeypatch, capsys):
    code, err, out = run(tmp_path, monkeypatch, capsys, scenario(law))
    assert code == 0, err
    assert (out / "result.nc").exists()


def assert_refused(code, err, out, *words):
    assert code == 2, err
    line = err.strip()
    assert len(line.splitlines()) == 1 and "Traceback" not in line
    for word in words:
        assert word in line, (word, line)
    assert not out.exists()


@pytest.mark.parametrize("law", ["regulation", "sliding_mode", "hierarchical"])
def test_mpf_laws_refuse_a_cyclic_graph(law, tmp_path, monkeypatch, capsys):
    assert_refused(
        *run(tmp_path, monkeypatch, capsys, scenario(law, edges=CYCLIC_EDGES)),
        "formation.edges",
        "cycle",
    )


def test_hierarchical_refuses_circles_that_do_not_meet_at_the_start(tmp_path, monkeypatch, capsys):
    # agent 3's leaders 1 and 2 start 10 apart, farther than d_31* + d_32* = 1 + 1
    initial = "[initial]\npositions = [[0, 0], [10, 0], [-1, 0], [-2, 1], [-2, 0]]"
    code, err, out = run(tmp_path, monkeypatch, capsys, scenario("hierarchical", initial=initial))
    assert_refused(code, err, out, "initial.positions", "agent 3", "circles do not meet")


@pytest.mark.parametrize(
    "law,params,field",
    [
        ("sliding_mode", "beta = -1.0", "law.beta"),
        ("sliding_mode", "alpha = -0.5", "law.alpha"),
        ("hierarchical", "eps_f = 0.0", "law.eps_f"),
        ("hierarchical", "speeds = [1.0, 2.0]", "law.speeds"),
        ("virtual_leader", "gains = [0.0]", "law.gains[0]"),
        ("cfsfc", "shape_gain = -4", "law.shape_gain"),
        ("cfsfc", "flocking_gain = inf", "law.flocking_gain"),
        ("cfsfc", "flocking_edges = [[2, 1], [3, 3]]", "law.flocking_edges[1]"),
        ("sliding_mode", "boundary_layer = -0.1", "law.boundary_layer"),
        ("hierarchical", "feedforward_bandwidth = 0", "law.feedforward_bandwidth"),
        ("regulation", "gains = [1, 1, 1, 1, -1]", "law.gains[4]"),
        ("sliding_mode", "gamma = 1", "law.gamma"),
    ],
)
def test_gains_and_thresholds_out_of_range(law, params, field, tmp_path, monkeypatch, capsys):
    assert_refused(*run(tmp_path, monkeypatch, capsys, scenario(law, params=params)), field)


# ---------------------------------------------------------------------------------------------
# provenance: the thesis equations a scenario runs and formationkit's choices
# ---------------------------------------------------------------------------------------------


def listed_equations() -> set[str]:
    """Every equation number in the thesis column of docs/equations.md, e.g. ``(6.5)``."""
    out = set()
    for line in (ROOT / "docs" / "equations.md").read_text().splitlines():
        m = re.match(r"\|\s*([^|]+?)\s*\|\s*`", line)
        if m:
            out.update(re.findall(r"\((?:\d+|[A-Z])\.\d+\)", m.group(1)))
    return out


def unlisted(sc: Scenario) -> list[str]:
    listed = listed_equations()
    return [end for entry in sc.equations for end in equation_ends(entry) if end not in listed]


@pytest.mark.parametrize("name", builtin_names())
def test_builtin_cites_its_equations_and_choices(name):
    source, text = resolve(name)
    sc = load_scenario(text, source)
    assert sc.equations, f"{name}: no equations"
    assert sc.choices and all(c.strip() for c in sc.choices), f"{name}: no choices"
    assert unlisted(sc) == [], f"{name}: not in docs/equations.md"
    assert len(set(sc.equations)) == len(sc.equations) and len(set(sc.choices)) == len(sc.choices)
    if not sc.thesis_figures:
        assert any("beyond the thesis" in c.lower() for c in sc.choices), name
    # the fields sit right after thesis_figures, as the other built-ins have them
    keys = [line.split(" =")[0] for line in text.splitlines() if re.match(r"^\w+ = ", line)]
    assert keys[:5] == ["name", "description", "thesis_figures", "equations", "choices"], keys


def test_a_mistyped_equation_number_is_caught():
    text = resolve("fig6.4")[1].replace('"(6.5)-(6.8)"', '"(6.5)-(6.80)"', 1)
    sc = load_scenario(text, "fig6.4")
    assert sc.equations[2] == "(6.5)-(6.80)" and unlisted(sc) == ["(6.80)"]


def test_equation_ends():
    assert equation_ends("(6.5)") == ("(6.5)",)
    assert equation_ends("(6.5)-(6.8)") == ("(6.5)", "(6.8)")
    assert equation_ends("(B.1)-(B.7)") == ("(B.1)", "(B.7)")


MINIMAL = """
name = "t"
{extra}
[law]
name = "regulation"
[simulation]
duration = 1.0
dt = 0.1
"""


@pytest.mark.parametrize(
    "value",
    [
        "6.5",
        "(x)",
        "(6.5)-",
        "(6.5) ",
        "6.5-6.8",
        "(6.5)-(6.8)-(6.9)",
        "(6.8)-(6.5)",
        "(5.8)-(6.5)",
    ],
)
def test_a_bad_equation_is_refused_by_name(value):
    text = MINIMAL.format(extra=f'equations = ["(2.1)", "{value}"]')
    with pytest.raises(ScenarioError) as info:
        load_scenario(text, "bad.toml")
    message = str(info.value)
    assert message.startswith("bad.toml: equations[1]: "), message
    assert repr(value) in message and "'(6.5)-(6.8)'" in message, message
    assert len(message.splitlines()) == 1


@pytest.mark.parametrize(
    "extra,field",
    [
        ('choices = ["A choice.", "  "]', "choices[1]"),
        ('choices = [""]', "choices[0]"),
        ("choices = [1]", "choices[0]"),
        ('equations = "(6.5)"', "equations"),
    ],
)
def test_a_bad_choice_or_a_bare_string_is_refused_by_name(extra, field):
    with pytest.raises(ScenarioError, match=re.escape(f"bad.toml: {field}: ")):
        load_scenario(MINIMAL.format(extra=extra), "bad.toml")


def test_a_bad_equation_is_refused_on_the_command_line(tmp_path, monkeypatch, capsys):
    text = scenario("regulation").replace('name = "t"\n', 'name = "t"\nequations = ["6.5"]\n', 1)
    assert_refused(*run(tmp_path, monkeypatch, capsys, text), "equations[0]", "'6.5'")
    with pytest.raises(ScenarioError, match=re.escape("equations[0]: ")):
        load_scenario(scenario("regulation"), "s.toml", overrides=['equations=["(x)"]'])


def test_equations_and_choices_round_trip():
    extra = (
        'equations = ["(2.1)", "(3.24)-(3.26)", "(B.1)-(B.7)"]\nchoices = ["Gain k = 1.", "RK4."]'
    )
    sc = load_scenario(MINIMAL.format(extra=extra))
    assert sc.equations == ["(2.1)", "(3.24)-(3.26)", "(B.1)-(B.7)"]
    assert sc.choices == ["Gain k = 1.", "RK4."]
    assert validate(sc.model_dump()) == sc
    assert Scenario.model_validate_json(sc.model_dump_json()) == sc
    default = load_scenario(MINIMAL.format(extra=""))
    assert default.equations == [] and default.choices == []
    for name in builtin_names():
        source, text = resolve(name)
        built_in = load_scenario(text, source)
        dumped = built_in.model_dump()
        assert dumped["equations"] == built_in.equations and dumped["choices"] == built_in.choices
        assert validate(dumped, source) == built_in


@pytest.mark.parametrize(
    ("scenario", "field", "scalar", "listed"),
    [
        ("fig3.6", "law.gains", "4.0", "[4.0, 4.0, 4.0, 4.0, 4.0]"),
        ("ch3-virtual-leader", "law.gains", "2.5", "[2.5, 2.5, 2.5, 2.5, 2.5]"),
        ("ch3-hierarchical", "law.speeds", "1.5", "[1.5]"),
    ],
)
def test_one_value_for_all_agents_is_taken_wherever_a_per_agent_list_is(
    scenario, field, scalar, listed
):
    """A number, a list of one, and a list of N equal values are the same run."""
    from formationkit.scenarios.build import build
    from formationkit.sim import simulate

    source, text = resolve(scenario)
    runs = []
    for value in (scalar, listed):
        built = build(load_scenario(text, source, [f"{field}={value}", "simulation.duration=2"]),
                      source)  # fmt: skip
        kwargs = {k: v for k, v in built.run_kwargs.items() if k != "seed"}
        runs.append(simulate(built.loop, built.state0, **kwargs)["position"])
    assert abs(runs[0] - runs[1]).max() == 0.0
    with pytest.raises(ScenarioError) as err:
        build(load_scenario(text, source, [f"{field}=[1.0, 2.0]"]), source)
    assert err.value.field == field and "or one for all" in str(err.value)
