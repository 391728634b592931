"""The crazyflie plant: crazyflow's own ``Sim`` is the reference it must equal.

formationkit steps crazyflow's pure functions itself, inside the engine's scan
(:mod:`formationkit.dynamics.crazyflie`); crazyflow's ``Sim`` steps the same physics and
firmware through its own pipeline of MuJoCo-backed data. Both are fed the same full-state
setpoints and must agree to rounding.
"""

from __future__ import annotations

import subprocess
import sys
import tomllib
from importlib import metadata
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

pytest.importorskip("crazyflow")

from formationkit.dynamics import crazyflie as cf_module  # noqa: E402
from formationkit.dynamics.crazyflie import Crazyflie, CrazyflieParams  # noqa: E402
from formationkit.dynamics.crazyflie_setpoints import (  # noqa: E402
    AccelerationSetpoint,
    VelocitySetpoint,
)
from formationkit.errors import FormationError  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]


def _sim_reference(n_drones, setpoints, attitude_rate=500):
    """crazyflow's Sim under ``setpoints`` (periods, N, 16), 5 physics steps a period:
    positions, quaternions and rotor speeds after each period, and its start."""
    from crazyflow.sim import Sim

    sim = Sim(n_worlds=1, n_drones=n_drones, control="state", attitude_freq=attitude_rate)
    sim.reset()
    states = sim.data.states
    start = {
        "position": np.asarray(states.pos[0]),
        "velocity": np.asarray(states.vel[0]),
        "quaternion": np.asarray(states.quat[0]),
        "rotor_speed": np.asarray(states.rotor_vel[0]),
    }
    out = []
    for setpoint in setpoints:
        sim.state_control(jnp.asarray(setpoint[None]))
        sim.step(5)
        s = sim.data.states
        out.append(
            np.concatenate(
                [np.asarray(s.pos[0]), np.asarray(s.quat[0]), np.asarray(s.rotor_vel[0])], -1
            )
        )
    return start, np.array(out)


def _setpoints(n_drones, periods, seed=0):
    rng = np.random.default_rng(seed)
    cmd = np.zeros((periods, n_drones, 16))
    cmd[:, :, 12] = 1.0
    cmd[:, :, :3] = np.array([0.3, 0.1, 0.5]) + rng.normal(0, 0.05, (periods, n_drones, 3))
    cmd[:, :, 3:6] = rng.normal(0, 0.2, (periods, n_drones, 3))
    cmd[:, :, 6:9] = rng.normal(0, 0.5, (periods, n_drones, 3))
    yaw = rng.normal(0, 0.3, (periods, n_drones))
    cmd[:, :, 11], cmd[:, :, 12] = np.sin(yaw / 2), np.cos(yaw / 2)
    return cmd


def _ours(plant, start, setpoints, dt=0.01):
    x = {**plant.initial_state(start["position"], start["velocity"])}
    x["quaternion"] = jnp.asarray(start["quaternion"])
    x["rotor_speed"] = jnp.asarray(start["rotor_speed"])
    x["rotor_command"] = jnp.zeros_like(x["rotor_speed"])

    def period(x, ks):
        k, setpoint = ks
        x = plant.advance(k * dt, x, setpoint, dt)
        return x, jnp.concatenate([x["position"], x["quaternion"], x["rotor_speed"]], -1)

    ks = jnp.arange(len(setpoints))
    return jax.lax.scan(period, x, (ks, jnp.asarray(setpoints)))[1]


@pytest.mark.parametrize("attitude_rate", [500, 250])
def test_equals_crazyflows_sim_to_rounding(attitude_rate, tmp_path, monkeypatch):
    """1.5 s of random setpoints (from the floor, take-off included) for 3 drones."""
    monkeypatch.chdir(tmp_path)  # MuJoCo, under crazyflow's Sim, writes MUJOCO_LOG.TXT here
    n, periods = 3, 150
    setpoints = _setpoints(n, periods)
    start, reference = _sim_reference(n, setpoints, attitude_rate)
    plant = Crazyflie(n, 3, CrazyflieParams(attitude_rate=attitude_rate))
    ours = np.asarray(_ours(plant, start, setpoints))
    assert np.ptp(reference[:, :, 2]) > 0.3  # it flew: the check is not of a vehicle at rest
    np.testing.assert_allclose(ours[..., :7], reference[..., :7], rtol=0, atol=1e-13)
    np.testing.assert_allclose(ours[..., 7:], reference[..., 7:], rtol=1e-13, atol=0)  # RPM


