"""Crazyflie quadrotors: crazyflow's identified physics and onboard controller, as a plant.

A :class:`Crazyflie` takes the full-state setpoint of the Crazyflie firmware's state
controller (the meaning of crazyswarm2's ``cmdFullState``: position, velocity,
acceleration, attitude quaternion and body rates, :data:`SETPOINT`) and steps itself, in
the engine's scan, exactly as crazyflow's ``Sim`` steps it (tested to 1e-12):

1. every ``1/state_rate`` s the state controller (Mellinger's position loop) latches the
   setpoint and turns it into roll, pitch, yaw and collective thrust;
2. every ``1/attitude_rate`` s the attitude controller turns those into a force and
   torques, and the mixer into four rotor speeds, clipped to the motors' range;
3. every ``1/physics_rate`` s an explicit Euler step of the first-principles rigid-body
   and rotor dynamics, with crazyflow's identified parameters of the chosen ``drone``.

All of it is JAX (crazyflow's pure functions), so a run with the law in the loop is one
compiled program, vmapped over runs and differentiable. The engine's step ``dt`` must be a
whole number of physics steps; the law's command is held over it.

crazyflow is the optional ``quad`` extra (``pip install 'formationkit[quad]'``), imported
only when a crazyflie is built; velocity and acceleration laws drive one through the
setpoint adapters of :mod:`formationkit.dynamics.crazyflie_setpoints`.
"""

from __future__ import annotations

import contextlib
import functools
import io
import os
import sys
from importlib import metadata
from types import SimpleNamespace
from typing import ClassVar

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from formationkit.dynamics.crazyflie_params import CrazyflieParams
from formationkit.dynamics.plant import Input, Plant, as_agents, check_size
from formationkit.dynamics.rotations import rotvec_quaternion, zeroed_tiny
from formationkit.errors import FormationError
from formationkit.variables import Variable

CRAZYFLOW_VERSION = "0.4.0"
"""The crazyflow release this plant is tested against (its API changed between 0.1 and 0.4)."""
INSTALL = "pip install 'formationkit[quad]'"

SETPOINT = Input(
    "setpoint",
    None,
    ("x", "y", "z", "vx", "vy", "vz", "ax", "ay", "az", "qx", "qy", "qz", "qw", "wx", "wy", "wz"),
    label="full-state setpoint (position, velocity, acceleration, attitude, body rates)",
    unit="m, m/s, m/s^2, 1, rad/s",
)
"""The firmware state controller's setpoint, crazyflow's ``Control.state`` (16 entries);
only the quaternion's yaw is used, and the body rates are passed to the attitude loop."""

ONBOARD = (
    "onboard_position_integral",
    "onboard_attitude_command",
    "onboard_rate_integral",
    "onboard_previous_rate",
)
"""The onboard controller's memory in the state (not recorded): the position loop's
integral, its last roll-pitch-yaw-thrust command, the attitude loop's integral and the
body rates it saw last."""


@functools.cache
def crazyflow() -> SimpleNamespace:
    """crazyflow's functions the plant steps with; FormationError on ``plant.model`` when
    crazyflow is missing, of another release, or SciPy was imported without its array API."""
    if "scipy" in sys.modules and os.environ.get("SCIPY_ARRAY_API") != "1":
        raise FormationError(
            "SciPy was imported before formationkit without SCIPY_ARRAY_API=1, which the "
            "crazyflie plant needs: import formationkit first, or set SCIPY_ARRAY_API=1",
            field="plant.model",
        )
    try:
        version = metadata.version("crazyflow")
    except metadata.PackageNotFoundError:
        raise FormationError(
            f"the crazyflie plant needs crazyflow (the quad extra): {INSTALL}",
            field="plant.model",
        ) from None
    if version != CRAZYFLOW_VERSION:
        raise FormationError(
            f"crazyflow {version} is installed; the crazyflie plant is tested with "
            f"{CRAZYFLOW_VERSION}: {INSTALL}",
            field="plant.model",
        )
    with contextlib.redirect_stdout(io.StringIO()):  # MuJoCo prints that warp is missing
        import crazyflow  # noqa: F401  (its package imports MuJoCo's mjx)
    from crazyflow.control import load_fn_params as control_params
    from crazyflow.control.mellinger import (
        attitude2force_torque,
        force_torque2rotor_vel,
        state2attitude,
    )
    from crazyflow.control.transform import motor_force2rotor_vel
    from crazyflow.dynamics import Dynamics, load_params, supported_drones
    from crazyflow.dynamics import load_fn_params as dynamics_params
    from crazyflow.dynamics.first_principles import dynamics

    return SimpleNamespace(
        state2attitude=state2attitude,
        attitude2force_torque=attitude2force_torque,
        force_torque2rotor_vel=force_torque2rotor_vel,
        motor_force2rotor_vel=motor_force2rotor_vel,
        dynamics=dynamics,
        control_params=control_params,
        dynamics_params=dynamics_params,
        load_params=load_params,
        drones=tuple(str(d) for d in supported_drones(Dynamics.first_principles) if _tuned(d)),
    )


