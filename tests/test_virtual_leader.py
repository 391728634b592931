"""Virtual-leader tracking of thesis section 3.3.1, eq. (3.2), on single integrators (2.1)."""

from __future__ import annotations

import numpy as np
import pytest
from pydantic import ValidationError
from scipy.integrate import solve_ivp

import formationkit  # noqa: F401  (float64)
from formationkit.control import virtual_leader as vl
from formationkit.control.problems import FormationProblem
from formationkit.control.setup import FormationSpec, InitialState, LeaderMotion
from formationkit.errors import FormationError, ScenarioError
from formationkit.graphs import henneberg_mpf
from formationkit.references import Reference
from formationkit.scenarios import load_scenario, resolve
from formationkit.scenarios.build import build, compose
from formationkit.sensing import Sensor
from formationkit.sim import check_locality, simulate
from tests.reference import virtual_leader_ode as ref

EDGES = [(2, 1), (3, 1), (3, 2), (4, 2), (4, 3), (5, 3), (5, 4)]
SHAPE = np.array([[0, 0], [-1, 1], [-1, 0], [-2, 1], [-2, 0]], dtype=float)
GAINS = np.array([10.0, 6.0, 8.0, 10.0, 12.0])
PERTURBATION = np.array([[0.3, -0.2], [0.5, -0.3], [-0.4, 0.6], [0.3, 0.3], [-0.5, -0.2]])
THESIS_REF = ["2 + 0.1*t", "2*cos(t)"]


def run(spec, reference, gains, p0, t1, feedforward=True, dt=0.005, save_dt=0.05):
    motion = LeaderMotion(Reference.from_strings(reference))
    params = vl.VirtualLeaderLaw.Params(gains=list(gains), feedforward=feedforward)
    loop, state0 = compose(
        vl.VirtualLeaderLaw, FormationProblem(spec, motion, InitialState(p0)), params
    )
    return loop, state0, simulate(loop, state0, t1, dt, save_dt=save_dt).to_dataset()


def targets(shape, t, leader=1):
    """p_i*(t) for the thesis reference, written out: (T, N, 2)."""
    pv = np.stack([ref.thesis_leader(s) for s in t])
    return pv[:, None, :] + (shape - shape[leader - 1])[None]


@pytest.fixture(scope="module")
def thesis_ff():
    spec = FormationSpec(EDGES, SHAPE)
    p0 = targets(SHAPE, [0.0])[0] - PERTURBATION  # e_i(0) = PERTURBATION
    return run(spec, THESIS_REF, GAINS, p0, 3.0, dt=0.002, save_dt=0.02)


def test_feedforward_error_decays_exactly_as_exp_minus_k_t(thesis_ff):
    _, _, ds = thesis_ff
    t = ds["time"].values
    e_closed = PERTURBATION[None] * np.exp(-GAINS[None, :, None] * t[:, None, None])  # e(0) e^{-kt}
    e_sim = targets(SHAPE, t) - ds["position"].values
    assert np.abs(e_sim - e_closed).max() < 1e-8
    norm = np.linalg.norm(e_closed, axis=-1)
    err = ds["tracking_error"].values
    assert list(ds["tracked_agent"].values) == [1, 2, 3, 4, 5]
    # RK4 at dt = 0.002 (k dt <= 0.024) leaves < 1e-9 absolute: the error
    # follows |e(0)| e^{-kt} to 1e-6 relative while it is above 1e-4, over 3-5 e-folds
    assert np.abs(err - norm).max() < 2e-9
    keep = norm > 1e-4
    np.testing.assert_allclose(err[keep], norm[keep], rtol=1e-6)
    # the measured decay rate over [0, 0.4] s is k_i
    rate = -np.log(err[np.isclose(t, 0.4)][0] / err[0]) / 0.4
    np.testing.assert_allclose(rate, GAINS, rtol=1e-7)


def test_distance_errors_below_the_tracking_bound(thesis_ff):
    _, _, ds = thesis_ff
    e = ds["tracking_error"].values
    i = np.array([a for a, _ in EDGES]) - 1
    j = np.array([b for _, b in EDGES]) - 1
    bound = e[:, i] + e[:, j]
    d_err = np.abs(ds["distance_error"].values)
    assert np.all(d_err <= bound + 1e-12)
    assert d_err[0].max() > 0.1  # the start is really perturbed: the bound is not vacuous