def _identified(drone="cf21B_500"):
    """crazyflow's identified first-principles parameters, read from its own file."""
    import crazyflow

    path = Path(crazyflow.__file__).parent / "dynamics" / "first_principles" / "params.toml"
    return tomllib.loads(path.read_text())[drone]


@pytest.mark.parametrize("mass, scale", [(None, 1.0), (0.05, 1.0), (None, 0.8)])
def test_starts_at_the_rotor_speed_whose_thrust_is_the_weight(mass, scale):
    params = _identified()
    plant = Crazyflie(2, 3, CrazyflieParams(mass=mass, thrust_scale=scale))
    x = plant.initial_state([[0, 0, 1], [1, 0, 1]])
    rpm = np.asarray(x["rotor_speed"])
    c0, c1, c2 = np.asarray(params["rpm2thrust"]) * scale
    thrust = (c0 + c1 * rpm + c2 * rpm**2).sum(axis=1)
    weight = (params["mass"] if mass is None else mass) * 9.81
    np.testing.assert_allclose(thrust, weight, rtol=1e-12)
    np.testing.assert_allclose(x["quaternion"], [[0, 0, 0, 1]] * 2)


def _fly(adapter, u, seconds, position, dt=0.01):
    """``adapter`` under the constant command ``u`` for ``seconds``: states after each step."""
    x = adapter.initial_state(position)
    u = jnp.broadcast_to(jnp.asarray(u, dtype=float), x["position"].shape)

    def step(x, k):
        x = adapter.advance(k * dt, x, u, dt)
        return x, x

    return jax.lax.scan(step, x, jnp.arange(round(seconds / dt)))[1]


def test_integrated_velocity_setpoint_is_the_integral_and_the_drone_follows_it():
    adapter = VelocitySetpoint(Crazyflie(1, 3))
    u = [0.5, -0.2, 0.1]
    xs = _fly(adapter, u, 4.0, [[0.0, 0.0, 1.0]])
    t = 0.01 * np.arange(1, 401)
    expected = np.array([0.0, 0.0, 1.0]) + t[:, None] * np.array(u)
    np.testing.assert_allclose(xs["setpoint_position"][:, 0], expected, atol=1e-12)
    np.testing.assert_allclose(xs["velocity"][-1, 0], u, atol=0.01)  # it tracks the command
    lag = expected[-1] - np.asarray(xs["position"][-1, 0])
    assert np.linalg.norm(lag) < 0.3  # and trails the setpoint by a bounded lag


def test_integrated_acceleration_setpoint_is_the_double_integral():
    adapter = AccelerationSetpoint(Crazyflie(1, 3))
    a = np.array([0.3, 0.0, -0.1])
    xs = _fly(adapter, a, 2.0, [[0.0, 0.0, 1.0]])
    t = 0.01 * np.arange(1, 201)
    np.testing.assert_allclose(
        xs["setpoint_position"][:, 0], [0, 0, 1] + 0.5 * t[:, None] ** 2 * a, atol=1e-12
    )
    np.testing.assert_allclose(xs["setpoint_velocity"][:, 0], t[:, None] * a, atol=1e-12)
    np.testing.assert_allclose(xs["velocity"][-1, 0], 2.0 * a, atol=0.05)


def test_measured_setpoints_start_from_the_measured_state():
    plant = Crazyflie(2, 3)
    x = plant.initial_state([[0, 0, 1.0], [1, 2, 1.5]], velocity=[[0.1, 0, 0], [0, 0.2, 0]])
    u = jnp.asarray([[0.5, 0.0, 0.1], [0.0, -0.3, 0.0]])
    period = 1 / plant.state_rate
    sp = VelocitySetpoint(plant, "measured").wrapped_command(x, u)
    np.testing.assert_allclose(sp[:, :3], x["position"] + period * u, atol=1e-15)
    np.testing.assert_allclose(sp[:, 3:6], u)
    sp = AccelerationSetpoint(plant, "measured").wrapped_command(x, u)
    p, v = x["position"], x["velocity"]
    np.testing.assert_allclose(sp[:, :3], p + period * v + period**2 / 2 * u, atol=1e-15)
    np.testing.assert_allclose(sp[:, 3:6], v + period * u, atol=1e-15)
    np.testing.assert_allclose(sp[:, 6:9], u)
    np.testing.assert_allclose(sp[:, 9:13], [[0, 0, 0, 1]] * 2)  # yaw 0


