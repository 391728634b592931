"""The distance-gradient formation law, as a formationkit plugin: one file.

Agent i moves down the gradient of its share of V = 1/4 sum (d_ij^2 - d_ij*^2)^2 over the
edges it senses:

    u_i = k sum_{j in N_i} (d_ij*^2 - ||p_i - p_j||^2) (p_i - p_j),

reading only r_ij = p_i - p_j along its own sensing edges. Load this file with
``formationkit run --plugin law.py`` (or ``formationkit.load_plugin``), or install the
package around it, whose entry point names the class.
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from pydantic import BaseModel, ConfigDict, Field

import formationkit as fk
from formationkit.control import FormationProblem, Law
from formationkit.dynamics.plant import VELOCITY
from formationkit.variables import Variable


class GradientParams(BaseModel):
    """The ``[law]`` table: the gain k > 0."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    gain: float = Field(1.0, gt=0, allow_inf_nan=False, description="k, in 1/(m^2 s)")


@fk.register_law
class DistanceGradientLaw(Law):
    """u_i = k sum_{j in N_i} (d_ij*^2 - d_ij^2) r_ij on single integrators."""

    name = "distance_gradient"
    Params = GradientParams
    problem = FormationProblem
    input = VELOCITY
    default_plant = "single_integrator"
    measurements = ("relative_position",)
    references = ()  # no leader: the formation settles where its start leads it
    variables = {
        "squared_error": Variable(
            ("sensing_edge",), "m^2", "d_ij^2 - d_ij*^2 on each sensing edge", error=True
        )
    }
    figures = ("paths", "distance_error")

    n_agents: int = eqx.field(static=True)
    source: tuple[int, ...] = eqx.field(static=True)
    gain: jax.Array
    desired_squared: jax.Array

    @classmethod
    def build(cls, problem, params, sensor, plant):
        shape = problem.spec.shape
        desired = [np.sum((shape[i - 1] - shape[j - 1]) ** 2) for i, j in sensor.edges]
        return cls(
            n_agents=sensor.n_agents,
            source=tuple(i - 1 for i, _ in sensor.edges),
            gain=jnp.asarray(params.gain),
            desired_squared=jnp.asarray(desired),
        )

    @classmethod
    def compare_params(cls, n_agents, speed):
        """``formationkit compare`` runs it with k = 1 (it ignores the leader's motion)."""
        return {"gain": 1.0}

    def squared_error(self, y):
        """d_ij^2 - d_ij*^2 on each sensing edge, from the measured r_ij."""
        return jnp.sum(y.relative_position**2, axis=-1) - self.desired_squared

    def command(self, t, y, z):
        pull = -self.squared_error(y)[:, None] * y.relative_position
        segments = jnp.asarray(self.source)
        return self.gain * jax.ops.segment_sum(pull, segments, self.n_agents)

    def record(self, t, y, z):
        return {"squared_error": self.squared_error(y)}
