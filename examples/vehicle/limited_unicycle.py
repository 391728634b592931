"""A vehicle of your own: a unicycle whose turn rate and acceleration are limited.

p_i' = v_i [cos theta_i, sin theta_i] as in (2.3)-(2.4), but the turn rate is clipped,
theta_i' = clip(omega_i, -omega_max, omega_max), and the forward speed is a state that
follows its command through a speed loop with limited acceleration,
v_i' = clip(k (v_cmd,i - v_i), -a_max, a_max). It takes the unicycle's input
(v_cmd, omega), so a velocity law drives it through the near-identity adapter, exactly
as it drives formationkit's own unicycle.
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
from pydantic import BaseModel, ConfigDict, Field

import formationkit as fk
from formationkit.dynamics import UNICYCLE, NearIdentityUnicycle, Plant
from formationkit.variables import Variable


class LimitsParams(BaseModel):
    """The ``[plant]`` table: the limits and the speed loop's gain."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    turn_rate_max: float = Field(2.0, gt=0, allow_inf_nan=False, description="omega_max, rad/s")
    acceleration_max: float = Field(1.0, gt=0, allow_inf_nan=False, description="a_max, m/s^2")
    speed_gain: float = Field(
        10.0, gt=0, allow_inf_nan=False, description="k of the speed loop, 1/s"
    )


@fk.register_plant
class LimitedUnicycle(Plant):
    """Unicycles with |omega| <= omega_max and |v'| <= a_max (the speed is a state)."""

    name = "limited_unicycle"
    Params = LimitsParams

    n_agents: int = eqx.field(static=True)
    dim: int = eqx.field(static=True)
    turn_rate_max: jax.Array
    acceleration_max: jax.Array
    speed_gain: jax.Array

    @classmethod
    def build(cls, params, n_agents, dim):
        if dim != 2:
            raise fk.FormationError(
                f"a unicycle moves in the plane, got {dim}D", field="formation.dim"
            )
        return cls(
            n_agents=n_agents,
            dim=2,
            turn_rate_max=jnp.asarray(params.turn_rate_max),
            acceleration_max=jnp.asarray(params.acceleration_max),
            speed_gain=jnp.asarray(params.speed_gain),
        )

    @property
    def input(self):
        return UNICYCLE  # (v_cmd, omega), as formationkit's Unicycle

    def rate(self, t, x, u):
        heading, speed = x["heading"], x["speed"]
        omega = jnp.clip(u[:, 1], -self.turn_rate_max, self.turn_rate_max)
        pull = self.speed_gain * (u[:, 0] - speed)
        accel = jnp.clip(pull, -self.acceleration_max, self.acceleration_max)
        direction = jnp.stack([jnp.cos(heading), jnp.sin(heading)], axis=-1)
        return {"position": speed[:, None] * direction, "heading": omega, "speed": accel}

    def initial_state(self, position, velocity=None, heading=None):
        if velocity is not None:
            raise fk.FormationError("the vehicle starts at rest", field="initial.velocities")
        n = self.n_agents
        heading = jnp.zeros(n) if heading is None else jnp.asarray(heading, dtype=float)
        return {
            "position": jnp.asarray(position, dtype=float),
            "heading": heading,
            "speed": jnp.zeros(n),
        }

    def variables(self):
        return {
            "heading": Variable(("agent",), "rad", "heading theta_i"),
            "speed": Variable(("agent",), "m/s", "forward speed v_i, its acceleration limited"),
        }

    def adapters(self):
        return (NearIdentityUnicycle,)  # a velocity law steers a point ahead of the axle
