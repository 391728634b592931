"""Registries of laws and plants, plugin files, and the scenario composing the loop.

The user's law here is the distance-gradient law of ``examples/plugin`` (the tutorial's
law), loaded from its file exactly as ``--plugin`` loads it.
"""

from __future__ import annotations

import textwrap
from pathlib import Path

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import formationkit as fk
from formationkit.control import FormationProblem, Law
from formationkit.dynamics.plant import VELOCITY
from formationkit.errors import FormationError, ScenarioError
from formationkit.registry import LAWS, PLANTS, load_plugin
from formationkit.scenarios import load_scenario
from formationkit.scenarios.build import build, compose
from formationkit.sim import check_locality, simulate

ROOT = Path(__file__).resolve().parents[1]
PLUGIN = ROOT / "examples" / "plugin"
LAW_FILE = PLUGIN / "src" / "formationkit_gradient" / "law.py"
HEXAGON = (PLUGIN / "hexagon.toml").read_text()

BUILTIN_LAWS = {
    "adaptive_cfsfc",
    "adaptive_virtual_leader",
    "cfsfc",
    "hierarchical",
    "range_station_keeping",
    "regulation",
    "sliding_mode",
    "speed_profile",
    "station_keeping",
    "target_capture",
    "virtual_leader",
}


@pytest.fixture(scope="module")
def gradient():
    """The tutorial's law class, registered from its file."""
    module = load_plugin(LAW_FILE)
    return module.DistanceGradientLaw


def _built(text: str, *overrides: str):
    sc = load_scenario(text, "hexagon.toml", list(overrides))
    return build(sc, "hexagon.toml")


def test_builtin_parts_are_registered_through_entry_points():
    assert BUILTIN_LAWS <= set(LAWS.names())
    for name in BUILTIN_LAWS:
        cls = LAWS.get(name)
        assert cls.name == name and issubclass(cls, Law)
        assert cls.Params.model_config.get("extra") == "forbid", name
    assert {"single_integrator", "double_integrator", "unicycle", "brunovsky"} <= set(
        PLANTS.names()
    )


def test_a_plugin_law_runs_from_a_scenario_and_settles_on_its_shape(gradient):
    built = _built(HEXAGON)
    assert type(built.loop.law) is gradient
    # the default sensing graph: both directions of the 9 constraint edges
    assert len(built.loop.sensor.edges) == 18 and built.loop.sensor.kinds == ("relative_position",)
    ds = simulate(built.loop, built.state0, **built.run_kwargs).to_dataset()
    err = np.abs(ds["distance_error"].values)
    assert err[0].max() > 0.1 and err[-1].max() < 1e-4  # from a 0.3 m perturbation to the shape
    # its own record, declared with units, equals the distance errors it implies
    sq = ds["squared_error"]
    assert sq.attrs["units"] == "m^2" and sq.dims == ("time", "sensing_edge")
    assert list(ds["sensing_edge"].values[:2]) == ["1-2", "1-3"]
    p = ds["position"].values[-1]
    d2 = np.sum((p[0] - p[1]) ** 2)
    assert float(sq.values[-1, 0]) == pytest.approx(d2 - 1.0, abs=1e-12)


def test_the_plugin_law_is_local_and_a_non_local_variant_is_refused(gradient):
    built = _built(HEXAGON)
    report = check_locality(built.loop, built.state0)
    assert report["dependencies"][1] == [1, 2, 3, 5, 6]  # its sensing neighbours and itself

    class Peeking(gradient):
        """Agent 1 also reads agent 4's absolute position: not a distributed law."""

        measurements = ("relative_position", "own_position")

        def command(self, t, y, z):
            return super().command(t, y, z).at[0].add(0.1 * y.own_position[3])

    loop = eqx.tree_at(lambda lp: lp.law, built.loop, Peeking(**_fields(built.loop.law)))
    from formationkit.sensing import Sensor

    sensor = Sensor(6, built.loop.sensor.edges, kinds=Peeking.measurements)
    loop = eqx.tree_at(lambda lp: lp.sensor, loop, sensor)
    with pytest.raises(FormationError) as info:
        check_locality(loop, built.state0)
    assert str(info.value).startswith(
        "locality: agent 1's command reads own_position measured by agent 4"
    )