def test_integrated_setpoint_holds_the_height_and_measured_sinks():
    """The firmware's tuned mass (0.0393 kg) is not the true one (0.0434 kg): with a setpoint
    that starts from the measured state each time, nothing corrects the thrust error."""
    integrated = _fly(VelocitySetpoint(Crazyflie(1, 3)), [0, 0, 0], 8.0, [[0, 0, 1.0]])
    measured = _fly(VelocitySetpoint(Crazyflie(1, 3), "measured"), [0, 0, 0], 8.0, [[0, 0, 1.0]])
    z_integrated = np.asarray(integrated["position"][:, 0, 2])
    z_measured = np.asarray(measured["position"][:, 0, 2])
    assert np.ptp(z_integrated[-200:]) < 1e-3  # settled
    assert abs(z_integrated[-1] - 1.0) < 0.15  # near its setpoint (see docs/quadrotors.md)
    assert abs(z_measured[-1] - z_measured[-200]) > 0.05  # still drifting after 6 s


def test_planar_crazyflies_fly_at_their_altitude():
    adapter = VelocitySetpoint(Crazyflie(2, 2, CrazyflieParams(altitude=0.7)))
    xs = _fly(adapter, [0.3, 0.1], 5.0, [[0.0, 0.0], [1.0, 0.0]])
    assert xs["position"].shape[1:] == (2, 2)
    altitude = np.asarray(xs["altitude"])
    assert np.all(np.abs(altitude[-100:] - 0.7) < 0.1)  # held, 8 cm high (docs/quadrotors.md)
    assert np.ptp(altitude[-100:]) < 5e-3
    np.testing.assert_allclose(xs["velocity"][-1], [[0.3, 0.1]] * 2, atol=0.01)


def _built(sets):
    from formationkit.scenarios import load_scenario, resolve
    from formationkit.scenarios.build import build

    source, text = resolve("ch3-crazyflies")
    return build(load_scenario(text, source, list(sets)), source)


@pytest.mark.parametrize(
    "sets, field, words",
    [
        (['plant.drone="cf3"'], "plant.drone", "must be one of cf21B_500"),
        (["plant.state_rate=300"], "plant.state_rate", "must divide physics_rate = 500"),
        (["plant.mass=0.07"], "plant.mass", "no thrust is left"),
        (["plant.thrust_scale=0.4"], "plant.thrust_scale", "no thrust is left"),
        (['plant.adapter.setpoint="carrot"'], "plant.adapter.setpoint", "integrated"),
        (["simulation.method=adaptive"], "simulation.method", "steps itself"),
        (["deployment.saturation.norm=1.0"], "deployment.saturation", "bound the law"),
    ],
)
def test_bad_values_are_refused_naming_the_field(sets, field, words):
    from formationkit.errors import ScenarioError

    with pytest.raises((ScenarioError, FormationError)) as err:
        b = _built(["simulation.duration=0.1", *sets])
        from formationkit.sim import simulate

        simulate(b.loop, b.state0, **b.run_kwargs)
    assert field in str(err.value) and words in str(err.value), str(err.value)


def test_a_step_that_is_not_whole_physics_steps_is_refused():
    from formationkit.errors import ScenarioError

    sets = ["simulation.duration=0.3", "simulation.dt=0.003", "simulation.save_dt=0.003"]
    with pytest.raises(ScenarioError, match="simulation.dt.*whole number of 0.002 s"):
        _built(sets)


