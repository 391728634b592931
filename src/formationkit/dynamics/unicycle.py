"""The non-holonomic unicycle, eqs. (2.3)-(2.5) (and (6.1))."""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
from pydantic import BaseModel, ConfigDict, Field

from formationkit.dynamics.plant import (
    UNICYCLE,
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
from formationkit.errors import FormationError
from formationkit.variables import Variable


class Unicycle(Plant):
    """Unicycle agents in the plane, eqs. (2.3)-(2.5).

    State ``{"position": (N, 2), "heading": (N,)}``; input ``u[:, 0]`` is the
    linear speed v_i and ``u[:, 1]`` the angular speed omega_i. The velocity
    reported to sensors is ``v_i [cos theta_i, sin theta_i]``, which needs the
    input, so :meth:`velocity` returns ``None``; the heading is in the state.
    """

    name = "unicycle"
    Params = NoParams
    n_agents: int = eqx.field(static=True)
    dim: int = eqx.field(static=True)

    def __init__(self, n_agents: int, dim: int = 2):
        check_size(n_agents, dim, (2,))
        self.n_agents = int(n_agents)
        self.dim = 2

    @classmethod
    def build(cls, params, n_agents, dim):
        if dim != 2:
            raise FormationError(f"dim: a unicycle moves in the plane, got dim = {dim}")
        return cls(n_agents)

    @property
    def input(self) -> Input:
        return UNICYCLE

    def rate(self, t, x, u):
        v, omega = u[:, 0], u[:, 1]
        theta = x["heading"]
        direction = jnp.stack([jnp.cos(theta), jnp.sin(theta)], axis=-1)
        return {"position": v[:, None] * direction, "heading": omega}  # eqs. (2.3)-(2.5)

    def velocity(self, x):
        return None

    def initial_state(self, position, velocity=None, heading=None) -> dict:
        refuse_state("velocity", velocity, "unicycle", "its position and heading")
        state = {"position": as_agents(position, self.n_agents, 2, "position")}
        heading = jnp.zeros(self.n_agents) if heading is None else jnp.asarray(heading, float)
        if heading.shape != (self.n_agents,):
            raise FormationError(
                f"heading: expected shape ({self.n_agents},), got {tuple(heading.shape)}"
            )
        if not bool(jnp.all(jnp.isfinite(heading))):
            raise FormationError(f"heading: every entry must be finite, got {heading.tolist()}")
        state["heading"] = heading
        return state

    def variables(self) -> dict[str, Variable]:
        return {"heading": Variable(("agent",), "rad", "unicycle heading theta_h of (2.3)-(2.5)")}

    def adapters(self) -> tuple[type, ...]:
        """A velocity law drives unicycles through a point ahead of the axle."""
        return (NearIdentityUnicycle,)


def heading_vectors(theta):
    """Unit vectors along and across the heading, ``e_i`` and ``e_i^perp``, each ``(N, 2)``."""
    c, s = jnp.cos(theta), jnp.sin(theta)
    return jnp.stack([c, s], axis=-1), jnp.stack([-s, c], axis=-1)


class OffsetParams(BaseModel):
    """``[plant.adapter]`` of a unicycle driven by a velocity law: the offset l > 0."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    offset: float = Field(
        0.1,
        gt=0,
        allow_inf_nan=False,
        description="l (m): the steered point is l ahead of the axle; omega = e^perp . u / l, "
        "so at a given heading a smaller l turns harder. The thesis gives none; 0.1 m is of "
        "the order of a small differential-drive robot.",
    )


class NearIdentityUnicycle(AdaptedPlant):
    """Unicycles (2.3)-(2.5) steered through a point ahead of the axle, behaving as (2.1).

    With axle position ``p_i``, heading ``theta_i`` and ``e_i = [cos theta_i, sin theta_i]``,
    the steered point is ``q_i = p_i + l e_i``. By (2.3)-(2.5),
    ``q_i' = v_i e_i + l omega_i e_i^perp`` with ``e_i^perp = [-sin theta_i, cos theta_i]``;
    (e_i, e_i^perp) is orthonormal, so the velocity command u_i for q_i is met exactly by

        v_i = e_i . u_i,        omega_i = (e_i^perp . u_i) / l,

    and q_i obeys the single integrator (2.1), ``q_i' = u_i`` (the mapping that
    differential-drive robots use to run single-integrator laws). The heading is the zero
    dynamics of this output: nothing steers it.

    The state is the wrapped plant's (a :class:`Unicycle`'s ``{"position": p, "heading":
    theta}``, or any plant of unicycle kinematics with those entries); :meth:`position`
    (what the sensors measure and the result records as ``position``) is q, and the result
    also gets the axle's ``axle_position`` (:meth:`derived`). ``initial_state`` takes where
    q starts.
    """

    name = "near_identity_unicycle"
    Params = OffsetParams
    plant: Unicycle
    offset: jax.Array
    n_agents: int = eqx.field(static=True)
    dim: int = eqx.field(static=True)

    def __init__(self, plant: Unicycle, offset: float = 0.1):
        self.plant = plant
        self.offset = positive_scalar("plant.adapter.offset", offset)
        self.n_agents, self.dim = plant.n_agents, plant.dim

    @classmethod
    def build(cls, params, n_agents, dim):
        return cls(Unicycle.build(NoParams(), n_agents, dim), params.offset)

    @classmethod
    def wrap(cls, params, plant):
        return cls(plant, params.offset)

    @property
    def input(self) -> Input:
        return VELOCITY

    def unicycle_input(self, x: dict, u):
        """(v, omega), ``(N, 2)``, giving q' = u: v = e . u, omega = e^perp . u / l."""
        along, across = heading_vectors(x["heading"])
        v = jnp.sum(along * u, axis=-1)
        omega = jnp.sum(across * u, axis=-1) / self.offset
        return jnp.stack([v, omega], axis=-1)

    def wrapped_command(self, x: dict, u):
        return self.unicycle_input(x, u)

    def position(self, x: dict):
        """The steered points ``q_i = p_i + l e_i``, ``(N, 2)``."""
        along, _ = heading_vectors(x["heading"])
        return x["position"] + self.offset * along

    def axle_position(self, x: dict):
        """The axles' positions ``p_i`` of (2.3)-(2.4), ``(N, 2)``."""
        return x["position"]

    def sensed(self, x: dict) -> dict:
        return {**x, "position": self.position(x)}

    def velocity(self, x: dict):
        return None

    def initial_state(self, position, velocity=None, heading=None) -> dict:
        """The state with the steered points at ``position`` (the axles l behind them)."""
        start = self.plant.initial_state(position, velocity, heading)
        along, _ = heading_vectors(start["heading"])
        return {**start, "position": start["position"] - self.offset * along}

    def derived(self, ds):
        """``ds`` with ``axle_position`` = q - l e(theta) (the recorded position is q)."""
        import numpy as np

        from formationkit.variables import annotate

        theta = ds["heading"].values
        along = np.stack([np.cos(theta), np.sin(theta)], axis=-1)
        axle = ds["position"].values - float(self.offset) * along
        ds = ds.assign(axle_position=(ds["position"].dims, axle))
        return annotate(ds, {"axle_position": AXLE}, names=["axle_position"])


AXLE = Variable(("agent", "axis"), "m", "axle positions p_i of (2.3)-(2.4), l behind q_i")
"""The axle position a :class:`NearIdentityUnicycle` result adds."""