def _fields(module) -> dict:
    import dataclasses

    return {f.name: getattr(module, f.name) for f in dataclasses.fields(module)}


def test_custom_sensing_edges_are_the_sensing_graph(gradient):
    one_way = "[[1, 2], [2, 3], [3, 4], [4, 5], [5, 6], [6, 1], [1, 3], [3, 5], [5, 1]]"
    built = _built(HEXAGON, f"sensing.edges={one_way}")
    assert built.loop.sensor.edges == (
        (1, 2),
        (2, 3),
        (3, 4),
        (4, 5),
        (5, 6),
        (6, 1),
        (1, 3),
        (3, 5),
        (5, 1),
    )
    report = check_locality(built.loop, built.state0)
    assert report["dependencies"][1] == [1, 2, 3]  # agent 1 senses 2 and 3 only


def test_a_law_on_a_plant_whose_input_it_does_not_produce_is_refused(gradient):
    with pytest.raises(ScenarioError) as info:
        _built(HEXAGON.replace("[law]", '[plant]\nmodel = "brunovsky"\n\n[law]'))
    assert str(info.value) == (
        "hexagon.toml: plant.model: law 'distance_gradient' commands velocity; "
        "plant 'brunovsky' takes acceleration, and has no adapter from it"
    )
    # a double integrator it drives through its velocity-tracking adapter
    built = _built(HEXAGON.replace("[law]", '[plant]\nmodel = "double_integrator"\n\n[law]'))
    assert built.loop.plant.name == "velocity_tracking_double_integrator"


def test_unknown_names_are_refused_with_what_is_registered(gradient):
    with pytest.raises(ScenarioError) as info:
        _built(HEXAGON.replace('name = "distance_gradient"', 'name = "distance_gradiant"'))
    message = str(info.value)
    assert message.startswith("hexagon.toml: law.name: unknown law 'distance_gradiant'")
    assert "'distance_gradient'" in message and "'regulation'" in message
    with pytest.raises(ScenarioError, match=r"plant.model: unknown plant 'hovercraft'"):
        _built(HEXAGON.replace("[law]", '[plant]\nmodel = "hovercraft"\n\n[law]'))


@pytest.mark.parametrize(
    "name",
    [
        "formationkit.control.regulation:RegulationLaw",  # an entry-point value is not a name
        "os:system",
        "__import__('os').system('true')",
        "../../law.py",
    ],
)
def test_a_scenario_file_never_imports_code(name):
    import json
    import sys

    before = set(sys.modules)
    text = HEXAGON.replace('name = "distance_gradient"', f"name = {json.dumps(name)}")
    with pytest.raises(ScenarioError, match="law.name: unknown law"):
        _built(text)
    assert not {m for m in set(sys.modules) - before if not m.startswith("formationkit")}


def test_registration_refuses_what_is_not_a_final_law(gradient):
    with pytest.raises(FormationError, match="is not a subclass of Law"):
        fk.register_law(dict)

    class Unfinished(Law):
        name = "unfinished"

    with pytest.raises(FormationError, match=r"Unfinished is abstract; it must give .*Params"):
        fk.register_law(Unfinished)

    class Impostor(gradient):
        name = "regulation"

    with pytest.raises(
        FormationError, match="the name 'regulation' is taken by formationkit.control.regulation"
    ):
        fk.register_law(Impostor)
    fk.register_law(gradient)  # the same class again is fine
    assert LAWS.get("distance_gradient") is gradient