def _tuned(drone) -> bool:
    """True if crazyflow has onboard controller gains for ``drone``."""
    from crazyflow.control import load_params

    try:
        load_params("mellinger", drone)
    except KeyError:
        return False
    return True


def _rate_ratio(fast: int, slow: int, field: str) -> int:
    if fast % slow:
        raise FormationError(f"must divide physics_rate = {fast} Hz, got {slow} Hz", field=field)
    return fast // slow


class Crazyflie(Plant):
    """Crazyflie quadrotors flown by their onboard controller (the module docstring).

    State: ``position`` and ``velocity`` ``(N, dim)`` (for ``dim = 2`` also ``altitude``
    and ``climb_rate`` ``(N,)``), ``quaternion`` ``(N, 4)`` (x, y, z, w, body to world),
    ``angular_velocity`` ``(N, 3)`` (rad/s), ``rotor_speed`` ``(N, 4)`` (RPM) and the
    onboard controller's memory (:data:`ONBOARD`). Input: :data:`SETPOINT` ``(N, 16)``.
    """

    name = "crazyflie"
    Params = CrazyflieParams
    discrete: ClassVar[bool] = True
    n_agents: int = eqx.field(static=True)
    dim: int = eqx.field(static=True)
    drone: str = eqx.field(static=True)
    physics_rate: int = eqx.field(static=True)
    state_rate: int = eqx.field(static=True)
    attitude_rate: int = eqx.field(static=True)
    altitude: jax.Array
    physics: dict
    position_gains: dict
    attitude_gains: dict
    mixer: dict
    rotor_limits: jax.Array

    def __init__(self, n_agents: int, dim: int = 3, params: CrazyflieParams | None = None):
        check_size(n_agents, dim, (2, 3))
        params = CrazyflieParams() if params is None else params
        cf = crazyflow()
        if params.drone not in cf.drones:
            raise FormationError(
                f"must be one of {', '.join(cf.drones)}, got {params.drone!r}", field="drone"
            )
        self.n_agents, self.dim, self.drone = int(n_agents), int(dim), params.drone
        self.physics_rate = int(params.physics_rate)
        self.state_rate, self.attitude_rate = int(params.state_rate), int(params.attitude_rate)
        _rate_ratio(self.physics_rate, self.state_rate, "state_rate")
        _rate_ratio(self.physics_rate, self.attitude_rate, "attitude_rate")
        self.altitude = jnp.asarray(params.altitude, dtype=jnp.float64)
        physics = cf.dynamics_params(cf.dynamics, params.drone, xp=jnp)
        identified = cf.load_params("first_principles", params.drone)
        if params.mass is not None:
            physics["mass"] = jnp.asarray(params.mass, dtype=jnp.float64)
        physics["rpm2thrust"] = physics["rpm2thrust"] * params.thrust_scale
        most = 4 * float(identified["thrust_max"]) * params.thrust_scale
        weight = float(physics["mass"]) * 9.81
        if weight > 0.8 * most:
            raise FormationError(
                f"a weight of {weight:.4g} N is more than 80 % of the {most:.4g} N the rotors "
                "give: no thrust is left to fly",
                field="mass" if params.mass is not None else "thrust_scale",
            )
        self.physics = physics
        self.position_gains = cf.control_params(cf.state2attitude, params.drone, xp=jnp)
        self.attitude_gains = cf.control_params(cf.attitude2force_torque, params.drone, xp=jnp)
        self.mixer = cf.control_params(cf.force_torque2rotor_vel, params.drone, xp=jnp)
        thrusts = np.asarray([identified["thrust_min"], identified["thrust_max"]], dtype=float)
        limits = cf.motor_force2rotor_vel(thrusts, np.asarray(identified["rpm2thrust"]))
        self.rotor_limits = jnp.asarray(limits, dtype=jnp.float64)

    @classmethod
    def unavailable(cls) -> str | None:
        """crazyflow's refusal (not installed, another release), or None."""
        try:
            crazyflow()
        except FormationError as err:
            return err.detail
        return None

    @classmethod
    def build(cls, params, n_agents, dim):
        return cls(n_agents, dim, params)

    @property
    def input(self) -> Input:
        return SETPOINT

    def rate(self, t, x, u):
        """Zero: the plant steps itself (:meth:`advance`)."""
        return jax.tree_util.tree_map(jnp.zeros_like, x)

    def hover_rotor_speed(self):
        """The rotor speed (RPM) whose four thrusts carry the true weight."""
        weight = self.physics["mass"] * -self.physics["gravity_vec"][2]
        return crazyflow().motor_force2rotor_vel(weight / 4, self.physics["rpm2thrust"])

    def substeps(self, dt: float) -> int:
        """Physics steps in an engine step ``dt``; FormationError on ``dt`` unless
        ``dt`` is a whole number of them."""
        n = round(float(dt) * self.physics_rate)
        if n < 1 or abs(n - float(dt) * self.physics_rate) > 1e-9 * max(n, 1):
            raise FormationError(
                f"a crazyflie steps at {self.physics_rate} Hz: dt must be a whole number of "
                f"{1 / self.physics_rate:g} s steps, got {dt}",
                field="dt",
            )
        return n

    def check_step(self, dt: float) -> None:
        self.substeps(dt)

    def full(self, x: dict):
        """Positions and velocities in 3D, ``(N, 3)`` each."""
        if self.dim == 3:
            return x["position"], x["velocity"]
        p = jnp.concatenate([x["position"], x["altitude"][:, None]], axis=-1)
        return p, jnp.concatenate([x["velocity"], x["climb_rate"][:, None]], axis=-1)

    def _split(self, p, v) -> dict:
        if self.dim == 3:
            return {"position": p, "velocity": v}
        planar = {"position": p[:, :2], "velocity": v[:, :2]}
        return {**planar, "altitude": p[:, 2], "climb_rate": v[:, 2]}

    def state_control(self, s: dict, setpoint) -> dict:
        """``s`` with the state controller's (Mellinger's position loop) new roll, pitch,
        yaw and thrust command and position integral, from ``setpoint`` ``(N, 16)``."""
        cf = crazyflow()
        rpyt, integral = cf.state2attitude(
            s["p"], s["q"], s["v"], setpoint, s[ONBOARD[0]], self.state_rate,
            **self.position_gains,
        )  # fmt: skip
        return {**s, ONBOARD[0]: integral, ONBOARD[1]: rpyt}

    def physics_step(self, k, s: dict, setpoint) -> dict:
        """Physics step ``k`` (counted from t = 0) of the 3D state ``s`` (keys ``p v q w r``
        and :data:`ONBOARD`): crazyflow's ``Sim.step`` pipeline for ``Control.state``.

        The state controller runs on every ``physics_rate / state_rate``-th step only
        (``lax.cond``: a single run skips it on the others, a vmapped batch selects). The
        attitude turns as crazyflow's does (rates below the smallest normal number zeroed,
        ``from_rotvec`` of ``w h``), by :func:`~formationkit.dynamics.rotations.zeroed_tiny` and
        :func:`~formationkit.dynamics.rotations.rotvec_quaternion`: the same values, with the
        true derivative at a rate of zero."""
        cf = crazyflow()
        due = jnp.mod(k, self.physics_rate // self.state_rate) == 0
        s = jax.lax.cond(due, lambda s, sp: self.state_control(s, sp), lambda s, _: s, s, setpoint)
        command = s[ONBOARD[1]]
        every = self.physics_rate // self.attitude_rate
        force, torque, rate_integral = cf.attitude2force_torque(
            s["q"], s["w"], command, s[ONBOARD[3]], s[ONBOARD[2]], self.attitude_rate,
            **self.attitude_gains,
        )  # fmt: skip
        rotor_command = cf.force_torque2rotor_vel(force, torque, **self.mixer)
        rotor_command = jnp.clip(rotor_command, self.rotor_limits[0], self.rotor_limits[1])
        if every > 1:  # the attitude loop runs on every `every`-th step only
            on = jnp.mod(k, every) == 0
            rate_integral = jnp.where(on, rate_integral, s[ONBOARD[2]])
            rotor_command = jnp.where(on, rotor_command, s["u"])
        velocity, _, acceleration, angular_acceleration, rotor_acceleration = cf.dynamics(
            s["p"], s["q"], s["v"], s["w"], rotor_command, s["r"], None, None, **self.physics
        )
        h = 1.0 / self.physics_rate
        rotation = jax.scipy.spatial.transform.Rotation
        turn = rotation.from_quat(rotvec_quaternion(zeroed_tiny(s["w"]) * h))
        q = (rotation.from_quat(s["q"]) * turn).as_quat()
        p = s["p"] + velocity * h
        v = s["v"] + acceleration * h
        below = p[:, 2] < -0.001  # crazyflow's floor: nothing passes below z = -1 mm
        p = p.at[:, 2].set(jnp.where(below, -0.001, p[:, 2]))
        v = jnp.where(below[:, None], 0.0, v)
        return {
            "p": p,
            "v": v,
            "q": q,
            "w": s["w"] + angular_acceleration * h,
            "r": s["r"] + rotor_acceleration * h,
            "u": rotor_command,
            ONBOARD[0]: s[ONBOARD[0]],
            ONBOARD[1]: command,
            ONBOARD[2]: rate_integral,
            ONBOARD[3]: jnp.where(jnp.mod(k, every) == 0, s["w"], s[ONBOARD[3]]),
        }

    def advance(self, t, x: dict, u, dt: float) -> dict:
        """``x`` at ``t + dt``: :meth:`physics_step` s under the setpoint ``u`` ``(N, 16)``."""
        n = self.substeps(dt)
        p, v = self.full(x)
        s = {"p": p, "v": v, "q": x["quaternion"], "w": x["angular_velocity"]}
        s.update({"r": x["rotor_speed"], "u": x["rotor_command"]})
        s.update({name: x[name] for name in ONBOARD})
        k0 = jnp.round(t * self.physics_rate).astype(jnp.int32)
        s = jax.lax.fori_loop(0, n, lambda j, s: self.physics_step(k0 + j, s, u), s)
        out = self._split(s["p"], s["v"])
        out.update({"quaternion": s["q"], "angular_velocity": s["w"], "rotor_speed": s["r"]})
        out["rotor_command"] = s["u"]
        out.update({name: s[name] for name in ONBOARD})
        return {**x, **out}

    def initial_state(self, position, velocity=None, heading=None) -> dict:
        """In the air at ``position`` and ``velocity`` (default 0), level, yawed by
        ``heading`` (rad, default 0), rotors at hover speed, the onboard memory zero."""
        n = self.n_agents
        p = as_agents(position, n, self.dim, "position")
        v = jnp.zeros((n, self.dim)) if velocity is None else velocity
        v = as_agents(v, n, self.dim, "velocity")
        yaw = jnp.zeros(n) if heading is None else jnp.asarray(heading, dtype=jnp.float64)
        if yaw.shape != (n,) or not bool(jnp.all(jnp.isfinite(yaw))):
            raise FormationError(
                f"expected {n} finite yaw angles (rad), got {np.asarray(yaw).tolist()}",
                field="initial.headings",
            )
        if self.dim == 2:
            p = jnp.concatenate([p, jnp.full((n, 1), self.altitude)], axis=-1)
            v = jnp.concatenate([v, jnp.zeros((n, 1))], axis=-1)
        zero = jnp.zeros_like(yaw)
        hover = jnp.broadcast_to(self.hover_rotor_speed(), (n, 4))
        state = self._split(p, v)
        state["quaternion"] = jnp.stack([zero, zero, jnp.sin(yaw / 2), jnp.cos(yaw / 2)], -1)
        state["angular_velocity"] = jnp.zeros((n, 3))
        state["rotor_speed"] = hover
        state["rotor_command"] = hover
        state.update({name: jnp.zeros((n, 4 if "command" in name else 3)) for name in ONBOARD})
        return state

    def variables(self) -> dict[str, Variable]:
        out = {
            "velocity": Variable(("agent", "axis"), "m/s", "quadrotor velocities"),
            "quaternion": Variable(
                ("agent", "quaternion_part"), "1", "attitude, body to world (x, y, z, w)"
            ),
            "angular_velocity": Variable(("agent", "body_axis"), "rad/s", "body rates"),
            "rotor_speed": Variable(("agent", "rotor"), "RPM", "rotor speeds"),
        }
        if self.dim == 2:
            out["altitude"] = Variable(("agent",), "m", "height of the planar formation's agents")
            out["climb_rate"] = Variable(("agent",), "m/s", "vertical speed")
        return out

    def coords(self) -> dict[str, list]:
        return {
            "quaternion_part": ["x", "y", "z", "w"],
            "body_axis": ["x", "y", "z"],
            "rotor": ["1", "2", "3", "4"],
        }

    def state_records(self, x: dict) -> dict:
        names = ["quaternion", "angular_velocity", "rotor_speed"]
        names += ["altitude", "climb_rate"] if self.dim == 2 else []
        return {name: x[name] for name in names}

    def adapters(self) -> tuple[type, ...]:
        """Velocity and acceleration laws fly it through a setpoint they make."""
        from formationkit.dynamics.crazyflie_setpoints import (
            AccelerationSetpoint,
            VelocitySetpoint,
        )

        return (VelocitySetpoint, AccelerationSetpoint)
