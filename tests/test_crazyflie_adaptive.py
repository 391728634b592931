"""Chapter 4's adaptive law on Crazyflies: the feedforward setpoint, the adapter a scenario
picks, and the estimate of the firmware's thrust error (``ch4-crazyflies``)."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

pytest.importorskip("crazyflow")

from formationkit.dynamics.crazyflie import Crazyflie  # noqa: E402
from formationkit.dynamics.crazyflie_setpoints import (  # noqa: E402
    AccelerationSetpoint,
    VelocitySetpoint,
)
from formationkit.errors import ScenarioError  # noqa: E402


def _built(name, sets=()):
    from formationkit.scenarios import load_scenario, resolve
    from formationkit.scenarios.build import build

    source, text = resolve(name)
    return build(load_scenario(text, source, list(sets)), source)


def test_feedforward_setpoint_is_the_measured_state_with_the_command():
    plant = Crazyflie(2, 3)
    x = plant.initial_state([[0, 0, 1.0], [1, 2, 1.5]], velocity=[[0.1, 0, 0], [0, 0.2, -0.1]])
    u = jnp.asarray([[0.5, 0.0, 0.1], [0.0, -0.3, 0.0]])
    sp = AccelerationSetpoint(plant, "feedforward").wrapped_command(x, u)
    np.testing.assert_array_equal(sp[:, :3], x["position"])
    np.testing.assert_array_equal(sp[:, 3:6], x["velocity"])
    np.testing.assert_array_equal(sp[:, 6:9], u)
    sp = VelocitySetpoint(plant, "feedforward").wrapped_command(x, u)
    np.testing.assert_array_equal(sp[:, :3], x["position"])
    np.testing.assert_array_equal(sp[:, 3:6], u)
    np.testing.assert_array_equal(sp[:, 6:9], np.zeros((2, 3)))


def test_feedforward_leaves_the_firmwares_position_loop_idle():
    """The firmware latches the setpoint once per engine step (dt = 1 / state_rate), at its
    start: its position and velocity errors are then zero, so its integral never moves, and
    the commanded acceleration is flown open loop (the drone climbs on the thrust surplus
    of the firmware's model, ch4-crazyflies' alpha)."""
    adapter = AccelerationSetpoint(Crazyflie(1, 3), "feedforward")
    x = adapter.initial_state([[0.0, 0.0, 1.0]])
    u = jnp.asarray([[0.4, 0.0, 0.0]])

    def step(x, k):
        x = adapter.advance(k * 0.01, x, u, 0.01)
        return x, x

    xs = jax.lax.scan(step, x, jnp.arange(50))[1]
    np.testing.assert_array_equal(xs["onboard_position_integral"], 0.0)
    velocity = np.asarray(xs["velocity"][:, 0])
    assert velocity[-1, 2] > 1.0  # 0.5 s of a thrust surplus of a few m/s^2: climbing
    assert 0.1 < velocity[-1, 0] < 0.4  # the commanded 0.4 m/s^2 x 0.5 s, lagged by the attitude


def test_only_the_feedforward_acceleration_setpoint_declares_an_input_gain():
    plant = Crazyflie(3, 2)
    np.testing.assert_array_equal(
        AccelerationSetpoint(plant, "feedforward").input_gain(),
        np.broadcast_to(np.eye(2), (3, 2, 2)),
    )
    for setpoint in ("integrated", "measured"):
        assert AccelerationSetpoint(plant, setpoint).input_gain() is None
    assert VelocitySetpoint(plant, "feedforward").input_gain() is None


def test_the_scenario_names_which_adapter_a_law_of_any_order_drives():
    built = _built("ch4-crazyflies", ["simulation.duration=0.1"])
    assert type(built.loop.plant) is AccelerationSetpoint
    assert built.loop.plant.setpoint == "feedforward"
    with pytest.raises(ScenarioError) as err:
        _built("ch4-crazyflies", ['plant.adapter.model="crazyflie_jerk_setpoint"'])
    assert err.value.field == "plant.adapter.model"
    assert "crazyflie_velocity_setpoint, crazyflie_acceleration_setpoint" in str(err.value)
    with pytest.raises(ScenarioError) as err:  # r = 1 through the velocity one: no beta
        _built("ch4-crazyflies", ['plant.adapter.model="crazyflie_velocity_setpoint"'])
    assert err.value.field == "plant.model"
    assert "no input gain" in str(err.value)


def test_the_adaptive_law_estimates_the_thrust_surplus_and_tracks():
    """Over 8 s the estimate alpha_hat_z leaves the firmware's model (0) for the thrust
    surplus it leaves (positive), and the drones track p_i* to a few cm, where the law
    held at the firmware's model sags by about alpha_z / c_0 (more than 0.3 m)."""
    from formationkit.sim import simulate_records

    def run(sets):
        b = _built("ch4-crazyflies", ["simulation.duration=8.0", *sets])
        kw = {k: b.run_kwargs[k] for k in ("t1", "dt", "save_dt", "solver")}
        return simulate_records(b.loop, b.state0, **kw)

    adaptive = run(())
    alpha_z = np.asarray(adaptive["theta_hat"][-1, :, 2, 0])
    assert np.all(alpha_z > 0.5)
    assert np.asarray(adaptive["position"][..., 2]).min() > 0.8
    held = run(("law.P0=1e-12", 'law.resetting="none"'))
    np.testing.assert_allclose(held["theta_hat"][-1, :, 2, 0], 0.0, atol=1e-9)
    late = np.asarray(adaptive["time"]) >= 6.0
    assert np.asarray(adaptive["tracking_error"])[late].max() < 0.15
    assert np.asarray(held["tracking_error"])[late].min() > 0.3


def test_a_controller_gives_a_real_crazyflie_the_simulators_setpoints():
    """``Controller.step_positions`` fed the positions and velocities the simulator flew (all
    a motion-capture system reports) returns the full-state setpoints (cmdFullState) the
    simulator sent, step by step: the entries it is not given (attitude, rotors, firmware)
    the feedforward setpoint does not read."""
    from formationkit import Controller
    from formationkit.sim import Euler, simulate

    whole = Controller.from_scenario("ch4-crazyflies", ["simulation.duration=0.5"])
    dt = whole.period
    run = simulate(whole.loop, (whole._x0, whole.state), 0.5, dt, solver=Euler(), save_dt=dt)
    p, v = np.asarray(run["position"]), np.asarray(run["velocity"])
    sent = np.asarray(run["vehicle_input"])
    assert sent.shape[1:] == (3, 16)
    for k in range(round(0.5 / dt)):
        setpoint = whole.step_positions(k * dt, p[k], velocities=v[k])
        np.testing.assert_allclose(setpoint, sent[k], rtol=1e-12, atol=1e-12)
