"""The regulation model and law of thesis sections 3.4-3.5, eqs. (3.12)-(3.27), and Figs 3.6-3.7."""

from __future__ import annotations

import jax
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from pydantic import ValidationError
from scipy.integrate import solve_ivp

import formationkit  # noqa: F401  (float64)
from formationkit.control.regulation import (
    RegulationLaw,
    regulation_chain,
    regulation_gain,
    regulation_input_matrix,
    regulation_output_matrix,
    regulation_state_space,
)
from formationkit.errors import FormationError, GraphError, ScenarioError
from formationkit.graphs import henneberg_mpf
from formationkit.references import Reference
from formationkit.runner import run_scenario
from formationkit.scenarios import load_scenario, resolve
from formationkit.scenarios.build import build
from formationkit.sensing import Sensor
from formationkit.sim import check_locality, simulate
from tests.reference import regulation_ode as ref

FIG35 = [(2, 1), (3, 1), (3, 2), (4, 2), (4, 3), (5, 3), (5, 4)]
I2 = np.eye(2)
Z2 = np.zeros((2, 2))


def thesis_b() -> np.ndarray:
    """B of (3.20) for N = 5, typed in block by block."""
    return np.block(
        [
            [I2, Z2, Z2, Z2, Z2],
            [I2, -I2, Z2, Z2, Z2],
            [Z2, I2, -I2, Z2, Z2],
            [Z2, Z2, I2, -I2, Z2],
            [Z2, Z2, Z2, I2, -I2],
        ]
    )


def test_chain_of_fig35_is_the_thesis_numbering():
    assert regulation_chain(FIG35) == {2: 1, 3: 2, 4: 3, 5: 4}


def test_b_k_and_bk_match_eqs_3_20_3_25_3_27():
    chain = regulation_chain(FIG35)
    b = regulation_input_matrix(chain, 5)
    np.testing.assert_array_equal(b, thesis_b())
    k = ref.GAINS
    kmat = regulation_gain(k)
    np.testing.assert_array_equal(kmat, np.kron(np.diag([-k[0], *k[1:]]), I2))
    bk = b @ kmat
    expected = np.block(
        [
            [-k[0] * I2, Z2, Z2, Z2, Z2],
            [-k[0] * I2, -k[1] * I2, Z2, Z2, Z2],
            [Z2, k[1] * I2, -k[2] * I2, Z2, Z2],
            [Z2, Z2, k[2] * I2, -k[3] * I2, Z2],
            [Z2, Z2, Z2, k[3] * I2, -k[4] * I2],
        ]
    )
    np.testing.assert_array_equal(bk, expected)


def test_eigenvalues_of_bk_are_minus_k_each_twice():
    chain = regulation_chain(FIG35)
    bk = regulation_input_matrix(chain, 5) @ regulation_gain(ref.GAINS)
    eig = np.sort(np.linalg.eigvals(bk).real)
    np.testing.assert_array_equal(eig, np.sort(np.repeat(-ref.GAINS, 2)))
    assert np.all(np.linalg.eigvals(bk).imag == 0)


@settings(max_examples=25, deadline=None)
@given(
    n=st.integers(3, 30),
    dim=st.sampled_from([2, 3]),
    seed=st.integers(0, 10_000),
    data=st.data(),
)
def test_bk_spectrum_on_random_mpfs(n, dim, seed, data):
    mpf = henneberg_mpf(n, dim=dim, seed=seed)
    chain = regulation_chain(mpf.edges, dim=dim)
    gains = np.array(data.draw(st.lists(st.floats(0.1, 50), min_size=n, max_size=n)))
    leader = next(a for a in range(1, n + 1) if a not in chain)
    bk = regulation_input_matrix(chain, n, dim) @ regulation_gain(gains, dim, leader)
    eig = np.sort(np.linalg.eigvals(bk).real)
    np.testing.assert_allclose(eig, np.sort(np.repeat(-gains, dim)), rtol=1e-12, atol=1e-12)


def test_output_matrix_has_4n_minus_4_rows_and_the_thesis_blocks():
    c = regulation_output_matrix(regulation_chain(FIG35), 5)
    assert c.shape == (4 * 5 - 4, 10)
    zeta = np.arange(10.0)
    y = c @ zeta
    # y1 = zeta1, y2 = zeta2, y_i = [zeta_{i-1}; zeta_i] (3.21)-(3.23)
    expected = np.concatenate([zeta[0:2], zeta[2:4], zeta[2:6], zeta[4:8], zeta[6:10]])
    np.testing.assert_array_equal(y, expected)