def test_a_law_registered_in_python_is_used_by_name():
    from pydantic import BaseModel, ConfigDict

    class DriftParams(BaseModel):
        model_config = ConfigDict(extra="forbid", frozen=True)
        velocity: list[float]

    class Drift(Law):
        """u_i = v for every agent: a constant drift (a law that reads nothing)."""

        name = "test_drift"
        Params = DriftParams
        problem = FormationProblem
        input = VELOCITY
        default_plant = "single_integrator"
        measurements = ()
        references = ()
        variables = {}
        figures = ("paths",)
        n_agents: int = eqx.field(static=True)
        velocity: jax.Array

        @classmethod
        def build(cls, problem, params, sensor, plant):
            v = jnp.broadcast_to(jnp.asarray(params.velocity), (sensor.n_agents, problem.dim))
            return cls(n_agents=sensor.n_agents, velocity=v)

        def command(self, t, y, z):
            return self.velocity

    fk.register_law(Drift)
    try:
        text = HEXAGON.replace(
            'name = "distance_gradient"\ngain = 1.0', 'name = "test_drift"\nvelocity = [1.0, -2.0]'
        )
        built = _built(text)
        ds = simulate(built.loop, built.state0, 1.0, 0.1).to_dataset()
        moved = ds["position"].values[-1] - ds["position"].values[0]
        np.testing.assert_allclose(moved, np.tile([1.0, -2.0], (6, 1)), atol=1e-12)
        with pytest.raises(ScenarioError, match=r"law.velocity: required field is missing"):
            _built(HEXAGON.replace('name = "distance_gradient"\ngain = 1.0', 'name = "test_drift"'))
    finally:
        LAWS.unregister("test_drift")


def test_compose_is_the_scenario_path_from_python(gradient):
    built = _built(HEXAGON)
    from formationkit.control import FormationSpec, InitialState

    sc = load_scenario(HEXAGON, "hexagon.toml")
    problem = FormationProblem(
        FormationSpec(tuple(map(tuple, sc.formation.edges)), np.asarray(sc.formation.shape)),
        None,
        InitialState(np.asarray(sc.initial.positions)),
    )
    loop, state0 = compose("distance_gradient", problem, {"gain": 1.0})
    a = simulate(loop, state0, 2.0, 0.01).to_dataset()
    b = simulate(built.loop, built.state0, 2.0, 0.01).to_dataset()
    np.testing.assert_array_equal(a["position"].values, b["position"].values)
    with pytest.raises(FormationError) as info:
        compose("distance_gradient", problem, {"gain": -1.0})
    assert info.value.field == "law.gain" and "must be > 0, got -1.0" in str(info.value)


def test_a_sensing_graph_that_misses_a_chain_edge_is_refused_naming_both_agents():
    from formationkit.scenarios import resolve

    source, text = resolve("fig3.6")
    edges = "[[1, 2], [2, 1], [3, 1], [1, 3], [4, 2], [2, 4], [4, 3], [5, 3], [5, 4]]"
    sc = load_scenario(text, source, [f"sensing.edges={edges}"])
    with pytest.raises(ScenarioError) as info:
        build(sc, source)
    assert str(info.value) == (
        "fig3.6: sensing.edges: agent 3 must sense its chain leader 2, but (3, 2) is not a "
        "sensing edge"
    )


class TestPluginFiles:
    def test_missing_and_non_python_files_are_named(self, tmp_path):
        with pytest.raises(FormationError, match=r"--plugin .*nope.py: no such file"):
            load_plugin(tmp_path / "nope.py")
        (tmp_path / "law.txt").write_text("x = 1\n")
        with pytest.raises(FormationError, match=r"expected a Python file ending in .py"):
            load_plugin(tmp_path / "law.txt")

    def test_an_error_in_the_file_is_one_line_with_its_line(self, tmp_path):
        bad = tmp_path / "bad.py"
        bad.write_text("import formationkit\n\n\nraise RuntimeError('no gains given')\n")
        with pytest.raises(FormationError) as info:
            load_plugin(bad)
        assert str(info.value) == f"--plugin {bad}, line 4: RuntimeError: no gains given"
        broken = tmp_path / "broken.py"
        broken.write_text("def law(:\n    pass\n")
        with pytest.raises(FormationError, match=r"broken.py, line 1: SyntaxError"):
            load_plugin(broken)

    def test_a_file_loads_once(self, tmp_path):
        counter = tmp_path / "count.py"
        counter.write_text(
            textwrap.dedent(
                """
                import builtins
                loads = getattr(builtins, "formationkit_test_loads", 0)
                builtins.formationkit_test_loads = loads + 1
                """
            )
        )
        import builtins

        first = load_plugin(counter)
        assert load_plugin(counter) is first and builtins.formationkit_test_loads == 1
        del builtins.formationkit_test_loads


