"""Range-only target capture on the engine, thesis sections 6.2-6.3 and 6.5 (Figs 6.4-6.6)."""

from __future__ import annotations

import equinox as eqx
import jax.numpy as jnp
import numpy as np
import pytest

from formationkit.analysis.claims_ch6 import capture_time
from formationkit.control.range_capture import range_coordinates, theta_epsilon
from formationkit.sim import check_locality, simulate
from tests.test_cli import assert_refused, assert_run_refused, cli
from tests.test_station_keeping import built, run


def off_rest(state0, name):
    """The state with the filter started 0.01 above its input, so z(0) = -0.01 alpha.

    At rest, z(0) = 0 exactly: sgn(z) of (6.16), (6.21) at the first step then hangs on the
    last bit of the range in each frame, and one step of omega = +-sigma parts two runs that
    should be equal by rounding alone."""
    x0, z0 = state0
    return x0, {**z0, name: z0[name] + 0.01}


def rigid(points, angle, shift):
    """``points`` rotated by ``angle`` and shifted by ``shift``, as a list for --set."""
    c, s = np.cos(angle), np.sin(angle)
    return (np.asarray(points, float) @ np.array([[c, -s], [s, c]]).T + shift).tolist()


def assert_same_runs(first, second, state_name, names):
    """The two built scenarios run alike for 10 s: ``names`` equal to 1e-9 (filters off rest)."""
    kwargs = dict(t1=10.0, dt=1e-3, save_dt=0.1)
    a = simulate(first.loop, off_rest(first.state0, state_name), **kwargs)
    b = simulate(second.loop, off_rest(second.state0, state_name), **kwargs)
    for name in names:
        np.testing.assert_allclose(b[name], a[name], atol=1e-9)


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
    moved = built(
        name,
        f"world.stations={rigid([[20, 30]], 0.7, [-4.0, 9.0])}",
        f"initial.positions={rigid([[0, 0], [40, 5]], 0.7, [-4.0, 9.0])}",
        "initial.headings=[1.0, 2.7]",
    )
    assert_same_runs(b, moved, "zeta", ("range", "control"))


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


@pytest.mark.parametrize("name", ["fig6.4", "fig6.7"])
def test_the_law_made_in_python_from_its_params_is_the_built_one(name):
    """The constructors take the checked Params (the gains as they are) and what the scenario
    built of the world: the true targets, and for station keeping the distances d_i*."""
    from formationkit.scenarios import load_scenario, resolve

    law = built(name).loop.law
    source, text = resolve(name)
    params = type(law).Params(**load_scenario(text, source).law.params())
    world = (law.d_star,) if name == "fig6.7" else ()
    assert eqx.tree_equal(type(law)(params, *world, law.true_targets), law)


BAD = [
    ("fig6.4", ["law.eps_d=0"], ["law.eps_d", "> 0"]),
    ("fig6.4", ["law.eps_theta=0"], ["law.eps_theta", "> 0"]),
    ("fig6.4", ["law.eps_theta=1.5"], ["law.eps_theta", "< 1"]),
    ("fig6.4", ["law.eps_theta=nan"], ["law.eps_theta", "finite"]),
    ("fig6.4", ["law.gamma=0"], ["law.gamma", "> 0"]),
    ("fig6.4", ["law.gamma=-2"], ["law.gamma", "> 0"]),
    ("fig6.4", ["law.vbar=0"], ["law.vbar", "> 0"]),
    ("fig6.4", ["law.alpha=-1"], ["law.alpha", "> 0"]),
    ("fig6.4", ["initial.positions=[[20.1, 30]]"], ["initial.positions", "inside B_eps_d"]),
    ("fig6.4", ["world.stations=[[20, 30], [0, 5]]"], ["world.stations", "one target"]),
    ("fig6.4", ["initial.headings=[0, 1]"], ["initial.headings", "one heading per"]),
    ("fig6.4", ["law.range_rate=guess"], ["law.range_rate", "filtered"]),
    ("fig5.4", ["initial.headings=[0]"], ["initial.headings", "no heading"]),
]


# ------------------------------------------------------------- station keeping (6.17)-(6.21)


