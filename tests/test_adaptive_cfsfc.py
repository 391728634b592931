"""Adaptive CFSFC, section 4.4.2, eq. (4.23) and Proposition 4.4.1, on the section 4.5 example.

Thesis values: three agents in the plane, r = m = 2 (the section writes p_i in R^3 but
gives m = 2 and planar positions: the plane is used), alpha_i, beta_i, the equilateral
start of side d* = 3, alpha_hat(0), beta_hat(0), v_c = [3, 3]. formationkit's choices:
flocking edges (2,1), (3,1), 2 <-> 3 (Fig. 3.4), the (3.5) gains, lambda_filt = 5,
mu = 3, P0 = 10 I, projection bounds M1 = [0.7, 1.0], M2 = [0.55, 0.6] (the true beta and
beta_hat(0) lie inside; M2 < M1 so every beta_hat in S is nonsingular), followers at rest.
"""

from __future__ import annotations

import numpy as np
import pytest

import formationkit  # noqa: F401  (float64)
from formationkit.control.adaptive_cfsfc import AdaptiveCFSFCLaw
from formationkit.control.cfsfc import CFSFCLaw
from formationkit.dynamics.brunovsky import Brunovsky
from formationkit.errors import FormationError
from formationkit.estimation import BetaRowSet
from formationkit.sensing import Sensor
from formationkit.sim import ClosedLoop, check_locality, simulate

BETA = np.array([[0.8, 0.5], [0.5, 1.5]])
P_START = np.array([[1.0, 0.0], [4.0, 0.0], [2.5, 1.5 * np.sqrt(3)]])
V_C = np.array([3.0, 3.0])
SHAPE_EDGES = [(1, 2), (1, 3), (2, 3)]
FLOCK = [(2, 1), (3, 1), (2, 3), (3, 2)]
PROJECTION = BetaRowSet(np.ones(2), [0.7, 1.0], [0.55, 0.6])
THESIS_ALPHA = ["0.1*cos(0.05*t)", "0.2*cos(0.01*t)"]


def build(
    alpha,
    beta_hat0=((0.75, 0.45), (0.02, 1.2)),
    alpha_hat0=(0.15, 0.27),
    beta=BETA,
    shape_gain=4.0,
    flocking_gain=1.0,
):
    sensing = sorted(
        set(FLOCK) | {(i, j) for i, j in SHAPE_EDGES} | {(j, i) for i, j in SHAPE_EDGES}
    )
    sensor = Sensor(
        3,
        sensing,
        own_position=True,
        own_velocity=True,
        relative_position=True,
        distance=False,
        neighbour_velocity=True,
    )
    cfsfc = CFSFCLaw(
        sensor,
        FLOCK,
        SHAPE_EDGES,
        [3.0, 3.0, 3.0],
        CFSFCLaw.Params(flocking_gain=flocking_gain, shape_gain=shape_gain),
    )
    params = AdaptiveCFSFCLaw.Params(
        filter_bandwidth=5.0,
        mu=3.0,
        P0=10.0,
        alpha_hat0=list(alpha_hat0),
        beta_hat0=[list(row) for row in beta_hat0],
        M1=[0.7, 1.0],  # PROJECTION's S
        M2=[0.55, 0.6],
    )
    law = AdaptiveCFSFCLaw(cfsfc, params)  # every agent starts there; the leader's is unused
    plant = Brunovsky(
        3, order=2, dim=2, alpha=[["0", "0"], alpha, alpha], beta=np.stack([np.eye(2), beta, beta])
    )
    loop = ClosedLoop(
        plant,
        sensor,
        law,
        constraint_edges=((2, 1), (3, 1), (3, 2)),
        desired_distance=np.array([3.0, 3.0, 3.0]),
    )
    v0 = np.zeros((3, 2))
    v0[0] = V_C  # the leader moves at v_c from the start
    return loop, loop.initial_state(plant.initial_state(P_START, velocity=v0))


def settle(t, x, level):
    above = np.flatnonzero(x >= level)
    return 0.0 if above.size == 0 else float(t[above[-1] + 1]) if above[-1] < len(t) - 1 else np.inf