def test_a_law_that_measures_what_the_plant_lacks_is_refused_naming_both(gradient):
    class Damped(gradient):
        """The gradient law with damping -c v_i: it needs a velocity to measure."""

        name = "test_damped_gradient"
        measurements = ("relative_position", "own_velocity")

        def command(self, t, y, z):
            return super().command(t, y, z) - 0.5 * y.own_velocity

    fk.register_law(Damped)
    try:
        text = HEXAGON.replace('"distance_gradient"', '"test_damped_gradient"')
        with pytest.raises(ScenarioError) as info:
            _built(text)
        assert str(info.value) == (
            "hexagon.toml: plant.model: the law measures own_velocity, but the plant has no "
            "velocity state"
        )
        # through the velocity-tracking adapter the double integrator has one to measure
        built = _built(text.replace("[law]", '[plant]\nmodel = "double_integrator"\n\n[law]'))
        assert "own_velocity" in built.loop.sensor.kinds
    finally:
        LAWS.unregister("test_damped_gradient")


class TestMeasurementKinds:
    def test_builtin_kinds_come_from_entry_points_in_plan_order(self):
        from formationkit.measurements import in_plan_order
        from formationkit.registry import MEASUREMENTS

        builtin = ["own_position", "own_velocity", "relative_position", "distance"]
        builtin += ["neighbour_velocity", "station_range", "station_range_slope"]
        assert set(builtin) <= set(MEASUREMENTS.names())
        assert list(in_plan_order(reversed(builtin))) == builtin  # by each kind's order

    def test_a_kind_with_rows_of_nothing_known_is_refused(self):
        from formationkit.measurements import Measurement

        class Sideways(Measurement):
            name = "test_sideways"
            rows = "pixel"
            vector = False
            order = 100
            units = "1"
            long_name = "a row per pixel"

            @classmethod
            def measure(cls, t, x, sensor, index):
                return jnp.zeros(1)

        with pytest.raises(FormationError, match=r"Sideways.rows must be one of .*got 'pixel'"):
            fk.register_measurement(Sideways)
        with pytest.raises(FormationError, match="unknown measurement 'test_sideways'"):
            from formationkit.sensing import Sensor

            Sensor(2, [(1, 2)], kinds=("test_sideways",))

    def test_a_users_kind_is_made_on_the_rows_a_law_reads_with_noise(self):
        from formationkit.sensing import Sensor

        module = load_plugin(ROOT / "examples" / "sensor" / "bearing.py")
        assert module.Bearing.name == "bearing"
        sensor = Sensor(3, [(1, 2), (2, 3), (3, 1)], kinds=("bearing",), noise={"bearing": 0.5})
        x = {"position": jnp.array([[0.0, 0.0], [2.0, 0.0], [2.0, 3.0]])}
        y = sensor.observe(0.0, x)
        np.testing.assert_allclose(y["bearing"], [[1, 0], [0, 1], [-0.5547, -0.83205]], atol=1e-5)
        assert sensor.noise_shapes(2) == {"bearing": (3, 2)}  # a vector kind: (rows, dim)
        noisy = sensor.measure(0.0, x, jax.random.PRNGKey(0))
        assert 0.01 < float(np.abs(noisy["bearing"] - y["bearing"]).max()) < 3.0
        np.testing.assert_array_equal(sensor.measurers("bearing"), [0, 1, 2])


def test_a_figure_the_run_cannot_draw_is_refused_before_anything_is_written(tmp_path):
    from formationkit.runner import run_scenario

    out = tmp_path / "out"
    with pytest.raises(ScenarioError) as info:
        run_scenario("ch3-virtual-leader", out, ['outputs.figures=["paths", "zeta"]'])
    assert str(info.value) == (
        "ch3-virtual-leader: outputs.figures[1]: figure 'zeta' needs 'zeta', which this run "
        "does not record"
    )
    assert not out.exists()
