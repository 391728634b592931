"""Velocity and acceleration laws flying Crazyflies: the setpoint a law's command makes.

A :class:`~formationkit.dynamics.crazyflie.Crazyflie` takes the firmware's full-state
setpoint (position p_s, velocity v_s, acceleration a_s, yaw, body rates). A law that commands
a velocity u (2.1) or an acceleration u (2.2) drives it through one of two setpoints
(``[plant.adapter] setpoint``):

``"integrated"`` (the default): the setpoint is a point that moves as the law's model says,
    integrated from the command over each engine step ``dt``; for a velocity law
    ``p_s' = u, v_s = u, a_s = 0``, for an acceleration law ``p_s'' = u, a_s = u`` (exact for
    a held u). The firmware's position loop keeps the vehicle on that point, with its
    integral taking out a thrust or mass error, so the altitude (which a formation law
    never sees) holds; and the point's position, velocity and acceleration agree, as the
    firmware expects of a ``cmdFullState`` trajectory. This is the shipped default.
``"measured"``: the setpoint starts from the measured state each time: ``p_s = p + T u,
    v_s = u`` for a velocity law and ``p_s = p + T v + T^2 u / 2, v_s = v + T u, a_s = u``
    for an acceleration law, with T the firmware's position-loop period. No state, but the
    firmware then sees no absolute position error, so what its integral would correct (the
    thrust-to-PWM rescaling, a wrong mass) makes the whole formation drift, and relative
    laws cannot see a common drift.
``"feedforward"``: ``p_s = p, v_s = v, a_s = u`` for an acceleration law (``v_s = u`` for a
    velocity law): the firmware's position error (and velocity error) is zero each time it
    latches the setpoint, so its position loop and integral are idle and the law's
    acceleration reaches the thrust and attitude through the firmware's own model of the
    vehicle (its tuned mass and thrust constants) alone. What the vehicle does is then
    ``p'' = alpha + beta u - drag`` with an unknown ``alpha`` (the thrust the model gets
    wrong at hover) and ``beta``: the chains (4.22) of chapter 4, whose adaptive laws are
    meant for it. Without adaptation a wrong mass or thrust constant is an error the law
    never sees (docs/quadrotors.md).

A planar (dim = 2) law's setpoint holds ``altitude`` at rest. Yaw is held at ``yaw``, body
rates at zero. With ``limit``, a command longer than it is scaled down to it first (what the
vehicle can fly: the engine's ``[deployment] saturation`` acts on a plant's own input, here
the setpoint, and is refused).
"""

from __future__ import annotations

import abc
from typing import ClassVar, Literal

import equinox as eqx
import jax
import jax.numpy as jnp
from pydantic import BaseModel, ConfigDict, Field

from formationkit.dynamics.plant import ACCELERATION, VELOCITY, AdaptedPlant, Input, Plant
from formationkit.variables import Variable


