"""Range-only target capture on the engine, thesis sections 6.2-6.3 and 6.5 (Figs 6.4-6.6)."""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np
import pytest

from formationkit.analysis.claims_ch6 import capture_time
from formationkit.control.range_capture import range_coordinates, theta_epsilon
from formationkit.sim import check_locality, simulate
from tests.test_cli import assert_refused, cli
from tests.test_station_keeping import built, run


def test_the_range_slope_is_minus_cos_theta_T():
    """The sensor's station_range_slope is -cos(theta_T) of (6.3), at random states."""
    b = built("ch6-capture-true-rate")
    rng = np.random.default_rng(5)
    target = np.array([20.0, 30.0])
    for _ in range(20):
        x = {
            "position": jnp.asarray(rng.uniform(-30, 50, (1, 2))),
            "heading": jnp.asarray(rng.uniform(0, 2 * np.pi, 1)),
        }
        y = b.loop.observe(0.0, x)
        d, theta = range_coordinates(x["position"], x["heading"], target)
        np.testing.assert_allclose(np.asarray(y.take("station_range", 0)), np.asarray(d)[0])
        slope = float(y.take("station_range_slope", 0))
        assert slope == pytest.approx(-float(np.cos(theta[0])), abs=1e-12)


@pytest.mark.parametrize("name", ["fig6.4", "ch6-capture-true-rate"])
def test_the_law_reads_the_range_alone(name):
    """Two vehicles ranging to one target: each vehicle's command and filter depend on itself
    alone (check_locality), and translating the target and the starts together, or rotating
    them with the headings, gives the same ranges and commands: no position enters the law."""
    b = built(name, "initial.positions=[[0, 0], [40, 5]]", "initial.headings=[0.3, 2.0]")
    x0, z0 = b.state0
    report = check_locality(b.loop, (x0, z0), t=0.5)
    assert report["dependencies"] == {1: [1], 2: [2]}
    c, s = np.cos(0.7), np.sin(0.7)
    R = np.array([[c, -s], [s, c]])
    moved = built(
        name,
        f"world.stations={(np.array([[20.0, 30.0]]) @ R.T + [-4.0, 9.0]).tolist()}",
        f"initial.positions={(np.array([[0.0, 0], [40, 5]]) @ R.T + [-4.0, 9.0]).tolist()}",
        "initial.headings=[1.0, 2.7]",
    )
    kwargs = dict(t1=10.0, dt=1e-3, save_dt=0.1)
    a = simulate(b.loop, b.state0, **kwargs)
    m = simulate(moved.loop, moved.state0, **kwargs)
    np.testing.assert_allclose(m["range"], a["range"], atol=1e-9)
    np.testing.assert_allclose(m["control"], a["control"], atol=1e-9)


def test_fig6_4_captures_and_stops():
    """The thesis's setting (6.22) with theta_h(0) = 0: inside eps_d at 25.3 s (the thesis: about
    22 s from an unstated heading), stopped from then on; theta_T approaches 2 pi - theta_eps."""
    b, tr = run("fig6.4", "simulation.duration=40")
    t = tr.time
    d = tr["range"][:, 0]
    t_cap = capture_time(t, d, 0.2)
    assert 24.0 < t_cap < 27.0
    after = t > t_cap
    assert np.all(tr["control"][after, 0] == 0) and np.all(d[after] <= 0.2)
    assert d[after].min() > 0.19  # stopped on entering: one step of 2 mm at most
    target = np.array([20.0, 30.0])
    _, theta = range_coordinates(tr["position"][:, 0], tr["heading"][:, 0], target)
    before = np.asarray(theta)[(t > 20) & (t < t_cap - 1)]
    assert np.abs(before - (2 * np.pi - theta_epsilon(3.0, 0.1))).max() < np.radians(2)


def test_the_capture_time_converges_with_the_step():
    """The stop at eps_d and the sgn switches make the loop discontinuous: RK4's capture time
    moves by at most one step as dt halves (a stated convergence study, not event location)."""
    times = {}
    for dt in (2e-3, 1e-3, 5e-4):
        b = built("fig6.4", "simulation.duration=30", "simulation.save_dt=0.002")
        tr = simulate(b.loop, b.state0, 30.0, dt, save_dt=0.002)
        times[dt] = capture_time(tr.time, tr["range"][:, 0], 0.2)
    assert abs(times[2e-3] - times[5e-4]) <= 2 * 2e-3 + 1e-9, times
    assert abs(times[1e-3] - times[5e-4]) <= 2 * 1e-3 + 1e-9, times


def test_the_true_and_the_filtered_range_rate_capture_alike():
    """At alpha = 20 the filtered z of (6.15) follows d_AT' closely: capture within 0.1 s."""
    _, filtered = run("fig6.4", "simulation.duration=40")
    _, true = run("ch6-capture-true-rate", "simulation.duration=40")
    t1 = capture_time(filtered.time, filtered["range"][:, 0], 0.2)
    t2 = capture_time(true.time, true["range"][:, 0], 0.2)
    assert abs(t1 - t2) < 0.1


@pytest.mark.parametrize(
    "name, kinds",
    [
        ("fig6.4", {"station_range"}),
        ("ch6-capture-true-rate", {"station_range", "station_range_slope"}),
    ],
)
def test_the_sensor_measures_what_the_law_reads_and_nothing_else(name, kinds):
    """The filtered law (6.16) measures the range alone; the true-rate law (6.7) also the range's
    slope along the heading. No own_position row is computed for either."""
    b = built(name)
    x0, _ = b.state0
    assert {kind for kind, _ in b.loop.plan()} == kinds
    assert set(b.loop.observe(0.0, x0).values) == kinds


BAD = [
    ("fig6.4", ["law.eps_d=0"], ["law.eps_d", "> 0"]),
    ("fig6.4", ["law.eps_theta=0"], ["law.eps_theta", "(0, 1)"]),
    ("fig6.4", ["law.eps_theta=1.5"], ["law.eps_theta", "(0, 1)"]),
    ("fig6.4", ["law.gamma=0"], ["law.gamma", "> 0"]),
    ("fig6.4", ["law.gamma=-2"], ["law.gamma", "> 0"]),
    ("fig6.4", ["law.vbar=0"], ["law.vbar", "> 0"]),
    ("fig6.4", ["law.alpha=-1"], ["law.alpha", "> 0"]),
    ("fig6.4", ["initial.positions=[[20.1, 30]]"], ["initial.positions", "inside B_eps_d"]),
    ("fig6.4", ["world.stations=[[20, 30], [0, 5]]"], ["world.stations", "one target"]),
    ("fig6.4", ["initial.headings=[0, 1]"], ["initial.headings", "one heading per vehicle"]),
    ("fig6.4", ["law.range_rate=guess"], ["law.range_rate", "filtered"]),
    ("fig5.4", ["initial.headings=[0]"], ["initial.headings", "no heading"]),
]


@pytest.mark.parametrize("case", BAD, ids=[f"{c[0]}:{c[1][0].split('=')[0]}" for c in BAD])
def test_bad_chapter6_setting(case, tmp_path, monkeypatch, capsys):
    scenario, settings, words = case
    out = tmp_path / "out"
    args = [a for s in settings for a in ("--set", s)]
    code, _, stderr = cli(monkeypatch, capsys, "run", scenario, *args, "--out", out)
    assert_refused(code, stderr, words, out, source=scenario)
