"""Adaptive virtual-leader formation control, thesis section 4.4.1 (Theorem 4.3.1, Corollary 4.4.1).

The thesis's section 4.5 example: three agents, r = 2, m = 3, its beta, alpha_hat(0),
beta_hat(0), initial positions, p_v*(t) and c1 = 15, c0 = 25. Where the thesis is silent
the values are formationkit's choice, stated here: lambda_filt = 5; observer poles five
times the controller's; mu = 3, P0 = 10 I (the fastest of the values tried in
tests/test_estimation.py); projection bounds M1 = [0.7, 1.2, 0.6], M2 = [0.34, 0.55, 0.28]
(the true beta and beta_hat(0) lie inside, (m - 1) M2 < M1 so every beta_hat in S is
nonsingular); agents start at rest.
"""

from __future__ import annotations

import numpy as np
import pytest
from pydantic import ValidationError
from scipy import signal

import formationkit  # noqa: F401  (float64)
from formationkit.control.adaptive import AdaptiveVirtualLeaderLaw
from formationkit.dynamics.brunovsky import Brunovsky
from formationkit.errors import FormationError
from formationkit.estimation import BetaRowSet
from formationkit.references import Reference, stack, virtual_leader
from formationkit.sensing import Sensor
from formationkit.sim import ClosedLoop, check_locality, simulate

BETA = np.array([[0.8, 0.1, 0.3], [0.03, 2.0, 0.5], [0.08, 0.2, 1.0]])
ALPHA_HAT0 = np.array([0.09, 0.18, 0.17])
BETA_HAT0 = np.array([[0.9, 0.15, 0.25], [0.02, 2.2, 0.5], [0.1, 0.17, 1.1]])
P_START = np.array([[9.0, 5.0, 0.0], [1.0, 5.0, 0.0], [3.0, 8.0, 0.0]])
P_V = ["5.05 + 0.3*t - 0.05*cos(2*t)", "8.8 - 3.8*cos(0.5*t)", "1 - cos(0.5*t)"]
PROJECTION = BetaRowSet(np.ones(3), [0.7, 1.2, 0.6], [0.34, 0.55, 0.28])


THESIS_PARAMS = dict(
    c=[25.0, 15.0],  # c0 = 25, c1 = 15 (section 4.5)
    alpha_hat0=ALPHA_HAT0.tolist(),
    beta_hat0=BETA_HAT0.tolist(),
    M1=[0.7, 1.2, 0.6],
    M2=[0.34, 0.55, 0.28],
)
"""The section 4.5 example's [law] values: the thesis's gains and estimates, PROJECTION's S."""


def build(alpha, leader=P_V, beta=BETA, **values):
    """The law made in Python from its Params (THESIS_PARAMS updated by ``values``)."""
    pv = Reference.from_strings(leader)
    offsets = P_START - np.asarray(pv(0.0))  # the start is the desired configuration
    references = stack([virtual_leader(pv, o) for o in offsets])
    sensor = Sensor(3, [], own_position=True, relative_position=False, distance=False)
    params = AdaptiveVirtualLeaderLaw.Params(**{**THESIS_PARAMS, **values})
    law = AdaptiveVirtualLeaderLaw(sensor, references, 2, params)
    plant = Brunovsky(3, order=2, dim=3, alpha=alpha, beta=beta)
    loop = ClosedLoop(plant, sensor, law, reference=references, tracked_agents=(1, 2, 3))
    return loop, loop.initial_state(plant.initial_state(P_START))


def test_each_agent_reads_only_itself_command_and_estimator():
    loop, state = build(["0.1", "0.2", "0.2"])
    report = check_locality(loop, state, t=0.5)
    assert report["dependencies"] == {1: [1], 2: [2], 3: [3]}