class SetpointParams(BaseModel):
    """``[plant.adapter]`` of a crazyflie driven by a velocity or acceleration law."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    setpoint: Literal["integrated", "measured", "feedforward"] = Field(
        "integrated",
        description="'integrated': the setpoint moves as the law's model under its command "
        "(the firmware holds the vehicle on it); 'measured': from the measured state each "
        "time, p + T u; 'feedforward': the measured state with the command as the setpoint's "
        "acceleration (velocity), the firmware's position loop idle (see "
        "formationkit.dynamics.crazyflie_setpoints)",
    )
    yaw: float = Field(0.0, allow_inf_nan=False, description="rad: the yaw the setpoint holds")
    limit: float | None = Field(
        None,
        gt=0,
        allow_inf_nan=False,
        description="the largest norm of the law's command the setpoint takes (m/s for a "
        "velocity law, m/s^2 for an acceleration law): a larger one is scaled down to it "
        "(default: none)",
    )


class CrazyflieSetpoint(AdaptedPlant):
    """Abstract base of the two adapters: the setpoint of a command of order ``order``."""

    Params = SetpointParams
    discrete: ClassVar[bool] = True
    order: eqx.AbstractClassVar[int]
    plant: Plant  # a formationkit.dynamics.crazyflie.Crazyflie
    setpoint: str = eqx.field(static=True)
    yaw: jax.Array
    limit: jax.Array | None
    n_agents: int = eqx.field(static=True)
    dim: int = eqx.field(static=True)

    def __init__(self, plant: Plant, setpoint="integrated", yaw=0.0, limit=None):
        checked = SetpointParams(setpoint=setpoint, yaw=yaw, limit=limit)
        self.plant, self.setpoint = plant, checked.setpoint
        self.yaw = jnp.asarray(yaw, dtype=jnp.float64)
        self.limit = None if limit is None else jnp.asarray(limit, dtype=jnp.float64)
        self.n_agents, self.dim = plant.n_agents, plant.dim

    @classmethod
    def build(cls, params, n_agents, dim):
        """Around a default ``crazyflie`` (the registered plant: no import cycle)."""
        from formationkit.registry import PLANTS

        crazyflie = PLANTS.get("crazyflie")
        plant = crazyflie.build(crazyflie.Params(), n_agents, dim)
        return cls(plant, params.setpoint, params.yaw, params.limit)

    @classmethod
    def wrap(cls, params, plant):
        return cls(plant, params.setpoint, params.yaw, params.limit)

    def bounded(self, u):
        """The law's command ``u``, each row scaled down to norm ``limit`` if longer."""
        if self.limit is None:
            return u
        norm = jnp.linalg.norm(u, axis=-1, keepdims=True)
        return u * jnp.minimum(1.0, self.limit / jnp.maximum(norm, 1e-300))

    @property
    @abc.abstractmethod
    def input(self) -> Input: ...

    def _moving(self) -> tuple[str, ...]:
        """The state entries of an integrated setpoint: its position, and its velocity for an
        acceleration law."""
        if self.setpoint != "integrated":
            return ()
        return ("setpoint_position", "setpoint_velocity")[: self.order]

    def _in_3d(self, p, v, a):
        """``(N, 3)`` position, velocity and acceleration setpoints from ``dim``-wide ones."""
        if self.dim == 3:
            return p, v, a
        n = p.shape[0]
        return (
            jnp.concatenate([p, jnp.full((n, 1), self.plant.altitude)], axis=-1),
            jnp.concatenate([v, jnp.zeros((n, 1))], axis=-1),
            jnp.concatenate([a, jnp.zeros((n, 1))], axis=-1),
        )

    def planned(self, x: dict, u):
        """The setpoint's position, velocity and acceleration, each ``(N, dim)``, of the
        command ``u`` (:meth:`bounded`)."""
        u = self.bounded(u)
        zero = jnp.zeros_like(u)
        if self.setpoint == "integrated":
            if self.order == 1:
                return x["setpoint_position"], u, zero
            return x["setpoint_position"], x["setpoint_velocity"], u
        p, v = x["position"], x["velocity"]
        if self.setpoint == "feedforward":
            return (p, u, zero) if self.order == 1 else (p, v, u)
        period = 1.0 / self.plant.state_rate
        if self.order == 1:
            return p + period * u, u, zero
        return p + period * v + 0.5 * period**2 * u, v + period * u, u

    def wrapped_command(self, x: dict, u):
        """The full-state setpoint ``(N, 16)`` of the command ``u``."""
        p, v, a = self._in_3d(*self.planned(x, u))
        n = p.shape[0]
        half = jnp.full((n,), 0.5 * self.yaw)
        zero = jnp.zeros(n)
        quaternion = jnp.stack([zero, zero, jnp.sin(half), jnp.cos(half)], axis=-1)
        return jnp.concatenate([p, v, a, quaternion, jnp.zeros((n, 3))], axis=-1)

    def advance(self, t, x: dict, u, dt: float) -> dict:
        """The crazyflie's step under :meth:`wrapped_command`, and the setpoint's."""
        new = self.plant.advance(t, x, self.wrapped_command(x, u), dt)
        if self.setpoint != "integrated":
            return new
        u = self.bounded(u)
        if self.order == 1:
            return {**new, "setpoint_position": x["setpoint_position"] + dt * u}
        p, v = x["setpoint_position"], x["setpoint_velocity"]
        return {
            **new,
            "setpoint_position": p + dt * v + 0.5 * dt**2 * u,
            "setpoint_velocity": v + dt * u,
        }

    def initial_state(self, position, velocity=None, heading=None) -> dict:
        """The crazyflie's start, with an integrated setpoint where the vehicle is."""
        start = self.plant.initial_state(position, velocity, heading)
        moving = self._moving()
        own = {"setpoint_position": start["position"], "setpoint_velocity": start["velocity"]}
        return {**start, **{name: own[name] for name in moving}}

    def state_records(self, x: dict) -> dict:
        return {**self.plant.state_records(x), **{name: x[name] for name in self._moving()}}

    def variables(self) -> dict[str, Variable]:
        out = super().variables()
        words = {"setpoint_position": ("m", "position"), "setpoint_velocity": ("m/s", "velocity")}
        for name in self._moving():
            unit, what = words[name]
            out[name] = Variable(
                ("agent", "axis"), unit, f"the integrated setpoint's {what} the firmware tracks"
            )
        return out


class VelocitySetpoint(CrazyflieSetpoint):
    """A velocity law (2.1) flying crazyflies: ``p_s' = u`` (or ``p + T u``), ``v_s = u``."""

    name = "crazyflie_velocity_setpoint"
    order: ClassVar[int] = 1

    @property
    def input(self) -> Input:
        return VELOCITY


class AccelerationSetpoint(CrazyflieSetpoint):
    """An acceleration law (2.2) flying crazyflies: ``p_s'' = u``, ``a_s = u``."""

    name = "crazyflie_acceleration_setpoint"
    order: ClassVar[int] = 2

    @property
    def input(self) -> Input:
        return ACCELERATION

    def input_gain(self):
        """With ``setpoint = "feedforward"``, beta of the firmware's own model, the identity
        ``(N, dim, dim)``: the true beta of (4.22) is the firmware's model error and has no
        closed form, but a larger acceleration setpoint gives a larger acceleration, so
        its diagonal signs (Assumption 4.2.1) are the identity's. ``None`` otherwise: the
        firmware's position loop then stands between the command and the acceleration."""
        if self.setpoint != "feedforward":
            return None
        return jnp.broadcast_to(jnp.eye(self.dim), (self.n_agents, self.dim, self.dim))
