"""A sensor of your own, and a law that reads it: bearing-only formation control.

The measurement: along each sensing edge (i, j), the unit bearing from agent i to agent j,
g_ij = (p_j - p_i) / ||p_j - p_i||: a camera gives directions, not distances.

The law: u_i = -k sum_{j in N_i} P(g_ij) g_ij*, with P(g) = I - g g^T the projection
orthogonal to g and g_ij* the bearing the desired shape gives. It drives the bearings to
their desired values. With an undirected sensing graph the centroid of the agents and
their spread sum_i ||p_i - centroid||^2 stay constant: the shape is reached at the scale
and place the start had.
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from pydantic import BaseModel, ConfigDict, Field

import formationkit as fk
from formationkit.control import FormationProblem, Law
from formationkit.dynamics import VELOCITY
from formationkit.measurements import Measurement
from formationkit.variables import Variable


@fk.register_measurement
class Bearing(Measurement):
    """g_ij = (p_j - p_i) / ||p_j - p_i||, one unit vector per sensing edge (i, j)."""

    name = "bearing"
    rows = "edge"  # one row per sensing edge, measured by its agent i
    vector = True  # a row is a vector of the space's dimension
    order = 100  # after formationkit's own kinds in a reading plan
    units = "1"
    long_name = "unit bearing g_ij from agent i to agent j"

    @classmethod
    def measure(cls, t, x, sensor, index):
        src, dst = sensor.source, sensor.target
        if index is not None:
            src, dst = src[index], dst[index]
        towards = x["position"][dst] - x["position"][src]
        return towards / jnp.linalg.norm(towards, axis=-1, keepdims=True)


class BearingParams(BaseModel):
    """The ``[law]`` table: the gain k > 0."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    gain: float = Field(1.0, gt=0, allow_inf_nan=False, description="k, in m/s")


@fk.register_law
class BearingOnlyLaw(Law):
    """u_i = -k sum_{j in N_i} (I - g_ij g_ij^T) g_ij* from the measured bearings alone."""

    name = "bearing_only"
    Params = BearingParams
    problem = FormationProblem
    input = VELOCITY
    default_plant = "single_integrator"
    measurements = ("bearing",)
    references = ()
    variables = {
        "bearing_error": Variable(
            ("sensing_edge",), "1", "norm(g_ij - g_ij*) on each sensing edge", error=True
        )
    }
    figures = ("paths",)

    n_agents: int = eqx.field(static=True)
    source: tuple[int, ...] = eqx.field(static=True)
    gain: jax.Array
    desired: jax.Array

    @classmethod
    def build(cls, problem, params, sensor, plant):
        shape = problem.spec.shape
        towards = np.array([shape[j - 1] - shape[i - 1] for i, j in sensor.edges])
        return cls(
            n_agents=sensor.n_agents,
            source=tuple(i - 1 for i, _ in sensor.edges),
            gain=jnp.asarray(params.gain),
            desired=jnp.asarray(towards / np.linalg.norm(towards, axis=-1, keepdims=True)),
        )

    def command(self, t, y, z):
        g = y["bearing"]
        along = jnp.sum(g * self.desired, axis=-1, keepdims=True)
        projected = self.desired - along * g  # (I - g g^T) g*
        return -self.gain * jax.ops.segment_sum(projected, jnp.asarray(self.source), self.n_agents)

    def record(self, t, y, z):
        return {"bearing_error": jnp.linalg.norm(y["bearing"] - self.desired, axis=-1)}
