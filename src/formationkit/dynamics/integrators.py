"""Point-agent models: the single integrator (2.1) and the double integrator (2.2)."""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
from pydantic import BaseModel, ConfigDict, Field

from formationkit.dynamics.plant import (
    ACCELERATION,
    VELOCITY,
    AdaptedPlant,
    Input,
    NoParams,
    Plant,
    as_agents,
    check_size,
    positive_scalar,
    refuse_state,
)
from formationkit.variables import Variable


class SingleIntegrator(Plant):
    """Holonomic point agents, eq. (2.1): ``p_i' = v_i``; the input is the velocity."""

    name = "single_integrator"
    Params = NoParams
    integrated_input = "position"  # p' = u, eq. (2.1)
    n_agents: int = eqx.field(static=True)
    dim: int = eqx.field(static=True)

    def __init__(self, n_agents: int, dim: int = 2):
        check_size(n_agents, dim, (1, 2, 3))
        self.n_agents = int(n_agents)
        self.dim = int(dim)

    @classmethod
    def build(cls, params, n_agents, dim):
        return cls(n_agents, dim)

    @property
    def input(self) -> Input:
        return VELOCITY

    def rate(self, t, x, u):
        return {"position": u}  # eq. (2.1)

    def velocity(self, x):
        return None

    def input_gain(self):
        return jnp.broadcast_to(jnp.eye(self.dim), (self.n_agents, self.dim, self.dim))

    def initial_state(self, position, velocity=None, heading=None) -> dict:
        refuse_state("velocity", velocity, "single integrator", "its position only")
        refuse_state("heading", heading, "single integrator", "its position only")
        return {"position": as_agents(position, self.n_agents, self.dim, "position")}

    def variables(self) -> dict[str, Variable]:
        return {}


VELOCITY_VARIABLE = Variable(
    ("agent", "axis"), "m/s", "agent velocities v_i of the double integrator (2.2), x_i2 of (4.22)"
)
"""The recorded velocity of plants with a velocity state."""


class DoubleIntegrator(Plant):
    """Point-mass agents, eq. (2.2): ``p_i' = v_i, v_i' = u_i``; the input is the acceleration."""

    name = "double_integrator"
    Params = NoParams
    n_agents: int = eqx.field(static=True)
    dim: int = eqx.field(static=True)

    def __init__(self, n_agents: int, dim: int = 2):
        check_size(n_agents, dim, (1, 2, 3))
        self.n_agents = int(n_agents)
        self.dim = int(dim)

    @classmethod
    def build(cls, params, n_agents, dim):
        return cls(n_agents, dim)

    @property
    def input(self) -> Input:
        return ACCELERATION

    def rate(self, t, x, u):
        return {"position": x["velocity"], "velocity": u}  # eq. (2.2)

    def input_gain(self):
        return jnp.broadcast_to(jnp.eye(self.dim), (self.n_agents, self.dim, self.dim))

    def initial_state(self, position, velocity=None, heading=None) -> dict:
        refuse_state("heading", heading, "double integrator", "its position and velocity")
        if velocity is None:
            velocity = jnp.zeros((self.n_agents, self.dim))
        return {
            "position": as_agents(position, self.n_agents, self.dim, "position"),
            "velocity": as_agents(velocity, self.n_agents, self.dim, "velocity"),
        }

    def variables(self) -> dict[str, Variable]:
        return {"velocity": VELOCITY_VARIABLE}

    def adapters(self) -> tuple[type, ...]:
        """A velocity law drives point masses through a velocity-tracking loop."""
        return (VelocityTrackingDoubleIntegrator,)


class TrackingParams(BaseModel):
    """``[plant.adapter]`` of point masses driven by a velocity law: the gain k_v > 0."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    gain: float = Field(
        5.0,
        gt=0,
        allow_inf_nan=False,
        description="k_v (1/s) of a_i = k_v (u_i - v_i): the velocity follows the command "
        "with time constant 1/k_v. The thesis gives none; 5 /s.",
    )


class VelocityTrackingDoubleIntegrator(AdaptedPlant):
    """Point masses (2.2) tracking a velocity command u_i: ``a_i = k_v (u_i - v_i)``.

    For a constant command the velocity error decays as ``(v_i(0) - u_i) exp(-k_v t)``: a
    first-order lag on the single integrator (2.1) that a velocity law was written for.
    """

    name = "velocity_tracking_double_integrator"
    Params = TrackingParams
    plant: DoubleIntegrator
    gain: jax.Array
    n_agents: int = eqx.field(static=True)
    dim: int = eqx.field(static=True)

    def __init__(self, plant: DoubleIntegrator, gain: float = 5.0):
        self.plant = plant
        self.gain = positive_scalar("plant.adapter.gain", gain)
        self.n_agents, self.dim = plant.n_agents, plant.dim

    @classmethod
    def build(cls, params, n_agents, dim):
        return cls(DoubleIntegrator(n_agents, dim), params.gain)

    @classmethod
    def wrap(cls, params, plant):
        return cls(plant, params.gain)

    @property
    def input(self) -> Input:
        return VELOCITY

    def wrapped_command(self, x: dict, u):
        """The acceleration ``a_i = k_v (u_i - v_i)``, ``(N, dim)``, the input of (2.2)."""
        return self.gain * (u - x["velocity"])

    def initial_state(self, position, velocity=None, heading=None) -> dict:
        return self.plant.initial_state(position, velocity, heading)