def test_range_error_closed_forms():
    """e_A = ||D - D*|| / sqrt(M) (6.18) and ||D - D*||_inf (Remark 6.4.1) at a known point."""
    stations = np.array([[20.0, 20], [25, 20], [23, 25]])
    p = np.array([10.0, 5.0])
    d = np.linalg.norm(p - stations, axis=1)
    d_star = np.linalg.norm(np.array([23.0, 22]) - stations, axis=1)
    for norm, expected in (
        ("2", np.linalg.norm(d - d_star) / np.sqrt(3)),
        ("inf", np.abs(d - d_star).max()),
    ):
        b = built("fig6.7", f"law.norm={norm}", "initial.positions=[[10, 5]]")
        x0, _ = b.state0
        assert float(b.loop.law.error(b.loop.observe(0.0, x0))[0]) == pytest.approx(expected)


def test_station_keeping_reads_ranges_alone():
    """check_locality on two vehicles, and the same commands with the stations, the targets
    and the starts moved rigidly (no position enters the law: it holds d_i* only)."""
    b = built(
        "fig6.7",
        "initial.positions=[[0, 0], [40, 5]]",
        "initial.headings=[0.3, 2.0]",
        "law.target_points=[23, 22]",
    )
    report = check_locality(b.loop, b.state0, t=0.5)
    assert report["dependencies"] == {1: [1], 2: [2]}
    assert {kind for kind, _ in b.loop.plan()} == {"station_range"}
    shift = [7.0, -3.0]
    m = built(
        "fig6.7",
        f"world.stations={rigid([[20, 20], [25, 20], [23, 25]], -1.1, shift)}",
        f"law.target_points={rigid([[23, 22]], -1.1, shift)[0]}",
        f"initial.positions={rigid([[0, 0], [40, 5]], -1.1, shift)}",
        "initial.headings=[-0.8, 0.9]",
    )
    assert_same_runs(b, m, "zeta_e", ("range_error", "control"))


@pytest.mark.slow
def test_fig6_7_reaches_the_target_slowly():
    """From [0, 0] the law reaches e_A <= eps_d at about 257 s and stops 0.28 m from p_A*; on
    the way v stays near 0.16 m/s, the slow fixed point of (6.20), not vbar = 2."""
    from formationkit.analysis import check_claims
    from formationkit.runner import run_scenario

    result = run_scenario("fig6.7")
    reached, speed = check_claims("fig6.7", result.dataset, 10.0)
    assert reached.holds and not speed.holds
    ds = result.dataset
    t = ds["time"].values
    t_in = capture_time(t, ds["range_error"].values[:, 0], 0.2)
    assert 240 < t_in < 275
    assert ds["tracking_error"].values[-1, 0] < 0.4
    v = ds["control"].values[(t > 20) & (t < 150), 0, 0]
    # the slow fixed point: x = 1 - sigma(x) with sigma of (6.8), x = v / vbar, near 0.08
    assert np.all(np.abs(v / 2.0 - 0.08) < 0.01)


BAD += [  # station keeping (6.18)-(6.21)
    ("fig6.7", ["world.stations=[[20, 20], [25, 20]]"], ["world.stations", "more than 2"]),
    ("fig6.7", ["world.stations=[[0, 0], [1, 1], [3, 3]]"], ["world.stations", "collinear"]),
    ("fig6.7", ["law.target_distances=[[1, 2]]", "law.target_points=null"], ["law.target"]),
    ("fig6.7", ["initial.positions=[[23, 22]]"], ["initial.positions", "inside"]),
    ("fig6.7", ["law.norm=1"], ["law.norm"]),
    ("fig6.7", ["law.eps_theta=-0.1"], ["law.eps_theta", "> 0"]),
    ("fig6.7", ["law.gamma=0"], ["law.gamma", "> 0"]),
    ("fig6.7", ["law.target_distances=[[1, 2, 3]]"], ["law.target_distances", "both"]),
]


@pytest.mark.parametrize("case", BAD, ids=[f"{c[0]}:{c[1][0].split('=')[0]}" for c in BAD])
def test_bad_chapter6_setting(case, tmp_path, monkeypatch, capsys):
    assert_run_refused(monkeypatch, capsys, tmp_path, *case)


def test_a_negative_target_distance_is_refused_by_the_params(tmp_path, monkeypatch, capsys):
    """d_i* >= 0 is a constraint of the Params' field: the scenario names the entry."""
    from importlib import resources

    text = (resources.files("formationkit.scenarios") / "thesis" / "fig6.7.toml").read_text()
    old = "target_points = [[23, 22]]"
    assert old in text
    path = tmp_path / "case.toml"
    path.write_text(text.replace(old, "target_distances = [[3.6, -2.8, 3.2]]"))
    out = tmp_path / "out"
    code, _, stderr = cli(monkeypatch, capsys, "run", path, "--out", out)
    assert_refused(code, stderr, ["law.target_distances[0][1]", ">= 0", "-2.8"], out)