def test_each_follower_reads_only_its_flocking_and_shape_neighbours():
    loop, state = build(THESIS_ALPHA)
    assert check_locality(loop, state, t=0.3)["dependencies"] == {
        1: [1],
        2: [1, 2, 3],
        3: [1, 2, 3],
    }


@pytest.mark.parametrize(
    "alpha,v_final,d_final",
    [
        (["0.1", "0.2"], 1e-9, 1e-9),  # measured 3.7e-12 and 1.5e-13 at 60 s
        (THESIS_ALPHA, 1e-3, 1e-4),  # measured 2.6e-4 and 2.8e-5 at 60 s
    ],
)
def test_proposition_4_4_1_velocities_to_v_c_and_distances_to_d_star(alpha, v_final, d_final):
    loop, state = build(alpha)
    ds = simulate(loop, state, 60.0, 0.002, save_dt=0.05).to_dataset()
    t = ds["time"].values
    v_err = np.linalg.norm(ds["velocity"].values[:, 1:] - V_C, axis=-1).max(axis=1)
    d_err = np.abs(ds["distance_error"].values).max(axis=1)
    assert v_err[0] == pytest.approx(np.linalg.norm(V_C))  # followers start at rest
    assert v_err[-1] < v_final and d_err[-1] < d_final
    assert settle(t, v_err, 1e-3) < 20.0 and settle(t, d_err, 1e-3) < 15.0  # 14.5-16.4 s, 10.5 s
    np.testing.assert_allclose(ds["velocity"].values[:, 0], np.broadcast_to(V_C, (len(t), 2)))
    beta_hat_in_s = np.asarray(PROJECTION.contains(ds["theta_hat"].values[:, 1:, :, 1:]))
    assert np.all(beta_hat_in_s)
    assert np.abs(ds["det_beta_hat"].values[:, 1:]).min() >= float(PROJECTION.det_bound())


def test_bad_input():
    """beta_hat(0) outside S: the constructor sees both, and names the field."""
    with pytest.raises(
        FormationError, match=r"agent 1: entry \[1, 1\] = 0.5 is outside \[0.7, inf\]"
    ) as err:
        build(THESIS_ALPHA, beta_hat0=((0.5, 0.45), (0.02, 1.2)))  # beta_hat_11 < M_1,1 = 0.7
    assert err.value.field == "law.beta_hat0"


@pytest.mark.parametrize(
    "setting,field,words",
    [
        ("law.shape_gain=-4", "law.shape_gain", "must be > 0, got -4"),
        ("law.flocking_gain=nan", "law.flocking_gain", "must be a finite number"),
        ("law.flocking_edges=[[2,1],[3,3]]", "law.flocking_edges[1]", "(3, 3) is a loop"),
        ("law.flocking_edges=[[2,1],[3,4]]", "law.flocking_edges[1]", "not a link"),
        ("law.flocking_edges=[[2,1]]", "law.flocking_edges", "agent 3 has no path"),
    ],
)
def test_fig45_refuses_a_bad_cfsfc_field_by_name(setting, field, words):
    """The CFSFC part's fields: its values by the parameter model, its graph by CFSFCLaw."""
    from formationkit.errors import ScenarioError
    from formationkit.scenarios import load_scenario, resolve
    from formationkit.scenarios.build import build as build_scenario

    source, text = resolve("fig4.5")
    with pytest.raises(ScenarioError) as err:
        build_scenario(load_scenario(text, source, [setting]), source)
    assert err.value.field == field
    assert words in str(err.value)


