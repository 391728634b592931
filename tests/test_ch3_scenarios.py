"""The built-in chapter 3 scenarios (ch3-*.toml): they validate, run, write their figures, follow
the result contract, and their claims come out as documented in analysis/claims_ch3.py.

Each scenario runs once per module (a few seconds each). The measured numbers are checked
against closed forms computed here from the scenario's own numbers, not from the library:
exp(-k t) decay of the virtual-leader errors, the equilateral triangle's side for CFSFC, the
hierarchical cruise lag eps_f (1 + vbar_1 / vbar_i), the sliding-mode chattering band
dt (beta + sup abs(p_1')) and the speed-profile cruise speed vbar_1 f_12(r*).
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy.optimize import brentq
from typer.testing import CliRunner

import formationkit  # noqa: F401  (float64)
from formationkit.analysis import check_claims
from formationkit.cli import app
from formationkit.reproduce import reproduce_all
from formationkit.runner import run_scenario
from formationkit.scenarios import builtin_names, load_scenario, resolve
from formationkit.scenarios.build import build
from formationkit.sim import load_dataset

CH3 = [
    "ch3-cfsfc",
    "ch3-hierarchical",
    "ch3-sliding-mode",
    "ch3-speed-profile",
    "ch3-virtual-leader",
]
FIGURES = {
    "ch3-virtual-leader": ["paths", "tracking_error", "distance_error"],
    "ch3-cfsfc": ["paths", "distance_error", "velocity_error", "velocities"],
    "ch3-hierarchical": ["paths", "distance_error", "speeds"],
    "ch3-sliding-mode": ["paths", "distance_error", "tracking_error"],
    "ch3-speed-profile": ["paths", "speeds", "distance_error"],
}
FIG35 = ["2-1", "3-1", "3-2", "4-2", "4-3", "5-3", "5-4"]
SHAPE35 = np.array([[0, 0], [-1, 1], [-1, 0], [-2, 1], [-2, 0]], dtype=float)


@pytest.fixture(scope="module")
def results(tmp_path_factory):
    root = tmp_path_factory.mktemp("ch3")
    cache = {}

    def get(name):
        if name not in cache:
            cache[name] = run_scenario(name, root / name)
        return cache[name]

    return get


def claims(result):
    name = result.scenario.name
    return check_claims(name, result.dataset, result.scenario.outputs.transient)


def by_where(result):
    return {c.where: c for c in claims(result)}


@pytest.mark.parametrize("name", CH3)
def test_builtin_validates_and_builds(name):
    assert name in builtin_names()
    source, text = resolve(name)
    sc = load_scenario(text, source)
    assert sc.name == name and sc.thesis_figures == []
    assert "Sec. 3." in sc.description
    assert sc.outputs.figures == FIGURES[name]
    built = build(sc, source)
    assert built.run_kwargs["t1"] == sc.simulation.duration


@pytest.mark.parametrize("name", CH3)
def test_run_writes_result_and_figures(name, results):
    result = results(name)
    names = sorted(p.name for p in result.files)
    assert names == sorted(["result.nc", *(f"{f}.png" for f in FIGURES[name])])
    for path in result.files:
        assert path.stat().st_size > 1000, path
        if path.suffix == ".png":
            assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    saved = load_dataset(result.files[0])
    np.testing.assert_array_equal(saved["position"].values, result.dataset["position"].values)
    assert saved.attrs["scenario_name"] == name


@pytest.mark.parametrize("name", CH3)
def test_result_contract(name, results):
    ds = results(name).dataset
    sc = results(name).scenario
    n = len(sc.formation.shape)
    assert ds["position"].dims == ("time", "agent", "axis")
    assert list(ds["agent"].values) == list(range(1, n + 1))
    assert list(ds["axis"].values) == ["x", "y"]
    assert ds["distance_error"].dims == ("time", "edge")
    assert list(ds["edge"].values) == [f"{i}-{j}" for i, j in sc.formation.edges]
    assert ds["tracking_error"].dims == ("time", "tracked_agent")
    assert ("velocity" in ds) == (name == "ch3-cfsfc")
    if name == "ch3-cfsfc":
        assert ds["velocity"].dims == ("time", "agent", "axis")
    t = ds["time"].values
    assert t[0] == 0.0 and t[-1] == pytest.approx(sc.simulation.duration)
    assert np.all(np.isfinite(ds["position"].values))


def test_virtual_leader_claims_and_exp_decay(results):
    result = results("ch3-virtual-leader")
    ds = result.dataset
    cl = claims(result)
    assert len(cl) == 3 and all(c.holds for c in cl), cl
    # independent: p_i*(t) = [2 + 0.1 t, 2 cos t] + shape_i - shape_1, error norm(e_i(0)) e^{-t}
    t = ds["time"].values
    ref = np.stack([2 + 0.1 * t, 2 * np.cos(t)], axis=1)[:, None, :] + SHAPE35[None]
    e = np.linalg.norm(ds["position"].values - ref, axis=-1)
    p0 = np.array([[2.3, 1.6], [1.5, 2.7], [0.6, 2.6], [0.3, 3.3], [-0.5, 1.8]])
    e0 = np.linalg.norm(p0 - ref[0], axis=-1)
    # measured 1.3e-10 (RK4, dt = 0.01)
    assert np.abs(e - e0 * np.exp(-t)[:, None]).max() < 1e-8
    assert e[t >= 10].max() < 1e-3 * np.exp(-3)  # 3.3e-5 = 0.72 e^{-10}
    # |d_ij - d_ij*| <= e_i + e_j from the positions, every record
    p = ds["position"].values
    for m, (i, j) in enumerate([(2, 1), (3, 1), (3, 2), (4, 2), (4, 3), (5, 3), (5, 4)]):
        d = np.linalg.norm(p[:, i - 1] - p[:, j - 1], axis=-1)
        dstar = np.linalg.norm(SHAPE35[i - 1] - SHAPE35[j - 1])
        assert np.all(np.abs(d - dstar) <= e[:, i - 1] + e[:, j - 1] + 1e-12)
        np.testing.assert_allclose(ds["distance_error"].values[:, m], d - dstar, atol=1e-12)


def test_virtual_leader_claims_fail_without_feedforward(tmp_path):
    """The claims read the law's parameters from the result: a run without the feed-forward
    lags the moving reference, and the exp(-k t) claim is reported as not holding."""
    result = run_scenario(
        "ch3-virtual-leader",
        None,
        ["law.feedforward=false", "simulation.duration=12.0"],
    )
    cl = claims(result)
    assert not cl[0].holds and not cl[1].holds
    assert cl[2].holds  # the triangle inequality does not depend on the law
    # steady lag of p_v*' = [0.1, -2 sin t] through 1/(s + 1): amplitude 2/sqrt(2) = 1.41
    e = result.dataset["tracking_error"].values
    assert 1.2 < e[result.dataset["time"].values >= 8].max() < 1.5


def test_cfsfc_claims_and_triangle(results):
    result = results("ch3-cfsfc")
    ds = result.dataset
    cl = claims(result)
    assert len(cl) == 2 and all(c.holds for c in cl), cl
    t = ds["time"].values
    p, v = ds["position"].values[-1], ds["velocity"].values[-1]
    # the shape is the equilateral triangle of side 1: every d_ij* = 1
    for i, j in [(2, 1), (3, 1), (3, 2)]:
        assert np.linalg.norm(p[i - 1] - p[j - 1]) == pytest.approx(1.0, abs=1e-7)
    np.testing.assert_allclose(v, np.tile([1.0, 0.5], (3, 1)), atol=1e-6)
    # measured: velocity errors below 1e-3 from 11.65 s, distances from 9.6 s (test_cfsfc: 11.61,
    # 9.57 at save_dt 0.01); final 3.6e-8 and 3.9e-9
    verr = ds["velocity_error"].values[:, 1:].max(axis=1)
    derr = np.abs(ds["distance_error"].values).max(axis=1)
    tv = t[np.flatnonzero(verr >= 1e-3)[-1] + 1]
    td = t[np.flatnonzero(derr >= 1e-3)[-1] + 1]
    assert 11.0 < tv < 12.5 and 9.0 < td < 10.5, (tv, td)
    assert f"{tv:.4g} s" in cl[0].measured and f"{td:.4g} s" in cl[1].measured
    assert verr[-1] < 1e-7 and derr[-1] < 1e-8


def test_hierarchical_claims_and_cruise_lag(results):
    result = results("ch3-hierarchical")
    ds = result.dataset
    cl = claims(result)
    assert len(cl) == 4 and all(c.holds for c in cl), cl
    eps, vbar = 0.05, np.array([1.0, 1.2, 1.4, 1.6, 1.8])
    t, p = ds["time"].values, ds["position"].values
    r = np.linalg.norm(p[:, 0] - [5.0, 3.0], axis=-1)
    assert eps <= r[-1] <= eps * (1 + 1e-6)  # gamma stops the leader at the dead zone's edge
    for w in ([3.0, 0.0], [4.0, 2.0]):  # visited: switch at 2 eps_f; records 0.025 s apart
        assert np.linalg.norm(p[:, 0] - w, axis=-1).min() <= 2 * eps + 0.025
    # straight cruise before the first turn (t = 2.9 s): lag eps (1 + vbar_1/vbar_i)
    k = np.searchsorted(t, 2.5)
    lag = ds["goal_error"].values[k, 1:]
    np.testing.assert_allclose(lag, eps * (1 + 1.0 / vbar[1:]), rtol=1e-3)
    d = np.array(
        [
            np.linalg.norm(p[-1, i - 1] - p[-1, j - 1])
            for i, j in (map(int, e.split("-")) for e in FIG35)
        ]
    )
    dstar = np.array(
        [
            np.linalg.norm(SHAPE35[i - 1] - SHAPE35[j - 1])
            for i, j in (map(int, e.split("-")) for e in FIG35)
        ]
    )
    assert np.abs(d - dstar).max() <= eps  # 0.042
    assert 1.5 * eps < np.abs(ds["distance_error"].values).max() < 2 * eps  # 0.0857


def test_sliding_mode_claims_and_first_follower_band(results):
    result = results("ch3-sliding-mode")
    ds = result.dataset
    cl = claims(result)
    assert len(cl) == 3 and all(c.holds for c in cl), cl
    beta, dt = 3.0, 0.005
    vmax = np.array([0.1, 2.0])  # sup abs(p_1*') = sup abs([0.1, -2 sin t])
    band = (beta + vmax) * dt  # [0.0155, 0.025]
    t, p = ds["time"].values, ds["position"].values
    # e_2 = r_21 - r_21* from the positions (the law's own record must agree)
    e2 = (p[:, 1] - p[:, 0]) - (SHAPE35[1] - SHAPE35[0])
    np.testing.assert_allclose(ds["sliding_error"].values[:, 1], e2, atol=1e-12)
    after = t >= 0.5  # max abs(e_2(0)) / (beta - 2) = 0.5 s
    worst = np.abs(e2[after]).max(axis=0)
    assert np.all(worst <= band * (1 + 1e-9)) and np.all(worst >= (beta - vmax) * dt)
    np.testing.assert_allclose(worst, band, rtol=0.05)  # 0.01544, 0.02476
    # the leader integrates p_1*' by Euler: its drift is the Euler sum's, O(dt)
    tt = np.arange(0.0, 20.0 + dt / 2, dt)
    euler = np.stack(
        [2 + 0.1 * tt, 2 + np.concatenate([[0], np.cumsum(-2 * np.sin(tt[:-1]))]) * dt]
    )
    keep = np.round(tt / 0.025, 6) % 1 == 0
    drift = np.linalg.norm(euler.T[keep] - np.stack([2 + 0.1 * tt, 2 * np.cos(tt)]).T[keep], axis=1)
    np.testing.assert_allclose(ds["tracking_error"].values[:, 0], drift, atol=1e-9)
    assert drift.max() < 1.01 * dt  # about dt max abs(sin t)
    assert np.abs(ds["distance_error"].values[t >= 5]).max() < 0.04 < 0.5


def test_speed_profile_lemma_3_6_2(results):
    result = results("ch3-speed-profile")
    checks = {c.where.split(",")[0]: c for c in claims(result)}
    vbar, eps, sigma, alpha = 1.0, 0.05, 1.0, 0.1
    # (i), (ii) as stated fail: gamma stops both agents at eps_f; they hold in the band sense
    for k in ("(i)", "(ii)"):
        c = checks[f"Lemma 3.6.2 {k}"]
        assert not c.holds and "0.05 (eps_f = 0.05)" in c.measured
        assert checks[f"Lemma 3.6.2 {k} band"].holds
    # (iii) fails: the leader stops at p_1f, so both speeds end at 0, not vbar_1
    c3 = checks["Lemma 3.6.2 (iii)"]
    assert not c3.holds and "not vbar_1" in c3.measured
    ds = result.dataset
    assert ds["s_1"].values[-1] < 1e-9 and ds["s_2"].values[-1] < 1e-9
    # cruise: s_2 = s_1 at the lag r* with (vbar + (1 - f) alpha) (r - eps)/eps = vbar f
    f = lambda r: np.exp(-(r**2) / (2 * sigma**2))  # noqa: E731
    lag = brentq(
        lambda r: (vbar + (1 - f(r)) * alpha) * (r - eps) / eps - vbar * f(r), eps, 2 * eps
    )
    assert checks["Lemma 3.6.2 (iii) cruise"].holds
    assert f"s_1 = {vbar * f(lag):.5f}" in checks["Lemma 3.6.2 (iii) cruise"].measured  # 0.99504
    t = ds["time"].values
    n12 = np.linalg.norm(ds["delta_12"].values, axis=1)
    cruising = (t > 20) & (np.linalg.norm(ds["delta_1f"].values, axis=1) > 2 * eps)
    np.testing.assert_allclose(n12[cruising], lag, rtol=1e-6)  # 0.0997
    np.testing.assert_allclose(ds["s_1"].values[cruising], vbar * f(lag), rtol=1e-6)


def test_claim_texts_fit_the_report_table(results):
    for name in CH3:
        for c in claims(results(name)):
            assert "|" not in c.where + c.claim + c.measured, c


def test_reproduce_reports_the_failing_lemma_claim(tmp_path):
    page = reproduce_all(tmp_path, names=["ch3-speed-profile"], animation=False)
    assert page == tmp_path / "index.html" and page.stat().st_size > 1000
    report = (tmp_path / "report.md").read_text()
    rows = [line for line in report.splitlines() if line.startswith("| ch3-speed-profile")]
    assert len(rows) == 6 and all(row.count("|") == 7 for row in rows)
    assert any("Lemma 3.6.2 (iii)," in row and row.endswith("| NO |") for row in rows)
    assert (tmp_path / "ch3-speed-profile" / "speeds.png").stat().st_size > 1000


def test_formationkit_list_shows_all_six():
    out = CliRunner().invoke(app, ["list"], env={"COLUMNS": "240"})
    assert out.exit_code == 0, out.output
    for name in ["fig3.6", *CH3]:
        assert name in out.output
    assert set(builtin_names()) >= {"fig3.6", *CH3}
