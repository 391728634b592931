"""Range-only station keeping of a unicycle without self-location, thesis 6.4, (6.17)-(6.21).

A unicycle (6.1) that knows neither its position nor the stations' measures its ranges
``d_i`` to M >= 3 stations and is given the distances ``d_i*`` that define its target
``p_A*``. It runs the target-capture law turned on the range error

    e_A = ||D - D*|| / sqrt(M)                      (6.18)   (norm = "2")
    e_A = ||D - D*||_inf                            (Remark 6.4.1, norm = "inf")
    v = vbar (1 - sigma(-e_A' / vbar))  while e_A > eps_d, else 0          (6.20)
    omega = (sgn(e_A') + 1 + 2 v / e_A) sigma(-e_A' / v)  while e_A > eps_d, else 0   (6.21)

with ``sigma`` of (6.8) and ``e_A'`` the output ``z_e = -alpha zeta_e + alpha e_A`` of the
filter (6.15) run on ``e_A`` ("filtering in a similar way to (6.15)"). The thesis leaves
the law without proof; formationkit measures where it works.

The filter starts at ``zeta_e(0) = e_A(0)`` (``z_e(0) = 0``), as for target capture.
"""

from __future__ import annotations

from typing import ClassVar, Literal

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from pydantic import Field, field_validator

from formationkit.control.law import Law, Tracking
from formationkit.control.problems import WorldProblem
from formationkit.control.range_capture import sigma, steering
from formationkit.control.station_keeping import StationTargets, distances_and_targets
from formationkit.control.station_keeping_params import (
    TargetDistances,
    TargetPoints,
    exactly_one_target,
)
from formationkit.control.target_capture import CaptureGains
from formationkit.dynamics.plant import UNICYCLE
from formationkit.errors import FormationError
from formationkit.measurements import Measurements
from formationkit.variables import Variable

NORMS = ("2", "inf")


def range_error(d, d_star, norm: str = "2"):
    """``e_A`` ``(V,)`` of ranges ``d`` ``(V, M)`` from their targets ``d_star``: (6.18) for
    ``norm = "2"``, the infinity norm of Remark 6.4.1 for ``"inf"``."""
    gap = d - d_star
    if norm == "inf":
        return jnp.max(jnp.abs(gap), axis=-1)  # Remark 6.4.1
    return jnp.linalg.norm(gap, axis=-1) / np.sqrt(d_star.shape[-1])  # eq. (6.18)


class RangeStationKeepingParams(CaptureGains):
    """The ``range_station_keeping`` law (6.18)-(6.21); defaults: the thesis's (6.22)."""

    target_points: TargetPoints = Field(
        None,
        description="The target p_A*: one 2D point shared by every vehicle, or one per vehicle; "
        "turned into the distances d_i* = norm(p_A* - p_i) when the scenario is built (the "
        "law receives only d_i*). Give exactly one of this and target_distances.",
    )
    target_distances: TargetDistances = Field(
        None,
        description="The distances d_i* (m) directly, one list of M floats >= 0 per vehicle; "
        "distances no point has are refused. Give exactly one of this and target_points.",
    )
    norm: Literal["2", "inf"] = Field(
        "2",
        description="'2': e_A = norm(D - D*) / sqrt(M), (6.18); 'inf': norm(D - D*, inf), "
        "Remark 6.4.1. TOML's 2 and inf are accepted as written.",
    )

    @field_validator("norm", mode="before")
    @classmethod
    def _norm_as_written(cls, value):
        if isinstance(value, (int, float)) and not isinstance(value, bool):
            return {2.0: "2", float("inf"): "inf"}.get(float(value), value)
        return value

    _one_target = field_validator("target_distances")(exactly_one_target)


_AGENT = ("agent",)