def test_a_sampled_range_is_held_between_samples():
    """sample_period = 0.1: the range the law uses equals the true range at every multiple of
    0.1 s and is constant in between; the vehicle still captures (at 24.7 s), and the stop
    waits for a sample, so it ends inside the disc (0.11 m from the target)."""
    b, tr = run(
        "fig6.4", "law.sample_period=0.1", "simulation.duration=30", "simulation.save_dt=0.01"
    )
    t = tr.time
    true_d = np.linalg.norm(tr["position"][:, 0] - [20.0, 30.0], axis=-1)
    held = tr["range"][:, 0]
    on = np.isclose((t + 1e-9) % 0.1, 0.0, atol=1e-6)
    np.testing.assert_allclose(held[on], true_d[on], atol=1e-9)
    changes = t[1:][np.diff(held) != 0]  # record times at which the held range moved
    assert changes.size > 100
    assert np.all(np.isclose((changes + 0.05) % 0.1, 0.05, atol=1e-6))  # multiples of 0.1 s
    inside = np.flatnonzero(true_d <= 0.2)
    assert inside.size and 24.0 < t[inside[0]] < 26.0
    assert true_d[-1] < 0.2 - 0.05


def test_the_sampled_law_refuses_the_adaptive_method(tmp_path, monkeypatch, capsys):
    out = tmp_path / "out"
    code, _, stderr = cli(
        monkeypatch, capsys, "run", "fig6.4", "--set", "law.sample_period=0.1",
        "--set", "simulation.method=adaptive", "--out", out,
    )  # fmt: skip
    assert_refused(code, stderr, ["method", "rk4"], out)


def test_a_sweep_of_starts_and_headings_runs_each_with_its_own_heading(tmp_path):
    """Sweeping initial.positions with initial.headings: every run starts with its own heading
    (the start is written into that run's plant state), as single runs do."""
    from formationkit.sweep import open_sweep, run_sweep

    path = tmp_path / "s.toml"
    path.write_text(
        'name = "s"\nbase = "fig6.4"\nset = ["simulation.duration=40", "simulation.save_dt=0.05"]\n'
        "tolerance = 0.2\ntransient = 0.0\n[vary]\n"
        '"initial.headings" = { values = [[0.0], [2.0]] }\n'
        '"initial.positions" = { values = [[[0, 0]], [[5, -3]]] }\n'
    )
    run_sweep(path, tmp_path / "out", workers=0, quiet=True, progress=lambda done, total: None)
    ds = open_sweep(tmp_path / "out")
    got = ds["tracking_settling_time"].values
    for k in range(got.size):
        start = np.asarray(ds["initial.positions"].values[k], float).tolist()
        heading = float(np.asarray(ds["initial.headings"].values[k])[0])
        _, tr = run(
            "fig6.4",
            f"initial.positions={start}",
            f"initial.headings=[{heading}]",
            "simulation.duration=40",
            "simulation.save_dt=0.05",
        )
        alone = capture_time(tr.time, tr["tracking_error"][:, 0], 0.2)
        assert got[k] == pytest.approx(alone, abs=0.051), (start, heading)
    assert len(set(np.round(got, 2))) == 4  # four different captures


@pytest.mark.slow
def test_the_capture_time_experiment(tmp_path):
    """make reproduce's chapter-6 experiment: every heading captures; the quickest heading is
    the one closest to the bearing of the target (56.3 deg) and its time that of a straight
    run at vbar, (norm(p_T) - eps_d) / vbar = 17.93 s, plus the turn; the figures exist."""
    from formationkit.analysis.experiments_ch6 import capture_times

    claims = capture_times(tmp_path)
    assert all(c.holds for c in claims)
    ds_folder = tmp_path / "ch6-capture"
    assert (ds_folder / "capture-times.png").stat().st_size > 0
    assert (ds_folder / "phase-portrait.png").stat().st_size > 0
    from formationkit.sweep import open_sweep

    ds = open_sweep(ds_folder / "headings-filtered")
    t = ds["tracking_settling_time"].values
    headings = np.degrees(np.asarray(ds["initial.headings"].values, float)[:, 0])
    straight = (np.hypot(20, 30) - 0.2) / 2.0
    assert straight <= t.min() < straight + 0.5
    assert abs(headings[np.argmin(t)] - np.degrees(np.arctan2(30, 20))) < 5.1
