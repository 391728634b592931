"""Deployment effects in the engine (formationkit.sim.deployment), against loops of our own."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from formationkit.deploy import Controller
from formationkit.errors import ScenarioError
from formationkit.scenarios import load_scenario, resolve
from formationkit.scenarios.build import build
from formationkit.sim import simulate, simulate_records
from formationkit.sim.deployment import DeployedLoop


def built(name="fig3.6", sets=()):
    source, text = resolve(name)
    scenario = load_scenario(text, source, list(sets))
    return scenario, build(scenario, source)


def run(name="fig3.6", sets=(), **kwargs):
    _, b = built(name, sets)
    return simulate(b.loop, b.state0, **{**b.run_kwargs, **kwargs})


def rk4_hold(plant):
    """``advance(t, x, u, dt, steps)``: ``steps`` RK4 steps of the plant under the held input
    ``u`` (the plant's rate compiled once, ``u`` an argument of it)."""
    rate = jax.jit(lambda t, x, u: plant.rate(t, x, u))

    def advance(t, x, u, dt, steps):
        for k in range(steps):
            tk = t + k * dt
            k1 = rate(tk, x, u)
            k2 = rate(tk + dt / 2, {n: x[n] + dt / 2 * k1[n] for n in x}, u)
            k3 = rate(tk + dt / 2, {n: x[n] + dt / 2 * k2[n] for n in x}, u)
            k4 = rate(tk + dt, {n: x[n] + dt * k3[n] for n in x}, u)
            x = {n: x[n] + dt / 6 * (k1[n] + 2 * k2[n] + 2 * k3[n] + k4[n]) for n in x}
        return x

    return advance


def test_an_empty_deployment_table_is_the_run_without_one_bit_for_bit():
    plain, empty = run(sets=[]), run(sets=["deployment={}"])
    for name in ("position", "control", "distance_error"):
        assert np.array_equal(np.asarray(plain[name]), np.asarray(empty[name]))
    assert not isinstance(built(sets=["deployment={}"])[1].loop, DeployedLoop)


@pytest.mark.parametrize("name", ["fig3.6", "fig5.4"])
def test_sampled_data_is_a_controller_held_over_rk4_steps_of_the_plant(name):
    """The law every period on the measurement then, its command held: a loop of our own."""
    period_steps, n_samples = 4, 25
    scenario, b = built(name, [f"deployment.period={4 * resolve_dt(name)}"])
    dt = scenario.simulation.dt
    t1 = n_samples * period_steps * dt
    result = simulate(b.loop, b.state0, t1, dt, save_dt=period_steps * dt)
    base = b.loop.loop
    ctl = Controller(base, (b.state0[0], b.state0[1][0]), period=period_steps * dt)
    advance = rk4_hold(base.plant)
    x = {k: jnp.asarray(v) for k, v in b.state0[0].items()}
    positions = [np.asarray(x["position"])]
    for s in range(n_samples):
        t = s * period_steps * dt
        u = ctl.step(t, ctl.measure(t, x))
        x = advance(t, x, jnp.asarray(u), dt, period_steps)
        positions.append(np.asarray(x["position"]))
    np.testing.assert_allclose(np.asarray(result["position"]), np.stack(positions), atol=1e-9)


def resolve_dt(name):
    return load_scenario(resolve(name)[1], name).simulation.dt


def test_a_constant_delay_feeds_the_law_the_measurement_of_q_periods_ago():
    q, n = 6, 120
    scenario, b = built("fig3.6", [f"deployment.delay={q * 0.005}"])
    dt = scenario.simulation.dt
    result = simulate(b.loop, b.state0, n * dt, dt, save_dt=dt)
    base = b.loop.loop
    ctl = Controller(base, (b.state0[0], b.state0[1][0]), period=dt)
    advance = rk4_hold(base.plant)
    x = {k: jnp.asarray(v) for k, v in b.state0[0].items()}
    history, positions = [], [np.asarray(x["position"])]
    for k in range(n):
        history.append(ctl.measure(k * dt, x))
        u = ctl.step(k * dt, history[max(0, k - q)])
        x = advance(k * dt, x, jnp.asarray(u), dt, 1)
        positions.append(np.asarray(x["position"]))
    np.testing.assert_allclose(np.asarray(result["position"]), np.stack(positions), atol=1e-9)


def channel_run(sets, samples=20000):
    """The relative-position channel's state after each of ``samples`` samples of fig3.6
    held still: which message each row used (its send index) and the values used."""
    _, b = built("fig3.6", sets)
    loop = b.loop
    x, (z, d) = b.state0

    def one(carry, k):
        z, d = carry
        noise = loop.noise_of_steps(jax.random.PRNGKey(3), jnp.reshape(k, (1,)))
        noise = jax.tree_util.tree_map(lambda a: a[0], noise)
        _, (z, d) = loop.before_step(k * 0.005, (x, (z, d)), noise)
        channel = d["channel"]["relative_position"]
        return (z, d), (channel["last_sent"], channel["last"])

    _, (sent, used) = jax.lax.scan(one, (z, d), jnp.arange(samples, dtype=jnp.uint32))
    truth = np.asarray(loop.observe(0.0, x).values["relative_position"])
    return np.asarray(sent), np.asarray(used), truth


def test_independent_loss_drops_the_stated_fraction_of_messages():
    sent, _, _ = channel_run(["deployment.loss=0.3"])
    fresh = sent == np.arange(len(sent))[:, None]  # the law used this sample's message
    assert abs(fresh.mean() - 0.7) < 4 * np.sqrt(0.21 / fresh.size)


def test_bursty_loss_has_the_gilbert_elliott_chains_loss_rate_and_burst_length():
    enter, leave = 0.05, 0.25
    sent, _, _ = channel_run([f"deployment.burst={{enter={enter}, leave={leave}}}"], 40000)
    lost = sent != np.arange(len(sent))[:, None]
    assert abs(lost.mean() - enter / (enter + leave)) < 0.02  # stationary share of bad
    runs = []
    for column in lost.T:  # lengths of the bursts of lost messages: geometric, mean 1/leave
        edges = np.flatnonzero(np.diff(np.r_[0, column.astype(int), 0]))
        runs += list(edges[1::2] - edges[::2])
    assert abs(np.mean(runs) - 1 / leave) < 0.15


def test_random_delay_gives_the_closed_form_age_of_the_newest_message():
    jitter = 3  # periods: each message's delay is uniform on 0..3
    sent, _, _ = channel_run([f"deployment.delay_jitter={jitter * 0.005}"])
    age = (np.arange(len(sent))[:, None] - sent)[50:]
    # P(age > a) = prod_{i=0..a} P(delay > i), P(delay > i) = (J - i) / (J + 1)
    tail = [np.prod([(jitter - i) / (jitter + 1) for i in range(a + 1)]) for a in range(jitter)]
    assert abs(age.mean() - sum(tail)) < 0.02
    assert age.max() == jitter


def test_outliers_move_a_fraction_of_the_rows_by_exactly_their_size():
    _, used, truth = channel_run(["deployment.outliers={fraction=0.1, size=2.0}"], 5000)
    error = np.linalg.norm(used - truth, axis=-1)
    hit = error > 1e-9
    assert abs(hit.mean() - 0.1) < 4 * np.sqrt(0.09 / hit.size)
    np.testing.assert_allclose(error[hit], 2.0, rtol=1e-12)


def test_saturation_bounds_the_applied_input():
    result = run(sets=["deployment.saturation={norm=0.5}"])
    speed = np.linalg.norm(np.asarray(result["control"]), axis=-1)
    assert speed.max() <= 0.5 + 1e-12 and np.isclose(speed.max(), 0.5)
    velocity = np.diff(np.asarray(result["position"]), axis=0) / 0.05
    assert np.linalg.norm(velocity, axis=-1).max() <= 0.5 + 1e-9
    per_axis = run(sets=["deployment.saturation={axis=0.3}"])
    assert np.abs(np.asarray(per_axis["control"])).max() <= 0.3 + 1e-12


@pytest.mark.parametrize("mode", ["stop", "freeze", "vanish"])
def test_a_failed_agent_stops_keeps_its_command_or_vanishes(mode):
    result = run(sets=[f'deployment.failures=[{{agent=3, time=10.0, mode="{mode}"}}]'])
    t = np.asarray(result.time)
    p = np.asarray(result["position"])[:, 2]
    after = t >= 10.0 + 0.05
    step = np.diff(p[after], axis=0)
    if mode == "freeze":  # constant velocity: equal steps, not zero
        np.testing.assert_allclose(step, np.broadcast_to(step[0], step.shape), atol=1e-12)
        assert np.linalg.norm(step[0]) > 1e-6
    else:
        np.testing.assert_allclose(step, 0.0, atol=1e-15)
    failed = np.asarray(result["failed"])
    assert failed[after, 2].all() and not failed[:, [0, 1, 3, 4]].any()


def test_a_delayed_run_is_differentiable_in_the_gains():
    _, b = built("fig3.6", ["deployment.delay=0.05", "simulation.duration=2.0"])

    def cost(gains):
        loop = jax.tree_util.tree_map(lambda a: a, b.loop)
        loop = eqx_set_gains(loop, gains)
        rec = simulate_records(loop, b.state0, 2.0, 0.005, save_dt=0.05)
        return jnp.sum(rec["distance_error"] ** 2)

    gains = jnp.asarray(b.loop.law.gains)
    grad = jax.grad(cost)(gains)
    step = 1e-6
    bumped = gains.at[4].add(step)
    numeric = (cost(bumped) - cost(gains.at[4].add(-step))) / (2 * step)
    assert np.isfinite(np.asarray(grad)).all()
    np.testing.assert_allclose(grad[4], numeric, rtol=1e-5)


def eqx_set_gains(loop, gains):
    import equinox as eqx

    return eqx.tree_at(lambda lp: lp.loop.law.gains, loop, gains)


BAD = [
    ("deployment.delay=-0.1", r"deployment.delay: .*>= 0"),
    ("deployment.loss=1.5", r"deployment.loss: .*<= 1"),
    ("deployment.period=0.0123", r"deployment.period: must be a whole multiple of the step"),
    ("deployment.delay=0.0123", r"deployment.delay: must be a whole multiple of the period"),
    ("deployment.failures=[{agent=9, time=1.0}]", r"failures\[0\].agent: must be one of 1..5"),
    ("deployment.failures=[{agent=2, time=99.0}]", r"failures\[0\].time: must be inside the run"),
    ('deployment.failures=[{agent=2, time=1.0, mode="explode"}]', r"failures\[0\].mode"),
    ("deployment.saturation={norm=1.0, axis=1.0}", r"deployment.saturation: .*exactly one"),
    ('deployment.kinds=["distance"]', r"deployment.kinds\[0\]: the law reads"),
    ("deployment.burst={enter=2.0, leave=0.1}", r"deployment.burst.enter"),
    ("deployment.dealy=0.1", r"deployment.dealy.*delay"),
]


@pytest.mark.parametrize("override, message", BAD, ids=[o for o, _ in BAD])
def test_bad_deployment_values_are_one_line_naming_the_field(override, message):
    with pytest.raises(ScenarioError, match=message) as err:
        built("fig3.6", [override])
    assert "\n" not in str(err.value) and str(err.value).startswith("fig3.6: ")


def test_the_adaptive_method_refuses_deployment_effects():
    with pytest.raises(ScenarioError, match=r"simulation.method: .*deployment effects"):
        built("fig3.6", ["deployment.delay=0.01", "simulation.method=adaptive"])


def test_the_scenario_format_example_table_runs():
    """docs/scenario-format.md's [deployment] example, merged into fig3.6, runs 2 s."""
    import re
    import tomllib
    from pathlib import Path

    guide = (Path(__file__).parents[1] / "docs" / "scenario-format.md").read_text()
    section = guide.split("## Deployment effects", 1)[1]
    table = tomllib.loads(re.search(r"```toml\n(.*?)```", section, re.S).group(1))["deployment"]
    source, text = resolve("fig3.6")
    scenario = load_scenario(text, source).with_changes(
        {"deployment": table, "simulation": {"duration": 12.0}}
    )
    b = build(scenario, "example")
    result = simulate(b.loop, b.state0, **b.run_kwargs)
    assert np.isfinite(np.asarray(result["position"])).all()
    assert np.asarray(result["failed"])[-1].tolist() == [0, 0, 1, 0, 0]
