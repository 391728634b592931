"""Units and descriptions of recorded variables: every built-in scenario's are in the table."""

from __future__ import annotations

import re

import equinox as eqx
import numpy as np
import pytest

from formationkit.dynamics import DoubleIntegrator, SingleIntegrator, Unicycle
from formationkit.dynamics.brunovsky import Brunovsky
from formationkit.scenarios import builtin_names, load_scenario, resolve
from formationkit.sim.variables import ERRORS, VARIABLES, annotate, describe, plant_units

UNIT = re.compile(r"^(1|(m|s|rad)(\^-?\d)?( (m|s|rad)(\^-?\d)?)*(/s(\^\d)?)?)$")


def test_every_entry_has_si_units_and_a_one_line_description():
    for name, (units, description) in VARIABLES.items():
        for part in units.split(", "):
            assert UNIT.match(part), (name, units)
        assert description and "\n" not in description and len(description) <= 120, name
    assert set(ERRORS) <= set(VARIABLES)


def test_chain_states_of_any_order_have_units():
    assert describe("x3")[0] == "m/s^2"
    assert describe("x9")[0] == "m/s^8"
    assert describe("x2") is None and describe("nonsense") is None


@pytest.mark.parametrize(
    "plant,control",
    [
        (SingleIntegrator(2), "m/s"),  # p' = u (2.1)
        (DoubleIntegrator(2), "m/s^2"),  # v' = u (2.2)
        (Unicycle(2), "m/s, rad/s"),  # u = [v, omega] (2.3)-(2.5)
        (Brunovsky(2, order=3), "m/s^3"),  # x_3' = alpha + beta u (4.22)
    ],
)
def test_plant_units_give_the_input_its_units(plant, control):
    units = plant_units(plant)
    assert units["control"] == control
    if isinstance(plant, Brunovsky):
        assert units["theta_hat"] == "m/s^3, 1"  # [alpha_hat_j (m/s^r), beta_hat_j (1)]
        assert units["prediction_error"] == "m/s^3"


def test_annotate_overrides_by_name_and_leaves_unknown_variables():
    import xarray as xr

    ds = xr.Dataset(
        {"control": (("time",), np.zeros(2)), "mine": (("time",), np.zeros(2))},
        coords={"time": [0.0, 1.0]},
    )
    annotate(ds, {"control": "m/s^2"})
    assert ds["control"].attrs["units"] == "m/s^2"
    assert ds["control"].attrs["long_name"] == VARIABLES["control"][1]
    assert ds["time"].attrs["units"] == "s"
    assert "units" not in ds["mine"].attrs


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
    missing = [v for v in ds.data_vars if describe(str(v)) is None]
    assert not missing, f"{name}: no entry in VARIABLES for {missing}"
    for v in ds.data_vars:
        assert ds[v].attrs["units"] and ds[v].attrs["long_name"], (name, v)
    assert ds["position"].attrs["units"] == "m"
    assert ds["control"].attrs["units"] == plant_units(loop.plant)["control"]