class RangeStationKeepingLaw(Law):
    """The station-keeping law (6.19)-(6.21) on the error (6.18), per vehicle, on ranges alone.

    State ``zeta_e`` ``(V,)``, the filter (6.15) on ``e_A``. Vehicle v reads
    ``station_range`` rows ``v M .. v M + M - 1``; the command is ``[v, omega]``.
    """

    name = "range_station_keeping"
    Params = RangeStationKeepingParams
    problem = WorldProblem
    input = UNICYCLE
    default_plant = "unicycle"
    measurements = ("station_range",)
    references = ()
    variables = {
        "range_error": Variable(
            _AGENT,
            "m",
            "range error e_A = ||D - D*|| / sqrt(M) of (6.18) (or Remark 6.4.1)",
            error=True,
        ),
        "range_error_rate": Variable(
            _AGENT, "m/s", "filtered rate z_e of e_A, the filter (6.15) on (6.18)"
        ),
        "captured": Variable(
            _AGENT, "1", "1 once d_AT (or e_A) <= eps_d, the capture disc of (6.6): v = 0"
        ),
    }
    figures = ("station_path", "range_error", "heading_inputs")

    n_agents: int = eqx.field(static=True)
    d_star: jax.Array
    vbar: jax.Array
    eps_d: jax.Array
    eps_theta: jax.Array
    gamma: jax.Array
    alpha: jax.Array
    true_targets: StationTargets
    """The true ``p_A*(t)``, for :meth:`tracking` only: the law never reads it."""
    norm: str = eqx.field(static=True, default="2")
    has_reset: ClassVar[bool] = False

    def __init__(self, params: RangeStationKeepingParams, d_star, true_targets: StationTargets):
        """The law of the checked ``params`` for vehicles given the distances ``d_star``
        ``(V, M)`` to their targets, whose true ``p_A*(t)`` is for :meth:`tracking` only."""
        self.d_star = jnp.asarray(d_star)
        self.n_agents = int(self.d_star.shape[0])
        for name, value in params.arrays().items():
            setattr(self, name, value)
        self.true_targets = true_targets
        self.norm = params.norm

    @property
    def n_stations(self) -> int:
        return self.d_star.shape[-1]

    def reads(self) -> dict:
        return {"station_range": np.arange(self.n_agents * self.n_stations)}

    def error(self, y: Measurements):
        """``e_A`` ``(V,)``: (6.18), or the infinity norm of Remark 6.4.1."""
        d = y.take("station_range", np.arange(self.n_agents * self.n_stations))
        return range_error(d.reshape(self.n_agents, self.n_stations), self.d_star, self.norm)

    def init(self, y0: Measurements):
        return {"zeta_e": jnp.asarray(self.error(y0), dtype=jnp.float64)}  # z_e(0) = 0

    def _parts(self, y: Measurements, z):
        e = self.error(y)
        e_rate = -self.alpha * z["zeta_e"] + self.alpha * e  # eq. (6.15) on e_A
        outside = e > self.eps_d
        v = self.vbar * (1.0 - sigma(-e_rate / self.vbar, self.gamma, self.eps_theta))  # (6.20)
        v = jnp.where(outside, v, 0.0)
        return e, e_rate, outside, v

    def command(self, t, y, z):
        """``[v, omega]`` of (6.20)-(6.21)."""
        e, e_rate, outside, v = self._parts(y, z)
        moving = jnp.where(outside, v, self.vbar)  # any v > 0 off the disc: omega is 0 there
        omega = steering(e, e_rate, moving, self.gamma, self.eps_theta)  # eq. (6.21)
        return jnp.stack([v, jnp.where(outside, omega, 0.0)], axis=-1)

    def rate(self, t, y, z):
        return {"zeta_e": self._parts(y, z)[1]}

    def record(self, t, y, z) -> dict:
        e, e_rate, outside, _ = self._parts(y, z)
        return {
            "range_error": e,
            "range_error_rate": e_rate,
            "captured": (~outside).astype(jnp.float64),
        }

    def tracking(self) -> Tracking:
        """``eps_A = ||p_A - p_A*(t)||`` of every vehicle; p_A* drifts with the stations."""
        return Tracking(self.true_targets, tuple(range(1, self.n_agents + 1)))

    @classmethod
    def build(cls, problem, params, sensor, plant):
        """The law (6.19)-(6.21) for the unicycles of ``problem`` among its stations.

        FormationError on ``world.stations`` (stations that do not fix a target),
        ``world.dim`` (not planar), ``law.target_points`` / ``law.target_distances``
        (:func:`~formationkit.control.station_keeping.distances_and_targets`), and on
        ``initial.positions`` for a vehicle starting with ``e_A(0) <= eps_d`` (6.18), which
        would not move.
        """
        from formationkit.control.radical_axis import check_stations

        world = problem.stations
        positions = np.asarray(problem.initial.positions, dtype=float)
        n_vehicles = positions.shape[0]
        stations = check_stations(np.asarray(world.positions), field="world.stations")
        if stations.shape[1] != 2:
            raise FormationError(
                f"range-only station keeping is planar (section 6.4), got {world.dim}",
                field="world.dim",
            )
        d_star, targets = distances_and_targets(params, stations, n_vehicles)
        e0 = np.asarray(range_error(world.ranges(0.0, jnp.asarray(positions)), d_star, params.norm))
        if np.any(e0 <= params.eps_d):
            v = int(np.argmax(e0 <= params.eps_d))
            raise FormationError(
                f"vehicle {v + 1} starts with e_A = {e0[v]:.6g}, inside eps_d = "
                f"{params.eps_d:g} of its target distances: it would not move",
                field="initial.positions",
            )
        return cls(params, d_star, StationTargets(jnp.asarray(targets), world.velocity))
