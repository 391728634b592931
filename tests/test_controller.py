"""A law in a vehicle's own loop: Controller and AgentController (formationkit.deploy)."""

from __future__ import annotations

import jax
import jax.monitoring
import numpy as np
import pytest

from formationkit.deploy import AgentController, Controller
from formationkit.errors import FormationError
from formationkit.scenarios import builtin_names
from formationkit.sim import Euler, simulate


def euler_plant(loop):
    """x + dt f(t, x, u): the vehicles a test steps itself."""
    plant = loop.plant
    rate = jax.jit(lambda t, x, u: plant.rate(t, x, u))

    def advance(t, x, u, dt):
        r = rate(t, x, u)
        return {k: np.asarray(x[k] + dt * r[k]) for k in x}

    return advance


def one_scenario_per_law() -> list[str]:
    """The first built-in scenario of each law, the unicycles' adapter, and fig3.6; fig5.4 for
    station keeping (the first, ch5-3d, compiles twice as long)."""
    from formationkit.scenarios import load_scenario, resolve

    chosen, laws = ["fig5.4"], {"station_keeping"}
    for name in builtin_names():
        law = load_scenario(resolve(name)[1], name).law.name
        if law not in laws or name in ("fig3.6", "ch3-unicycles"):
            laws.add(law)
            chosen.append(name)
    return chosen


@pytest.mark.slow
@pytest.mark.parametrize("name", one_scenario_per_law())
def test_the_agent_controllers_side_by_side_give_the_formations_commands(name):
    """Each agent fed only its own rows gives the whole formation's command, every step
    (every built-in law; tests/test_controller.py ran all 24 built-ins when it was written)."""
    whole = Controller.from_scenario(name)
    loop = whole.loop
    agents = [AgentController(loop, a, period=whole.period) for a in range(1, loop.n_agents + 1)]
    advance = euler_plant(loop)
    x = {k: np.asarray(v) for k, v in whole._x0.items()}
    y = whole.measure(0.0, x)
    whole.reset(y)
    for agent in agents:
        agent.reset(agent.local(y))
    for k in range(30):
        t = k * whole.period
        y = whole.measure(t, x)
        u = whole.step(t, y)
        mine = np.stack([agent.step(t, agent.local(y)) for agent in agents])
        assert np.all(np.isfinite(u))
        np.testing.assert_allclose(mine, u, rtol=1e-12, atol=1e-12, err_msg=f"step {k}")
        x = advance(t, x, u, whole.period)
    # and each agent's state is its rows of the formation's (the others' leaves whole)
    whole_leaves = jax.tree_util.tree_leaves(whole.state)
    for agent in agents:
        mine = jax.tree_util.tree_leaves(agent.state)
        for a, b, own in zip(mine, whole_leaves, agent._own, strict=True):
            expected = b[agent.agent - 1] if own else b
            if own or loop.n_agents == 1:
                np.testing.assert_allclose(a, expected, rtol=1e-12, atol=1e-12)


@pytest.fixture(scope="module")
def fig36():
    """fig3.6's Controller, compiled once for the tests below (each resets it first)."""
    return Controller.from_scenario("fig3.6")


def test_an_agent_is_fed_the_rows_it_measures_and_no_other(fig36):
    whole = fig36
    sensor = whole.loop.sensor
    for a in range(1, 6):
        agent = AgentController(whole.loop, a, period=whole.period)
        assert agent.links, a
        for kind, row in agent.links:
            if kind == "relative_position":
                assert sensor.edges[row][0] == a  # edge (i, j) is measured by agent i
                assert row in whole.rows[kind]
            else:
                assert (kind, row) == ("own_position", a - 1)
        assert sum(s[0] for s in agent.layout.values()) == len(agent.links)
    # every row the law reads is some agent's, once
    every = [link for a in range(1, 6) for link in AgentController(whole.loop, a, period=0.1).links]
    declared = [(k, r) for k, rows in whole.rows.items() for r in rows]
    assert sorted(every) == sorted(declared)


def test_a_controller_in_your_own_loop_reproduces_the_simulators_euler_run():
    """Sampled at the step dt, the law in a loop of one's own is the engine's Euler run."""
    whole = Controller.from_scenario("fig3.6", ["simulation.duration=2.0"])
    loop, dt = whole.loop, whole.period
    run = simulate(loop, (whole._x0, whole.state), 2.0, dt, solver=Euler(), save_dt=dt)
    advance = euler_plant(loop)
    x = {k: np.asarray(v) for k, v in whole._x0.items()}
    positions = [x["position"]]
    for k in range(round(2.0 / dt)):
        u = whole.step_positions(k * dt, x["position"])
        x = advance(k * dt, x, u, dt)
        positions.append(x["position"])
    np.testing.assert_allclose(np.stack(positions), np.asarray(run["position"]), atol=1e-12)


