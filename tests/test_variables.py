"""Units and descriptions of recorded variables: declared by the loop, the plant and the law."""

from __future__ import annotations

import re

import equinox as eqx
import numpy as np
import pytest

from formationkit.dynamics import DoubleIntegrator, SingleIntegrator, Unicycle
from formationkit.dynamics.brunovsky import TRUTH, Brunovsky
from formationkit.errors import FormationError
from formationkit.registry import LAWS, PLANTS
from formationkit.scenarios import builtin_names, load_scenario, resolve
from formationkit.variables import LOOP_VARIABLES, Variable, annotate

UNIT = re.compile(r"^(1|(m|s|rad)(\^-?\d)?( (m|s|rad)(\^-?\d)?)*(/s(\^\d)?)?)$")


def _declared():
    """Every declaration of formationkit's own parts: (owner, name, Variable)."""
    from formationkit.analysis.stations import STATION_TRUTH

    out = [("loop", k, v) for k, v in LOOP_VARIABLES.items()]
    out += [("brunovsky truth", k, v) for k, v in TRUTH.items()]
    out += [("station truth", k, v) for k, v in STATION_TRUTH.items()]
    for law in LAWS.classes():
        out += [(law.name, k, v) for k, v in law.variables.items()]
    for plant in (SingleIntegrator(2), DoubleIntegrator(2), Unicycle(2), Brunovsky(2, order=4)):
        out += [(plant.name, k, v) for k, v in plant.variables().items()]
    return out


def test_every_declaration_has_si_units_and_a_one_line_description():
    declared = _declared()
    assert len(declared) > 60
    for owner, name, var in declared:
        units = var.units.replace("{input}", "m/s^2")
        for part in units.split(", "):
            assert UNIT.match(part), (owner, name, var.units)
        assert var.long_name and "\n" not in var.long_name and len(var.long_name) <= 120, name
        assert all(var.dims), (owner, name)  # () for one number per record


def test_one_name_has_one_unit_across_parts():
    """A name declared by two parts has the same units in both (dims may differ: a range to
    one target per vehicle, or to each station)."""
    seen = {}
    for owner, name, var in _declared():
        if name in seen:
            assert var.units == seen[name][1], (owner, seen[name][0], name)
        else:
            seen[name] = (owner, var.units)


def test_chain_states_of_any_order_have_units():
    names = Brunovsky(2, order=5).variables()
    assert names["x3"].units == "m/s^2" and names["x5"].units == "m/s^4"
    assert "x2" not in names and "x6" not in names and names["velocity"].units == "m/s"


@pytest.mark.parametrize(
    "plant,control",
    [
        (SingleIntegrator(2), "m/s"),  # p' = u (2.1)
        (DoubleIntegrator(2), "m/s^2"),  # v' = u (2.2)
        (Unicycle(2), "m/s, rad/s"),  # u = [v, omega] (2.3)-(2.5)
        (Brunovsky(2, order=3), "m/s^3"),  # x_3' = alpha + beta u (4.22)
    ],
)
def test_the_input_gives_control_and_the_estimates_their_units(plant, control):
    assert plant.input.units == control
    assert LOOP_VARIABLES["control"].with_input_units(plant.input.units).units == control
    if plant.input.kind == "derivative":
        theta = LAWS.get("adaptive_virtual_leader").variables["theta_hat"]
        assert theta.with_input_units(plant.input.units).units == f"{control}, 1"


def test_annotate_writes_declared_variables_and_leaves_the_rest():
    import xarray as xr

    ds = xr.Dataset(
        {"control": (("time",), np.zeros(2)), "mine": (("time",), np.zeros(2))},
        coords={"time": [0.0, 1.0]},
    )
    annotate(ds, {"control": Variable((), "m/s^2", "the input", error=True)})
    assert ds["control"].attrs == {"units": "m/s^2", "long_name": "the input", "kind": "error"}
    assert ds["time"].attrs["units"] == "s"
    assert "units" not in ds["mine"].attrs


def test_variable_refuses_malformed_declarations():
    with pytest.raises(FormationError, match="dims: must be non-empty names"):
        Variable(("agent", ""), "m", "x")
    with pytest.raises(FormationError, match="units, long_name: must be strings"):
        Variable(("agent",), None, "x")


def test_plants_registered_by_their_own_entry_points():
    assert set(PLANTS.names()) >= {
        "single_integrator",
        "double_integrator",
        "unicycle",
        "brunovsky",
    }
    for name in PLANTS.names():
        assert PLANTS.get(name).name == name


def _one_record_dataset(name: str):
    """The result of built-in ``name`` at t = 0, without simulating: record once, then the
    runner's additions (theta_star, the stations' truth)."""
    from formationkit.runner import with_derived
    from formationkit.scenarios.build import build
    from formationkit.sim.trajectory import Trajectory

    source, text = resolve(name)
    built = build(load_scenario(text, source), source)
    rec = eqx.filter_jit(lambda loop, state: loop.record_with(0.0, state, {}))(
        built.loop, built.state0
    )
    recs = {k: np.asarray(v)[None] for k, v in rec.items()}
    trajectory = Trajectory.from_records(built.loop, np.zeros(1), recs, {})
    return with_derived(trajectory.to_dataset(), built.loop), built.loop


@pytest.mark.slow  # builds all 23 scenarios (about 40 s)
@pytest.mark.parametrize("name", builtin_names())
def test_every_variable_of_every_builtin_scenario_has_units(name):
    ds, loop = _one_record_dataset(name)
    assert "position" in ds and "control" in ds
    for v in ds.data_vars:
        assert ds[v].attrs.get("units") and ds[v].attrs.get("long_name"), (name, v)
    assert ds["position"].attrs["units"] == "m"
    assert ds["control"].attrs["units"] == loop.plant.input.units


def test_a_law_that_records_an_undeclared_variable_is_refused():
    import jax.numpy as jnp

    from formationkit.sensing import Sensor
    from formationkit.sim import ClosedLoop, simulate
    from tests.laws import BareLaw

    class Loud(BareLaw):
        def __init__(self, n):
            self.n_agents = n

        def command(self, t, y, z):
            return jnp.zeros((self.n_agents, 2))

        def record(self, t, y, z):
            return {"secret": jnp.zeros(self.n_agents)}

    plant = SingleIntegrator(2)
    loop = ClosedLoop(plant, Sensor(2, [(1, 2)]), Loud(2))
    with pytest.raises(FormationError, match="records 'secret', which neither it nor its plant"):
        simulate(loop, loop.initial_state(plant.initial_state(jnp.zeros((2, 2)))), 0.1, 0.05)
