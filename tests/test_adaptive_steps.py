"""Step size of the chapter-4 scenarios: fixed-step RK4 against diffrax, and a convergence study.

`fig4.2` and `fig4.5` run RK4 with dt = 0.002 s, a value the thesis does not give.
Two checks justify it, over the first 20 s (the transient, where the estimates move most):

* With covariance resetting off (``law.resetting = "none"``) the closed loop
  (plant, filters (4.8), least squares (4.9)-(4.10), observer (4.19)) is a smooth
  ODE. RK4 converges to diffrax's Tsit5 (rtol 1e-11) at fourth order, and at
  dt = 0.002 agrees with it to 1e-7 in every position (measured: 5.6e-11 in
  fig4.2, 3.6e-9 in fig4.5).
* With the thesis's resetting rule (P = mu I whenever lambda_min(P) < mu, applied
  at the end of every step, where it fires on nearly every step) the result
  converges only at first order: the reset is a jump at the step ends. In fig4.2
  the gap between runs at dt and dt / 2 halves with each halving (8.8e-6, 4.2e-6,
  2.1e-6, 1.0e-6 from dt = 0.008); in fig4.5 it falls irregularly (2.3e-4, 1.1e-4,
  4.5e-5, 7.8e-5). The shipped dt = 0.002 is within 2e-4 of dt = 0.0005 in every
  position (measured: 3.1e-6 in fig4.2, 1.1e-4 in fig4.5), far below the
  distances the figures show.
"""

from __future__ import annotations

import numpy as np
import pytest

import formationkit  # noqa: F401  (float64)
from formationkit.scenarios import resolve
from formationkit.scenarios.build import build
from formationkit.scenarios.schema import load_scenario
from formationkit.sim import simulate

DURATION = 20.0


def run(name, *overrides):
    source, text = resolve(name)
    settings = [f"simulation.duration={DURATION}", "simulation.save_dt=0.04", *overrides]
    built = build(load_scenario(text, source, settings), source)
    return simulate(built.loop, built.state0, **built.run_kwargs).to_dataset()


def max_position_gap(a, b):
    return float(np.abs(a["position"].values - b["position"].values).max())


SMOOTH = "law.resetting=none"


@pytest.fixture(scope="module")
def smooth_reference():
    """``reference(name)``: diffrax's run of the smooth loop (Tsit5, rtol 1e-11), made once a
    scenario for the tests below (its compile is most of a test's time)."""
    made = {}

    def reference(name):
        if name not in made:
            made[name] = run(
                name,
                SMOOTH,
                "simulation.method=adaptive",
                "simulation.rtol=1e-11",
                "simulation.atol=1e-12",
            )
        return made[name]

    return reference


@pytest.mark.slow
@pytest.mark.parametrize("name", ["fig4.2", "fig4.5"])
def test_without_resetting_rk4_converges_to_the_adaptive_solver_at_fourth_order(
    name, smooth_reference
):
    reference = smooth_reference(name)
    assert reference.attrs["integrator"] == "adaptive"
    runs = {dt: run(name, SMOOTH, f"simulation.dt={dt}") for dt in (0.008, 0.004, 0.002)}
    gaps = [max_position_gap(r, reference) for r in runs.values()]
    ratios = np.array(gaps[:-1]) / np.array(gaps[1:])
    assert np.all(ratios > 12.0), (gaps, ratios)  # 2^4 = 16 for a fourth-order method
    assert gaps[-1] < 1e-7, gaps
    # the estimates agree as well as the positions
    rk4 = runs[0.002]
    assert np.abs(rk4["theta_hat"].values - reference["theta_hat"].values).max() < 1e-7


@pytest.mark.slow
@pytest.mark.parametrize("name", ["fig4.2", "fig4.5"])
def test_with_the_thesis_resetting_the_shipped_step_is_converged_to_first_order(name):
    runs = {dt: run(name, f"simulation.dt={dt}") for dt in (0.002, 0.001, 0.0005)}
    finest = runs[0.0005]
    gap_002 = max_position_gap(runs[0.002], finest)
    gap_001 = max_position_gap(runs[0.001], finest)
    assert gap_002 < 2e-4, gap_002
    assert gap_001 < gap_002  # closer to the finest as the step shrinks
    beta_hat = finest["theta_hat"].values[..., 1:]
    assert np.all(np.isfinite(beta_hat))


def test_the_adaptive_solver_refuses_the_resetting_law_and_accepts_the_smooth_one(
    smooth_reference,
):
    from formationkit.errors import FormationError

    with pytest.raises(FormationError, match="simulation.method"):
        run("fig4.5", "simulation.duration=0.2", "simulation.method=adaptive")
    # accepted: the reference above (compiling the adaptive run is what costs, not its length)
    assert smooth_reference("fig4.5").attrs["integrator"] == "adaptive"