def excitation(ds, lam=5.0):
    """lambda_min of the mean of phi phi^T / psi^2 over the second half of the run, per agent.

    phi = F[[1, u^T]^T] (4.8) is rebuilt from the recorded inputs with scipy's lsim of
    lambda^2 / (s + lambda)^2, independently of formationkit's filters; a positive value
    is the persistent excitation of Lemma 4.3.1 (iv) over that window.
    """
    t, u = ds["time"].values, ds["control"].values
    filt = signal.lti([lam**2], [1.0, 2 * lam, lam**2])
    late = t >= t[-1] / 2
    levels = []
    for i in range(u.shape[1]):
        w = np.concatenate([np.ones((t.size, 1)), u[:, i, :]], axis=1)
        phi = np.stack([signal.lsim(filt, w[:, k], t)[1] for k in range(w.shape[1])], axis=1)
        psi2 = 1.0 + np.sum(phi**2, axis=1)
        gram = np.mean(phi[late, :, None] * phi[late, None, :] / psi2[late, None, None], axis=0)
        levels.append(np.linalg.eigvalsh(gram)[0])
    return np.array(levels)


def theta_star(alpha):
    return np.broadcast_to(np.concatenate([np.asarray(alpha)[:, None], BETA], axis=1), (3, 3, 4))


@pytest.mark.slow
def test_lemma_4_3_1_iv_a_persistently_exciting_reference_makes_theta_hat_converge():
    # Three sinusoids of distinct frequencies per axis make [1, u^T] rich in four
    # directions; the thesis's p_v* moves y and z at the same frequency (not PE).
    rich = [
        "5 + 2*sin(0.7*t) + sin(1.9*t)",
        "5 + 2*cos(1.1*t) + sin(2.3*t)",
        "2*sin(1.3*t) + cos(0.5*t)",
    ]
    alpha = [0.1, 0.2, 0.2]
    loop, state = build([str(a) for a in alpha], leader=rich)
    ds = simulate(loop, state, 120.0, 0.002, save_dt=0.05).to_dataset()
    assert np.all(excitation(ds) > 0.05)  # measured 0.074
    error = np.abs(ds["theta_hat"].values - theta_star(alpha)).max(axis=(1, 2, 3))
    t = ds["time"].values
    # measured: 0.2 at t = 0, 4.1e-3 at 20 s, 1.2e-5 at 50 s, 2.3e-10 at 120 s
    assert error[0] == pytest.approx(0.2)
    assert error[-1] < 1e-7
    assert error[t >= 60].max() < 1e-3 * error[0]
    assert ds["tracking_error"].values[-1].max() < 1e-8


def test_with_the_true_parameters_certainty_equivalence_tracks_exactly():
    alpha = np.array([0.1, 0.2, 0.2])
    true = dict(alpha_hat0=alpha.tolist(), beta_hat0=BETA.tolist())  # inside S, off its edges
    loop, state = build([str(a) for a in alpha], mu=1e-12, P0=1e-12, **true)
    ds = simulate(loop, state, 10.0, 0.002, save_dt=0.1).to_dataset()
    assert np.abs(ds["prediction_error"].values).max() < 1e-10  # z = theta*^T phi (4.8)
    assert ds["tracking_error"].values[-1].max() < 1e-8  # E -> 0 at the rates of Delta, Delta_h


@pytest.mark.slow
def test_theorem_4_3_1_tracking_errors_and_prediction_error_go_to_zero():
    loop, state = build(["0.1", "0.2", "0.2"])
    ds = simulate(loop, state, 240.0, 0.002, save_dt=0.1).to_dataset()
    t = ds["time"].values
    track = ds["tracking_error"].values.max(axis=1)
    pred = np.abs(ds["prediction_error"].values).max(axis=(1, 2))  # |theta_tilde^T phi|
    # measured: final tracking 6.2e-6, below 1e-3 from t = 118.5 s; prediction error 0.0155
    # near 30 s, 5.0e-4 at 240 s
    assert track[-1] < 1e-4
    below = np.flatnonzero(track > 1e-3)
    assert t[below[-1] + 1] < 200.0
    assert pred[t >= 200].max() < 0.1 * pred[(t > 0) & (t <= 60)].max()
    assert pred[-1] < 1e-3
    # theta_hat need not converge: the thesis's p_v* is not persistently exciting
    assert np.all(excitation(ds) < 1e-6)  # measured 1.0e-10
    theta_gap = np.abs(ds["theta_hat"].values[-1] - theta_star([0.1, 0.2, 0.2])).max()
    assert theta_gap > 0.05  # measured 0.092
    # projection: beta_hat stays in S at every record, |det| above the Ostrowski bound
    beta_hat = ds["theta_hat"].values[..., 1:]
    assert np.all(np.asarray(PROJECTION.contains(beta_hat)))
    min_det = np.abs(ds["det_beta_hat"].values).min()
    assert min_det >= float(PROJECTION.det_bound())
    assert min_det > 1.0  # measured 1.67