def test_state_space_poles_and_matrices():
    control = pytest.importorskip("control")
    sys = regulation_state_space(FIG35, ref.GAINS)
    np.testing.assert_array_equal(sys.A, thesis_b() @ regulation_gain(ref.GAINS))
    np.testing.assert_allclose(np.sort(control.poles(sys).real), np.sort(np.repeat(-ref.GAINS, 2)))
    open_loop = regulation_state_space(FIG35, closed_loop=False)
    np.testing.assert_array_equal(open_loop.B, thesis_b())
    assert open_loop.C.shape == (16, 10)
    # DC gain from the reference velocity to zeta_1 is -1/k1 (zeta_1' = -k1 zeta_1 - p1*')
    dc = np.asarray(control.dcgain(sys))
    np.testing.assert_allclose(dc[0:2, 0:2], -np.eye(2) / ref.GAINS[0], rtol=1e-12)


@pytest.fixture(scope="module")
def fig36():
    source, text = resolve("fig3.6")
    sc = load_scenario(text, source)
    built = build(sc, source)
    traj = simulate(built.loop, built.state0, **built.run_kwargs)
    return built, traj.to_dataset()


def test_fig36_initial_configuration_satisfies_the_constraints(fig36):
    built, ds = fig36
    np.testing.assert_allclose(ds["position"].values[0], ref.initial_positions(), atol=1e-15)
    np.testing.assert_allclose(ds["zeta"].values[0], 0.0, atol=1e-15)
    np.testing.assert_allclose(ds["distance_error"].values[0], 0.0, atol=1e-14)


def test_fig36_agrees_with_solve_ivp(fig36):
    _, ds = fig36
    t = ds["time"].values
    sol = solve_ivp(
        ref.rhs,
        (t[0], t[-1]),
        ref.initial_positions().ravel(),
        t_eval=t,
        rtol=1e-10,
        atol=1e-12,
        method="DOP853",
    )
    expected = sol.y.T.reshape(len(t), 5, 2)
    err = np.abs(ds["position"].values - expected).max()
    assert err < 1e-6, err
    zeta_expected = np.stack([ref.zeta_of(expected[k], t[k]) for k in range(len(t))])
    assert np.abs(ds["zeta"].values - zeta_expected).max() < 1e-6


def steady_state_amplitudes(gains):
    """Closed-form steady state of zeta' = BK zeta - E p1*'(t), p1*' = [0.1, -2 sin t].

    x: constant -(BK)^-1 E 0.1; y: amplitude |(j I - BK)^-1 E| * 2 at omega = 1.
    Written from (3.27) with the reference input the thesis's (3.19) leaves out.
    """
    bk1 = np.diag(-gains) + np.diag(gains[:-1], -1)
    bk1[1, 0] = -gains[0]
    e = np.zeros(5)
    e[0] = -1.0
    x_offset = -np.linalg.solve(bk1, e * 0.1)
    y_amp = np.abs(np.linalg.solve(1j * np.eye(5) - bk1, e * 2.0))
    return x_offset, y_amp


def test_fig36_zeta_bounded_and_periodic_with_the_closed_form_amplitudes(fig36):
    _, ds = fig36
    t = ds["time"].values
    zeta = ds["zeta"].values
    last_period = t >= t[-1] - 2 * np.pi
    x_offset, y_amp = steady_state_amplitudes(ref.GAINS)
    np.testing.assert_allclose(zeta[last_period, :, 0].mean(axis=0), x_offset, rtol=5e-2, atol=2e-3)
    measured_amp = np.abs(zeta[last_period, :, 1]).max(axis=0)
    np.testing.assert_allclose(measured_amp, y_amp, rtol=2e-3)
    # "a few tenths": the leader's y-error amplitude 2 / sqrt(1 + k1^2)
    assert measured_amp[0] == pytest.approx(2 / np.sqrt(1 + 100), rel=2e-3)
    # periodic after the transient: zeta(t + 2 pi) = zeta(t), up to the linear
    # interpolation between records (save_dt^2 / 8 * amplitude ~ 1e-4); the
    # transient itself is far from periodic.
    from formationkit.analysis import periodic_mismatch

    assert periodic_mismatch(ds, "zeta", 2 * np.pi, transient=10.0) < 3e-4
    assert periodic_mismatch(ds, "zeta", 2 * np.pi, transient=0.0) > 1e-2


def test_fig36_law_is_local(fig36):
    built, _ = fig36
    report = check_locality(built.loop, built.state0, t=0.3)
    assert report["dependencies"] == {1: [1], 2: [1, 2], 3: [2, 3], 4: [3, 4], 5: [4, 5]}