def composed(leader_beta=None, follower_beta=BETA, alpha=THESIS_ALPHA):
    """The loop a scenario composes: fig4.5's problem on a plant given per agent."""
    from formationkit.control.problems import FormationProblem
    from formationkit.control.setup import FormationSpec, InitialState, LeaderMotion
    from formationkit.references import Reference
    from formationkit.scenarios.build import compose

    spec = FormationSpec(((2, 1), (3, 1), (3, 2)), P_START)
    motion = LeaderMotion(Reference.from_strings(["1 + 3*t", "3*t"]))  # v_c = [3, 3]
    params = AdaptiveCFSFCLaw.Params(
        alpha_hat0=[0.15, 0.27],
        beta_hat0=[[0.75, 0.45], [0.02, 1.2]],
        M1=[0.7, 1.0],
        M2=[0.55, 0.6],
    )
    plant = Brunovsky(
        3,
        order=2,
        dim=2,
        alpha=[[0, 0], alpha, alpha],
        beta=np.stack(
            [np.eye(2) if leader_beta is None else leader_beta, follower_beta, follower_beta]
        ),
    )
    problem = FormationProblem(spec, motion, InitialState(P_START))
    return compose(AdaptiveCFSFCLaw, problem, params, plant)


def test_the_composed_loop_is_the_hand_built_one():
    loop, state = composed()
    hand, hand_state = build(THESIS_ALPHA)
    assert loop.sensor.edges == hand.sensor.edges and loop.sensor.kinds == hand.sensor.kinds
    assert loop.law.leader == 1 and loop.tracked_agents == (1,)
    np.testing.assert_array_equal(state[0]["velocity"], hand_state[0]["velocity"])  # v_1 = v_c
    a = simulate(loop, state, 1.0, 0.002, save_dt=0.1).to_dataset()
    b = simulate(hand, hand_state, 1.0, 0.002, save_dt=0.1).to_dataset()
    # d_ij* from the shape is 3 to within rounding (the hand-built loop takes 3.0 exactly)
    for name in ("position", "velocity", "theta_hat", "velocity_error", "prediction_error"):
        np.testing.assert_allclose(a[name].values, b[name].values, rtol=0, atol=1e-12, err_msg=name)
    np.testing.assert_array_equal(a["uses_estimate"].values[0], [0.0, 1.0, 1.0])


def test_only_the_followers_beta_must_have_the_known_signs():
    composed(leader_beta=-np.eye(2))  # the leader applies no estimate (u_1 = 0)
    wrong = np.array([[0.8, 0.5], [0.5, -1.5]])
    with pytest.raises(FormationError, match=r"agent 2: beta_22 = -1.5 has not the sign") as err:
        composed(follower_beta=wrong)
    assert err.value.field == "plant.beta"


@pytest.mark.slow
def test_fig45_scenario_runs_and_its_claims_hold(tmp_path):
    from formationkit.analysis import check_claims
    from formationkit.runner import run_scenario

    result = run_scenario("fig4.5", tmp_path / "out")
    assert (tmp_path / "out" / "velocities.png").stat().st_size > 1000
    assert (tmp_path / "out" / "formation_totals.png").stat().st_size > 1000
    # the Fig. 4.6 totals against positions and velocities directly
    from formationkit.plotting.figures import formation_totals

    ds = result.dataset
    p, v = ds["position"].values, ds["velocity"].values
    pairs = [(1, 0), (2, 0), (2, 1)]
    distance = sum(np.abs(np.linalg.norm(p[:, i] - p[:, j], axis=-1) - 3.0) for i, j in pairs)
    speed = sum(np.linalg.norm(v[:, i] - v[:, j], axis=-1) for i, j in [(0, 1), (0, 2), (1, 2)])
    totals = formation_totals(ds)
    np.testing.assert_allclose(totals[0], distance, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(totals[1], speed, rtol=1e-9, atol=1e-12)
    assert totals[0][-1] < 1e-3 and totals[1][-1] < 2e-3  # Fig. 4.6: both go to zero
    assert ds["uses_estimate"].isel(time=0).values.tolist() == [0.0, 1.0, 1.0]
    assert ds.attrs["min_abs_det_beta_hat"] == pytest.approx(
        np.abs(ds["det_beta_hat"].values[:, 1:]).min()
    )
    claims = check_claims("fig4.5", result.dataset, 10.0)
    assert [c.holds for c in claims] == [True, True, True]
    # the same run as the test above with the thesis's alpha: the scenario is that example
    v_err = result.dataset["velocity_error"].values[-1, 1:].max()
    assert v_err == pytest.approx(2.57e-4, rel=0.05)