def test_bad_input():
    """A zero diagonal of beta_hat0 is refused by the Params; beta_hat(0) outside S and c
    not of r coefficients by the constructor, which can see them against S and r."""
    singular = np.zeros((3, 3)).tolist()
    with pytest.raises(ValidationError, match=r"\[1, 1\] = 0 must be nonzero") as err:
        AdaptiveVirtualLeaderLaw.Params(**{**THESIS_PARAMS, "beta_hat0": singular})
    assert err.value.errors()[0]["loc"] == ("beta_hat0",)
    outside = BETA_HAT0.copy()
    outside[0, 0] = 0.5  # beta_hat_11 = 0.5 < M_1,1 = 0.7
    with pytest.raises(
        FormationError, match=r"agent 1: entry \[1, 1\] = 0.5 is outside \[0.7"
    ) as err:
        build(["0.1", "0.2", "0.2"], beta_hat0=outside.tolist())
    assert err.value.field == "law.beta_hat0"
    sensor = Sensor(3, [], own_position=True, relative_position=False, distance=False)
    params = AdaptiveVirtualLeaderLaw.Params(**THESIS_PARAMS)
    with pytest.raises(FormationError, match=r"need r = 3 coefficients c_0..c_2, got 2") as err:
        AdaptiveVirtualLeaderLaw(sensor, None, 3, params)
    assert err.value.field == "law.c"


@pytest.mark.parametrize(
    ("values", "field", "words"),
    [
        ({"c": [10.0, 1.0, 1.0]}, "c", "Delta(s) = s^3 + 1 s^2 + 1 s + 10 is not Hurwitz"),
        ({"beta_hat0": [[0.9, 0.15], [0.02, 2.2], [0.1, 0.17]]}, "beta_hat0", "square"),
        ({"alpha_hat0": [0.09, 0.18]}, "beta_hat0", "one row per entry of alpha_hat0 (2)"),
        ({"resetting": "P0", "mu": 3.0, "P0": 1.0}, "P0", "lambda_min(P0) = 1 < mu = 3.0"),
        ({"observer_speedup": 1.0}, "observer_speedup", "greater than 1"),
    ],
)
def test_the_params_refuse_what_is_wrong_alone(values, field, words):
    """What needs neither the plant nor the sensor is refused by the Params, naming the field
    (the scenario path: tests/test_adaptive_bad_input.py)."""
    with pytest.raises(ValidationError) as err:
        AdaptiveVirtualLeaderLaw.Params(**{**THESIS_PARAMS, **values})
    first = err.value.errors()[0]
    assert first["loc"][0] == field
    assert words in first["msg"], first["msg"]


def composed(beta=BETA, **params):
    """The loop a scenario composes for the section 4.5 example (offsets: the start)."""
    from formationkit.control.problems import FormationProblem
    from formationkit.control.setup import FormationSpec, InitialState, LeaderMotion
    from formationkit.scenarios.build import compose

    pv = Reference.from_strings(P_V)
    spec = FormationSpec(((2, 1), (3, 1), (3, 2)), P_START)
    values = {**THESIS_PARAMS, "offsets": (P_START - np.asarray(pv(0.0))).tolist(), **params}
    plant = Brunovsky(3, order=2, dim=3, alpha=["0.1", "0.2", "0.2"], beta=beta)
    problem = FormationProblem(spec, LeaderMotion(pv), InitialState(P_START))
    return compose(
        AdaptiveVirtualLeaderLaw, problem, AdaptiveVirtualLeaderLaw.Params(**values), plant
    )


def test_the_composed_loop_is_the_hand_built_one():
    loop, state = composed()
    hand, hand_state = build(["0.1", "0.2", "0.2"])
    assert loop.law.order == 2 and loop.tracked_agents == (1, 2, 3)
    # over the 10 s of the certainty-equivalence test above: the hand-built loop's program is
    # its (the parameters are inputs), so only the composed loop compiles here
    a = simulate(loop, state, 10.0, 0.002, save_dt=0.1).to_dataset()
    b = simulate(hand, hand_state, 10.0, 0.002, save_dt=0.1).to_dataset()
    for name in ("position", "velocity", "theta_hat", "tracking_error", "prediction_error"):
        np.testing.assert_array_equal(a[name].values, b[name].values, err_msg=name)


