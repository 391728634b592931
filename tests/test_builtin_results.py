"""Every built-in scenario records what it recorded before the law/plant/sensor contract.

``tests/data/builtin_results/NAME.npz`` was written by ``tests/data/make_builtin_results.py``
at the commit in ``tests/data/builtin_results/SOURCE``, before laws, plants and sensors
became registered parts composed by the scenario. Each built-in is run again with the
current code and every variable recorded then must be recorded now, with the same dims
and shape, equal at 12 records spread over the run and in its sum of abs over all
records, to 1e-10 (:data:`TOLERANCE`).

The chapter-5 records were written again at that commit under jax 0.10.1 when the project
left jax 0.10.2 (a CPU miscompilation): the two XLAs round the least-squares estimator's
sums differently, which its stiff transient amplifies to 2e-7; every other record was equal
to 1e-12 under both. The eight planar chapter-5 records solved by RK4 (fig5.4 to fig5.14,
ch5-case5-sd, ch5-case6-sd) were written at that commit again when formationkit began to set
XLA:CPU's small-loop threshold on import (``formationkit.SMALL_LOOP_BYTES``): compiling the
loop whole orders some of the estimator's sums differently, which moved those records by up
to 2.2e-9 (fig5.14's lambda_min(P)); every other record stayed within 1e-10.

The built-ins solved by the adaptive method (``ch5-3d``, ``ch5-five-vehicles``) are held to
:data:`ADAPTIVE_TOLERANCE` instead: their records were written by diffrax solves restarted at
each located jump, and the method now takes diffrax's steps in one loop of its own
(formationkit.sim.adaptive), whose steps after each of the thousands of jumps differ. Measured:
3.2e-5 (3D) and 2.7e-4 (five vehicles) in the control, which the sliding of the bound (5.15)
makes discontinuous, 1.6e-7 and 8.5e-7 m in ranges and tracking errors. Their agreement with
the rtol-1e-10 reference is what is checked, in
tests/test_station_keeping_steps.py::test_the_shipped_3d_setting_is_the_located_solution.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from formationkit.scenarios import builtin_names

HERE = Path(__file__).parent / "data" / "builtin_results"
TOLERANCE = 1e-10
"""Records were written on one CPU (an Intel Xeon), where every record was equal to 1e-12;
XLA's code for another rounds differently: on an AMD EPYC, fig4.5's control differs by
8.7e-12 and its prediction error by 2.8e-12."""
ADAPTIVE_TOLERANCE = 1e-3
"""The tolerance of a record made by the adaptive method: the 1e-3 its shipped setting is
held to against the rtol-1e-10 reference."""
ADDED_SINCE = {
    "ch3-unicycles",
    "ch3-crazyflies",
    "ch3-crazyflies-3d",
    "ch4-crazyflies",
    "ch5-crazyflie",
}
"""Built-ins written after the record (they have no earlier result to equal)."""
RECORDED = sorted(p.stem for p in HERE.glob("*.npz"))


def test_every_builtin_has_a_record():
    assert sorted(RECORDED) == sorted(set(builtin_names()) - ADDED_SINCE)
    assert ADDED_SINCE <= set(builtin_names())


@pytest.mark.slow
@pytest.mark.parametrize("name", RECORDED)
def test_builtin_result_unchanged(name):
    from formationkit.runner import run_scenario
    from tests.data.make_builtin_results import digest

    with np.load(HERE / f"{name}.npz") as stored:
        before = {k: stored[k] for k in stored.files}
    ds = run_scenario(name).dataset
    now = digest(ds)
    tolerance = ADAPTIVE_TOLERANCE if ds.attrs["integrator"] == "adaptive" else TOLERANCE
    dims_before = json.loads(str(before["dims"]))
    dims_now = json.loads(str(now["dims"]))
    for var, dims in dims_before.items():
        assert var in dims_now, f"{name}: {var} is no longer recorded"
        assert dims_now[var] == dims, f"{name}: {var} dims {dims_now[var]} != {dims}"
        assert tuple(now[f"{var}.shape"]) == tuple(before[f"{var}.shape"]), var
        np.testing.assert_allclose(
            now[f"{var}.records"],
            before[f"{var}.records"],
            rtol=0,
            atol=tolerance,
            err_msg=f"{name}: {var}",
            equal_nan=True,
        )
        scale = max(1.0, float(before[f"{var}.abs_sum"]))
        assert abs(float(now[f"{var}.abs_sum"]) - float(before[f"{var}.abs_sum"])) <= (
            tolerance * scale
        ), f"{name}: sum of abs({var})"
    np.testing.assert_array_equal(now["time"], before["time"])