def test_a_step_compiles_nothing_for_any_time_or_input_type(fig36):
    whole = fig36
    whole.reset()
    agent = AgentController(whole.loop, 3, period=whole.period)
    y = whole.measure(0.0, whole._x0)
    agent.reset(agent.local(y))
    assert (whole.traces, agent.traces) == (3, 2)
    compiles = []

    def listen(name, duration, **kwargs):
        if name == "/jax/core/compile/backend_compile_duration":
            compiles.append(name)

    jax.monitoring.register_event_duration_secs_listener(listen)
    p = np.asarray(whole._x0["position"])
    for k in range(1000):
        t = [k * 0.01, k, np.float32(k * 0.01), np.int64(k)][k % 4]
        as_list = {kind: v.tolist() for kind, v in y.items()}
        as_f32 = {kind: v.astype(np.float32) for kind, v in y.items()}
        whole.step(t, [y, as_list, as_f32][k % 3])
        whole.step_positions(t, p.tolist() if k % 2 else p.astype(np.float32))
        agent.step(t, agent.local(y), dt=[0.01, 1][k % 2])
    assert compiles == [] and (whole.traces, agent.traces) == (3, 2)


def test_a_unicycle_controller_returns_the_vehicles_speed_and_turn_rate():
    """A velocity law on unicycles: step_state gives (v, omega) through the scenario's adapter."""
    whole = Controller.from_scenario("ch3-unicycles")
    assert whole.vehicle_input.names == ("v", "omega") and whole.input.names == ()
    x = {k: np.asarray(v) for k, v in whole._x0.items()}
    x["heading"] = np.linspace(0.1, 1.0, whole.n_agents)
    law_u = whole.step(0.0, whole.measure(0.0, x))
    whole.reset()
    vehicle_u = whole.step_positions(0.0, x["position"], headings=x["heading"])
    expected = whole.loop.plant.wrapped_command(x, law_u)
    np.testing.assert_allclose(vehicle_u, np.asarray(expected), atol=1e-12)
    assert vehicle_u.shape == (whole.n_agents, 2)


BAD = [
    (lambda c: c.step(0.0, {}), r"measurements: missing 'own_position'"),
    (lambda c: c.step(0.0, {"bearing": 1}), r"measurements: missing"),
    (
        lambda c: c.step(0.0, {**c.measure(0.0, c._x0), "distance": [1.0]}),
        r"measurements: unknown kind 'distance'",
    ),
    (
        lambda c: c.step(0.0, {**c.measure(0.0, c._x0), "relative_position": np.ones((3, 2))}),
        r"measurements.relative_position: must have shape \(4, 2\), got \(3, 2\)",
    ),
    (
        lambda c: c.step(0.0, {**c.measure(0.0, c._x0), "own_position": ["a", "b"]}),
        r"measurements.own_position: must be numbers",
    ),
    (lambda c: c.step(0.0, [1, 2]), r"measurements: must be a dict"),
    (lambda c: c.step_positions(0.0, np.ones((4, 2))), r"state.position: must have shape \(5, 2\)"),
    (lambda c: c.step_positions(0.0, np.ones((5, 2)), headings=np.ones(5)), r"headings: the plant"),
    (lambda c: c.step_state(0.0, {"pos": 1}), r"state: missing 'position'"),
    (lambda c: Controller(c.loop, (c._x0, c.state), period=0.0), r"period: must be > 0"),
    (lambda c: Controller(c.loop, (c._x0, c.state), period=True), r"period: must be a number"),
    (lambda c: AgentController(c.loop, 6, period=0.1), r"agent: must be one of 1..5, got 6"),
    (lambda c: AgentController(c.loop, 1.0, period=0.1), r"agent: must be an agent number"),
    (lambda c: AgentController(c.loop, 2, period=0.1).step(0.0, {}), r"reset\(first measurement\)"),
]


@pytest.mark.parametrize("call, message", BAD, ids=[m for _, m in BAD])
def test_bad_input_is_one_line_naming_the_field(fig36, call, message):
    whole = fig36
    whole.reset()
    with pytest.raises(FormationError, match=message) as err:
        call(whole)
    assert "\n" not in str(err.value)