def test_law_is_local_and_reads_only_own_position(thesis_ff):
    loop, state0, _ = thesis_ff
    assert loop.sensor.edges == tuple(FormationSpec(EDGES, SHAPE).bidirectional_edges())
    report = check_locality(loop, state0, t=0.7)
    assert report["dependencies"] == {i: [i] for i in range(1, 6)}


def test_agrees_with_solve_ivp_with_and_without_feedforward():
    spec = FormationSpec(EDGES, SHAPE)
    p0 = targets(SHAPE, [0.0])[0] - PERTURBATION
    for ff in (True, False):
        _, _, ds = run(spec, THESIS_REF, GAINS, p0, 4.0, feedforward=ff)
        t = ds["time"].values
        sol = solve_ivp(
            ref.rhs,
            (0, 4),
            p0.ravel(),
            t_eval=t,
            rtol=1e-11,
            atol=1e-12,
            method="DOP853",
            args=(SHAPE, 1, GAINS, ff),
        )
        assert np.abs(ds["position"].values - sol.y.T.reshape(len(t), 5, 2)).max() < 1e-7


def test_without_feedforward_ramp_and_sinusoid_steady_errors():
    """e' = p*' - k e: ramp c gives c/k; p* = A cos(w t) gives amplitude A w / sqrt(k^2 + w^2)."""
    spec = FormationSpec(EDGES, SHAPE)
    c, amp, w = 0.5, 2.0, 3.0
    reference = [f"{c}*t", f"{amp}*cos({w}*t)"]
    p0 = SHAPE + np.array([0.0, amp])  # on the targets at t = 0
    _, _, ds = run(spec, reference, GAINS, p0, 10.0, feedforward=False, dt=0.002, save_dt=0.01)
    t = ds["time"].values
    pv = np.stack([c * t, amp * np.cos(w * t)], axis=-1)
    e = pv[:, None, :] + SHAPE[None] - ds["position"].values
    # closed forms with e(0) = 0: x: c/k (1 - e^{-kt}); y: a sin + b cos - b e^{-kt}
    k = GAINS[None, :]
    ex = c / k * (1 - np.exp(-k * t[:, None]))
    a = -amp * w * k / (k**2 + w**2)
    b = amp * w**2 / (k**2 + w**2)
    ey = a * np.sin(w * t[:, None]) + b * np.cos(w * t[:, None]) - b * np.exp(-k * t[:, None])
    assert np.abs(e[..., 0] - ex).max() < 1e-8
    assert np.abs(e[..., 1] - ey).max() < 1e-8
    late = t >= t[-1] - 2 * np.pi / w
    np.testing.assert_allclose(e[late, :, 0].mean(axis=0), c / GAINS, rtol=1e-8)
    measured = np.abs(e[late, :, 1]).max(axis=0)
    np.testing.assert_allclose(measured, amp * w / np.sqrt(GAINS**2 + w**2), rtol=1e-3)
    # e.g. agent 1 (k = 10): x lag 0.05, y amplitude 6 / sqrt(109) = 0.575
    assert measured[0] == pytest.approx(0.5747, abs=1e-3)
    # different gains, different lags: the formation is distorted within e_i + e_j
    i = np.array([a for a, _ in EDGES]) - 1
    j = np.array([b for _, b in EDGES]) - 1
    err = ds["tracking_error"].values
    d_err = np.abs(ds["distance_error"].values)
    assert np.all(d_err <= err[:, i] + err[:, j] + 1e-12)
    assert d_err[late].max() > 0.05


def test_equal_gains_without_feedforward_keep_the_shape_exactly():
    """All agents lag identically when k_i = k: the distance errors stay 0 although e_i -> p*'/k."""
    spec = FormationSpec(EDGES, SHAPE)
    _, _, ds = run(spec, THESIS_REF, [4.0], targets(SHAPE, [0.0])[0], 8.0, feedforward=False)
    assert np.abs(ds["distance_error"].values).max() < 1e-12
    assert ds["tracking_error"].values[-1].min() > 0.4  # 2 / sqrt(17) = 0.485 amplitude in y