def test_composed_refuses_settings_that_do_not_fit_the_plant():
    wrong_sign = BETA.copy()
    wrong_sign[2, 2] = -1.0  # row 3 still dominant, but beta_hat0's diagonal is positive
    with pytest.raises(FormationError, match=r"agent 1: beta_33 = -1 has not the sign") as err:
        composed(beta=wrong_sign)
    assert err.value.field == "plant.beta"
    with pytest.raises(FormationError, match=r"need r = 2 coefficients") as err:
        composed(c=[25.0, 15.0, 5.0])
    assert err.value.field == "law.c"
    with pytest.raises(FormationError, match=r"need \(3, 3\)") as err:
        composed(offsets=[[0.0, 0.0, 0.0]])
    assert err.value.field == "law.offsets"


@pytest.mark.slow
def test_fig42_scenario_runs_and_reports_its_claims(tmp_path):
    from formationkit.analysis import check_claims
    from formationkit.runner import run_scenario

    result = run_scenario("fig4.2", tmp_path / "out")
    names = sorted(p.name for p in result.files)
    assert names == [
        "parameter_error.png",
        "paths.png",
        "prediction_error.png",
        "result.nc",
        "tracking_error.png",
    ]
    ds = result.dataset
    assert ds["theta_hat"].dims == ("time", "agent", "axis", "parameter")
    assert list(ds["axis"].values) == ["x", "y", "z"]
    claims = check_claims("fig4.2", ds, 10.0)
    # with the thesis's slowly varying alpha_i(t) the errors stay near 1e-3 over 60 s:
    # the two convergence claims are reported as not holding (a finding), projection holds
    assert [c.holds for c in claims] == [False, False, True]
    assert "not below 0.001 at the end" in claims[0].measured
    assert ds.attrs["min_abs_det_beta_hat"] == pytest.approx(
        np.abs(ds["det_beta_hat"].values).min()
    )
    assert ds.attrs["min_abs_det_beta_hat"] > float(PROJECTION.det_bound())
    track = ds["tracking_error"].values
    assert 1e-4 < track[-1].max() < 1e-2
    # theta* is the plant's truth: alpha_i(t) of section 4.5 in closed form, and beta
    t = ds["time"].values
    theta_star = ds["theta_star"].values  # (T, N, m, m + 1)
    alpha = np.stack([0.1 * np.cos(0.1 * t), 0.2 * np.cos(0.05 * t), 0.2 * np.cos(0.05 * t)], 1)
    np.testing.assert_allclose(theta_star[..., 0], np.broadcast_to(alpha[:, None], (t.size, 3, 3)))
    np.testing.assert_array_equal(theta_star[..., 1:], np.broadcast_to(BETA, (t.size, 3, 3, 3)))
    gap = np.abs(ds["theta_hat"].values - theta_star).max(axis=(2, 3))
    np.testing.assert_allclose(ds["parameter_error"].values, gap)


@pytest.mark.slow
def test_ch4_pe_scenario_shows_lemma_4_3_1_iv_in_the_report(tmp_path):
    from formationkit.analysis import check_claims
    from formationkit.runner import run_scenario

    result = run_scenario("ch4-pe", tmp_path / "out")
    ds = result.dataset
    assert (tmp_path / "out" / "parameter_error.png").stat().st_size > 1000
    theta_star = np.concatenate([[[0.1], [0.2], [0.2]], BETA], axis=1)
    np.testing.assert_array_equal(
        ds["theta_star"].values[-1], np.broadcast_to(theta_star, (3, 3, 4))
    )
    claims = check_claims("ch4-pe", ds, 10.0)
    assert [c.holds for c in claims] == [True, True, True]
    # the same run as the test with the rich reference above, from the scenario file
    final = np.abs(ds["theta_hat"].values[-1] - theta_star).max()
    assert final < 1e-7  # measured 2.3e-10
    assert np.all(excitation(ds) > 0.05)
