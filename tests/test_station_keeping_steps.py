"""The shipped fixed step of the chapter-5 scenarios against an adaptive reference.

The reference is diffrax (Tsit5, rtol 1e-10) on the covariance form (5.14)-(5.15) as
printed, with the resets of (5.16) and the switches of the bound (5.15) located as events.
The shipped setting of the planar cases is RK4 at dt = 0.001 on the information form. Over
Case 1's first 50 s (the transient and the approach) the largest position gap is measured at
three steps, with the order it implies. ``ch5-3d`` ships the adaptive method itself (its bound
switches thousands of times); its setting is checked against the tighter reference.
examples/ch5_step_study.py gives the table for every scenario.
"""

from __future__ import annotations

import tomllib
from pathlib import Path

import numpy as np
import pytest

from formationkit.sim import Adaptive, simulate
from tests.test_station_keeping import built

T = 50.0
MONTE_CARLO = Path(__file__).resolve().parents[1] / "examples" / "sweeps" / "ch5-monte-carlo.toml"


@pytest.fixture(scope="module")
def reference():
    b = built("fig5.4", "law.form=covariance", f"simulation.duration={T}")
    return simulate(b.loop, b.state0, T, 1e-4, save_dt=0.1, solver=Adaptive(rtol=1e-10, atol=1e-12))


@pytest.mark.slow
def test_the_shipped_step_agrees_with_the_adaptive_reference(reference):
    b = built("fig5.4", f"simulation.duration={T}")
    assert b.run_kwargs["dt"] == 1e-3  # the shipped setting
    gaps = {}
    for dt in (2e-3, 1e-3, 5e-4):
        run = simulate(b.loop, b.state0, T, dt, save_dt=0.1)
        gaps[dt] = {
            name: float(np.abs(run[name] - reference[name]).max())
            for name in ("position", "tracking_error", "station_estimate", "p_hat_A")
        }
    print("largest gaps to the adaptive reference:", gaps)
    # measured here: 0.055, 0.010, 0.0035 m in position
    assert gaps[1e-3]["position"] < 0.02
    assert gaps[1e-3]["tracking_error"] < 0.02
    assert gaps[1e-3]["station_estimate"] < 0.04
    order = np.log2(gaps[2e-3]["position"] / gaps[5e-4]["position"]) / 2
    assert order > 1.5, order  # the bound switches (5.15), so not RK4's 4
    assert reference["resets"][-1, 0] == 0  # Case 1 never resets (5.16) in continuous time
    # the located jumps are the bound's switches (5.15): reached at t = 2.6 s, then held most
    # of the time
    assert reference.attrs["located_jumps"] >= 1
    assert 0.5 < reference["bound_held"].mean() < 1
    np.testing.assert_allclose(
        reference["tracking_error"][-1], run["tracking_error"][-1], atol=1e-3
    )


EXPONENTIAL_GAP = 0.06
"""The stated gap of the exponential method at the Monte Carlo's setting
(examples/sweeps/ch5-monte-carlo.toml) on Case 1: RK4's own at dt = 0.002 (0.055 m, early in
the run)."""


@pytest.mark.slow
def test_the_exponential_method_agrees_with_the_adaptive_reference(reference):
    from formationkit.sim import Exponential

    sweep = tomllib.loads(MONTE_CARLO.read_text())
    b = built("fig5.4", *sweep["set"], f"simulation.duration={T}")
    kwargs = {k: v for k, v in b.run_kwargs.items() if k != "seed"}
    assert isinstance(kwargs["solver"], Exponential) and kwargs["solver"].rtol > 0
    run = simulate(b.loop, b.state0, **kwargs)
    t_ref, t_run = np.asarray(reference.time), np.asarray(run.time)
    same = np.searchsorted(t_ref, t_run - 1e-9)
    np.testing.assert_allclose(t_ref[same], t_run, atol=1e-9)
    for name in ("position", "tracking_error", "p_hat_A"):
        gap = np.abs(np.asarray(run[name]) - np.asarray(reference[name])[same])
        assert gap.max() < EXPONENTIAL_GAP, (name, gap.max())
        assert gap[-1].max() < 5e-3, (name, gap[-1].max())


@pytest.mark.slow
def test_case_1_claims():
    """Theorem 5.4.1's convergence and Lemma 5.3.1's invariants on the whole 200 s of Case 1."""
    from formationkit.analysis import check_claims
    from formationkit.runner import run_scenario

    result = run_scenario("fig5.4")
    claims = check_claims("fig5.4", result.dataset, 10.0)
    assert len(claims) == 8
    assert all(c.holds for c in claims), [c.measured for c in claims if not c.holds]
    err = result.dataset["tracking_error"].values[:, 0]
    assert err[-1] < 0.05 and err[0] > 28


@pytest.mark.slow
def test_the_shipped_3d_setting_is_the_located_solution():
    """ch5-3d runs the adaptive method at rtol 1e-8 with the bound's switches located; over the
    first 20 s (the vehicle leaves station 1 at about 5.4 s, where the bound slides) it agrees
    with the reference at rtol 1e-10 in every plotted quantity."""
    T = 20.0
    b = built("ch5-3d", f"simulation.duration={T}")
    kwargs = {**b.run_kwargs, "t1": T}
    kwargs.pop("seed")
    assert kwargs["solver"] == Adaptive(rtol=1e-8, atol=1e-10)
    assert (kwargs["dt"], kwargs["save_dt"]) == (1e-4, 0.1)
    # the tolerances as NumPy scalars are inputs of the run's program, not constants of it:
    # the shipped run (its own values, unchanged) and the reference share one compile
    ship = kwargs["solver"]
    as_inputs = Adaptive(rtol=np.float64(ship.rtol), atol=np.float64(ship.atol), solver=ship.solver)
    shipped = simulate(b.loop, b.state0, **{**kwargs, "solver": as_inputs})
    tight = simulate(
        b.loop,
        b.state0,
        T,
        1e-4,
        save_dt=0.1,
        solver=Adaptive(rtol=np.float64(1e-10), atol=np.float64(1e-12)),
    )
    assert tight.attrs["located_jumps"] > 1000  # the sliding of the bound (5.15)
    for name in ("position", "tracking_error", "p_hat_A", "e_hat", "p_hat_N"):
        gap = float(np.abs(shipped[name] - tight[name]).max())
        assert gap < 1e-3, (name, gap)  # measured: 5e-5 over 200 s