def test_virtual_leader_is_the_mpf_leader_or_agent_1():
    # relabel the thesis formation so that agent 3 leads
    relabel = {1: 3, 2: 5, 3: 1, 4: 2, 5: 4}
    edges = [(relabel[i], relabel[j]) for i, j in EDGES]
    shape = np.zeros_like(SHAPE)
    for old, new in relabel.items():
        shape[new - 1] = SHAPE[old - 1]
    spec = FormationSpec(edges, shape)
    assert vl.virtual_leader_agent(spec) == 3
    np.testing.assert_array_equal(vl.virtual_leader_offsets(spec), shape - shape[2])
    cyclic = FormationSpec([(1, 2), (2, 3), (3, 1)], SHAPE[:3])
    assert vl.virtual_leader_agent(cyclic) == 1
    _, _, ds = run(spec, THESIS_REF, [3.0], targets(shape, [0.0], leader=3)[0], 1.0)
    assert np.abs(ds["tracking_error"].values).max() < 1e-9


@pytest.mark.parametrize("seed", [3, 11])
def test_random_henneberg_mpf_of_10(seed):
    mpf = henneberg_mpf(10, seed=seed)
    shape = 2.0 * mpf.positions
    spec = FormationSpec(mpf.edges, shape)
    rng = np.random.default_rng(seed)
    gains = rng.uniform(1.0, 5.0, 10)
    e0 = rng.normal(0.0, 0.5, (10, 2))
    p0 = targets(shape, [0.0])[0] - e0
    loop, state0, ds = run(spec, THESIS_REF, gains, p0, 2.0)
    report = check_locality(loop, state0, t=0.4)
    assert report["dependencies"] == {i: [i] for i in range(1, 11)}
    t = ds["time"].values
    expected = np.linalg.norm(e0, axis=-1)[None] * np.exp(-gains[None] * t[:, None])
    err = ds["tracking_error"].values
    assert np.abs(err - expected).max() < 1e-9
    keep = expected > 1e-3
    np.testing.assert_allclose(err[keep], expected[keep], rtol=1e-6)


def test_bad_input():
    spec = FormationSpec(EDGES, SHAPE)
    motion = LeaderMotion(Reference.from_strings(THESIS_REF))
    law = vl.VirtualLeaderLaw
    with pytest.raises(ValidationError):
        law.Params(gains=[-1.0])
    with pytest.raises(ValidationError):
        law.Params(gain=[1.0])
    with pytest.raises(FormationError, match=r"^law\.gains: need 5 gains") as err:
        compose(law, FormationProblem(spec, motion, InitialState(SHAPE)), law.Params(gains=[1, 2]))
    assert err.value.field == "law.gains"
    with pytest.raises(FormationError, match=r"^reference\.leader: expected 2 components") as err:
        one = LeaderMotion(Reference.from_strings(["t"]))
        compose(law, FormationProblem(spec, one, InitialState(SHAPE)), law.Params())
    assert err.value.field == "reference.leader"
    with pytest.raises(FormationError, match=r"^position: expected shape \(5, 2\)"):
        compose(law, FormationProblem(spec, motion, InitialState(SHAPE[:4])), law.Params())
    # a gain <= 0 is the parameter model's to refuse, and so a scenario's, naming the entry
    with pytest.raises(ValidationError, match=r"gains\.\S*\.1\n.*greater than 0"):
        law.Params(gains=[1, -3, 1, 1, 1])
    source, text = resolve("ch3-virtual-leader")
    with pytest.raises(ScenarioError, match=r"law\.gains\[1\]: must be > 0, got -3") as err:
        build(load_scenario(text, source, ["law.gains=[1,-3,1,1,1]"]), source)
    assert err.value.field == "law.gains[1]"
    # the count and the reference's dimension are the constructor's (as compose showed above)
    targets_ = vl.AgentReferences(motion.reference, SHAPE)
    with pytest.raises(FormationError, match=r"^law\.gains: need 5 gains") as err:
        vl.VirtualLeaderLaw(Sensor(5), targets_, law.Params(gains=[1, 2]))
    assert err.value.field == "law.gains"
    flat = vl.AgentReferences(Reference.from_strings(["t"]), SHAPE)
    with pytest.raises(FormationError, match=r"^reference\.leader: expected 2 components"):
        vl.VirtualLeaderLaw(Sensor(5), flat, law.Params())
    with pytest.raises(FormationError, match="^sensor: the virtual-leader law needs own_position"):
        vl.VirtualLeaderLaw(Sensor(5, own_position=False), targets_, law.Params())