def test_locality_check_catches_a_law_reading_a_non_neighbour():
    sensor = Sensor(5, [(2, 1), (3, 2), (4, 3), (5, 4)])
    chain = {2: 1, 3: 2, 4: 3, 5: 4}
    params = RegulationLaw.Params(gains=ref.GAINS.tolist())
    law = RegulationLaw(sensor, chain, params, np.zeros((5, 2)), Reference.from_strings(["t", "0"]))

    class Spy(RegulationLaw):
        def command(self, t, y, z):
            # agent 5 reads agent 1's own position (a row the law declares, for the leader)
            return super().command(t, y, z).at[4].add(y.take("own_position", 0))

    from formationkit.dynamics import SingleIntegrator
    from formationkit.sim import ClosedLoop

    spy = Spy(sensor, chain, params, np.zeros((5, 2)), Reference.from_strings(["t", "0"]))
    x0 = {"position": jax.numpy.asarray(ref.initial_positions())}
    check_locality(ClosedLoop(SingleIntegrator(5), sensor, law), (x0, {}))
    message = "agent 5's command reads own_position measured by agent 1"
    with pytest.raises(FormationError, match=message):
        check_locality(ClosedLoop(SingleIntegrator(5), sensor, spy), (x0, {}))


def test_leader_feedforward_removes_the_leader_error():
    source, text = resolve("fig3.6")
    sc = load_scenario(text, source, ["law.leader_feedforward=true", "simulation.duration=10"])
    built = build(sc, source)
    ds = simulate(built.loop, built.state0, **built.run_kwargs).to_dataset()
    # only RK4's truncation error is left (about 1e-9 at dt = 0.005), against 0.199 without
    assert np.abs(ds["zeta"].values[:, 0]).max() < 1e-7
    t = ds["time"].values
    sol = solve_ivp(
        ref.rhs,
        (0, 10),
        ref.initial_positions().ravel(),
        t_eval=t,
        rtol=1e-10,
        atol=1e-12,
        args=(ref.GAINS, True),
    )
    assert np.abs(ds["position"].values - sol.y.T.reshape(len(t), 5, 2)).max() < 1e-6


def test_bad_input():
    # a gain <= 0 (3.26) is refused by the parameter model, naming the entry ...
    with pytest.raises(ValidationError, match=r"gains\.\S*\.2\n.*greater than 0"):
        RegulationLaw.Params(gains=[1, 1, -2, 1, 1])
    with pytest.raises(ValidationError, match="gains"):
        RegulationLaw.Params(gains=[1, 1, float("nan"), 1, 1])
    # ... and so by a scenario, on the file's field
    source, text = resolve("fig3.6")
    with pytest.raises(ScenarioError, match=r"law\.gains\[2\]: must be > 0, got -2") as info:
        build(load_scenario(text, source, ["law.gains=[1,1,-2,1,1]"]), source)
    assert info.value.field == "law.gains[2]"
    # the count depends on the formation: the constructor refuses it, and so does a scenario
    sensor = Sensor(5, [(2, 1), (3, 2), (4, 3), (5, 4)])
    chain = {2: 1, 3: 2, 4: 3, 5: 4}
    r = Reference.from_strings(["t", "0"])
    with pytest.raises(FormationError, match=r"^law\.gains: need 5 gains") as info:
        RegulationLaw(sensor, chain, RegulationLaw.Params(gains=[1, 1]), np.zeros((5, 2)), r)
    assert info.value.field == "law.gains"
    with pytest.raises(ScenarioError, match="need 5 gains k_1..k_5 or one for all, got 2") as info:
        build(load_scenario(text, source, ["law.gains=[1,1]"]), source)
    assert info.value.field == "law.gains"
    params = RegulationLaw.Params(gains=ref.GAINS.tolist())
    with pytest.raises(FormationError, match="agent 3 must sense its chain leader 2") as info:
        RegulationLaw(Sensor(5, [(2, 1)]), chain, params, np.zeros((5, 2)), r)
    assert info.value.field == "sensing.edges"
    with pytest.raises(GraphError):
        regulation_chain([(1, 2), (2, 3), (3, 1)])


@pytest.mark.slow
def test_run_scenario_writes_result_and_figures(tmp_path):
    result = run_scenario("fig3.6", tmp_path / "out")
    names = sorted(p.name for p in result.files)
    assert names == ["distance_error.png", "paths.png", "result.nc", "zeta.png"]
    for p in result.files:
        assert p.stat().st_size > 1000