def test_runs_batch_and_differentiate_through_the_physics():
    """A vmapped batch of gain sets equals the runs of each set; d(cost)/d(gain) equals
    central differences (the cost: integrated squared distance error over 1 s).

    One program is compiled for the gradient and one for the batch: the runs the batch must
    equal are the gradient's own forward runs (``has_aux``), and the central differences
    are the costs of two of the batch's rows."""
    import equinox as eqx

    from formationkit.sim import simulate_batch, simulate_records

    b = _built(["simulation.duration=1"])
    run = {k: b.run_kwargs[k] for k in ("t1", "dt", "save_dt", "solver")}

    def cost(scale):
        loop = eqx.tree_at(lambda c: c.law.gains, b.loop, b.loop.law.gains * scale)
        rec = simulate_records(loop, b.state0, **run)
        return jnp.sum(rec["distance_error"] ** 2), rec

    value_and_grad = jax.value_and_grad(cost, has_aux=True)
    h = 1e-5
    scales = (1.0, 0.5, 1.0 + h, 1.0 - h)
    gains = jnp.stack([b.loop.law.gains * scale for scale in scales])
    loop = eqx.tree_at(lambda c: c.law.gains, b.loop, gains)
    none = jax.tree_util.tree_map(lambda _: None, b.loop)
    axes = eqx.tree_at(lambda c: c.law.gains, none, 0, is_leaf=lambda x: x is None)
    states = jax.tree_util.tree_map(lambda a: jnp.stack([a] * len(scales)), b.state0)
    kwargs = {k: v for k, v in b.run_kwargs.items() if k != "seed"}
    batch = simulate_batch(loop, states, loop_axes=axes, **kwargs)

    (_, rec), g = value_and_grad(1.0)
    np.testing.assert_allclose(batch["position"][0], rec["position"], atol=1e-12)
    (_, rec), _ = value_and_grad(0.5)
    np.testing.assert_allclose(batch["position"][1], rec["position"], atol=1e-12)
    plus, minus = (jnp.sum(batch["distance_error"][i] ** 2) for i in (2, 3))
    fd = (plus - minus) / (2 * h)
    assert abs(g - fd) <= 1e-6 * abs(fd) and abs(fd) > 0


def _refused_run(tmp_path, prelude: str, env=None):
    """``formationkit run ch3-crazyflies`` in a fresh Python after ``prelude``."""
    out = tmp_path / "out"
    code = f"{prelude}\nimport sys\nfrom formationkit.cli import main\n"
    code += f"sys.argv = ['formationkit', 'run', 'ch3-crazyflies', '--out', {str(out)!r}]\nmain()"
    proc = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, env=env, timeout=120
    )
    return proc, out


def test_without_the_extra_the_run_says_how_to_install_it(tmp_path):
    prelude = (
        "import importlib.metadata as m\n_v = m.version\n"
        "def version(name):\n"
        "    if name == 'crazyflow': raise m.PackageNotFoundError(name)\n"
        "    return _v(name)\n"
        "m.version = version"
    )
    proc, out = _refused_run(tmp_path, prelude)
    assert proc.returncode == 2, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and "pip install 'formationkit[quad]'" in lines[0], proc.stderr
    assert "plant.model" in lines[0] and "Traceback" not in proc.stderr
    assert not out.exists()


def test_scipy_imported_first_without_its_array_api_is_one_line(tmp_path):
    import os

    env = {k: v for k, v in os.environ.items() if k != "SCIPY_ARRAY_API"}
    proc, out = _refused_run(tmp_path, "import scipy.linalg", env)
    assert proc.returncode == 2, proc.stderr
    assert "SCIPY_ARRAY_API=1" in proc.stderr and len(proc.stderr.strip().splitlines()) == 1
    assert not out.exists()


def test_another_crazyflow_release_is_refused(monkeypatch):
    monkeypatch.setattr(metadata, "version", lambda name: "0.3.2")
    cf_module.crazyflow.cache_clear()
    try:
        with pytest.raises(FormationError, match="crazyflow 0.3.2 is installed.*0.4.0"):
            cf_module.crazyflow()
    finally:
        monkeypatch.undo()
        cf_module.crazyflow.cache_clear()


def test_reproduce_skips_what_flies_an_unavailable_plant(tmp_path, monkeypatch, capsys):
    from formationkit import reproduce

    monkeypatch.setattr(Crazyflie, "unavailable", classmethod(lambda cls: "no crazyflow here"))
    assert reproduce.unavailable(("single_integrator",)) is None
    assert reproduce.unavailable(("crazyflie",)) == "plant 'crazyflie': no crazyflow here"
    quad = [e.name for e in reproduce.EXPERIMENTS if "crazyflie" in e.plants]
    assert quad == ["ch3-quadrotor-gains", "ch4-crazyflie-mass"]
    reproduce.reproduce_all(tmp_path, ["ch3-crazyflies"], progress=True)
    assert "ch3-crazyflies" in capsys.readouterr().err
    assert not (tmp_path / "ch3-crazyflies").exists()
