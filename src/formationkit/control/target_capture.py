"""Range-only target capture by a unicycle, thesis sections 6.2-6.3, (6.5)-(6.8), (6.15)-(6.16).

A unicycle (6.1) that knows neither its position nor the target's measures its range
``d_AT`` to the target (the one station of the scenario's ``[world]``) and runs

* ``v = vbar`` while ``d_AT > eps_d``, 0 once inside the disc ``B_eps_d(T)`` (6.6);
* ``omega = (sgn(d_AT') + 1 + 2 v / d_AT) sigma(-d_AT' / v)`` off the disc, 0 on it
  (6.7), with the penalty ``sigma`` of (6.8) (:mod:`formationkit.control.range_capture`).

``range_rate = "filtered"`` (the default: the thesis's section 6.3) replaces ``d_AT`` and
``d_AT'`` in (6.7) by the filter (6.15), ``zeta' = z = -alpha zeta + alpha d_AT``: the
law (6.16) ``omega = (sgn(z) + 1 + 2 v / zeta) sigma(-z / v)``, reading the range alone.
``range_rate = "measured"`` reads ``d_AT'`` as ``v`` times the range's slope along the heading
(``station_range_slope``, ``-cos(theta_T)``: a range-rate sensor over the vehicle's own
speed), the law (6.5)-(6.8) of Proposition 6.2.1. The filter runs in both modes, so a
result holds ``z`` beside the rate the law used.

``sample_period`` (seconds, optional) makes the range a sampled signal, as a range radio
gives it: the law holds the last sample (a zero-order hold, state ``range_held``) and takes a
new one every ``sample_period`` at the end of the fixed step that reaches it (the period a
whole multiple of the step samples exactly).

The thesis gives no ``zeta(0)``. It is the first range, ``zeta(0) = d_AT(0)``: the filter
starts at rest (``z(0) = 0``), and ``2 v / zeta`` of (6.16) is finite from the start
(``zeta(0) = 0`` would divide by zero).
"""

from __future__ import annotations

from typing import Annotated, Literal

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from formationkit.control.law import Law, Tracking
from formationkit.control.problems import WorldProblem
from formationkit.control.range_capture import PenaltyRate, PenaltyWindow, steering
from formationkit.control.station_keeping import StationTargets
from formationkit.dynamics.plant import UNICYCLE
from formationkit.errors import FormationError
from formationkit.measurements import Measurements
from formationkit.variables import Variable

RANGE_RATES = ("filtered", "measured")

_Pos = Annotated[float, Field(gt=0, allow_inf_nan=False)]


class CaptureGains(BaseModel):
    """The gains of (6.6)-(6.8), (6.15) that chapter 6's laws share (the thesis's (6.22)).

    ``gamma`` and ``eps_theta`` have the types of the penalty (6.8)
    (:data:`~formationkit.control.range_capture.PenaltyRate`,
    :data:`~formationkit.control.range_capture.PenaltyWindow`).
    """

    model_config = ConfigDict(extra="forbid", frozen=True)

    vbar: _Pos = Field(
        2.0,
        description="vbar (m/s): the forward speed v of (6.6) while outside the capture disc "
        "(range_station_keeping: the top speed of (6.20)); thesis (6.22): 2.",
    )
    eps_d: _Pos = Field(
        0.2,
        description="eps_d (m): radius of the capture disc B_eps_d of (6.6), inside which "
        "v = omega = 0 (on d_AT, or on e_A for range_station_keeping); thesis (6.22): 0.2.",
    )
    eps_theta: PenaltyWindow = Field(
        0.1,
        description="eps_theta of the penalty sigma (6.8), in (0, 1): no turning while "
        "cos(theta_T) >= 1 - eps_theta, the heading close to the target; thesis (6.22): 0.1.",
    )
    gamma: PenaltyRate = Field(
        3.0,
        description="gamma > 0 of the penalty sigma(x) = 1 - exp(gamma (x + eps_theta - 1)) "
        "(6.8), how fast the turn rate grows away from the target; thesis (6.22): 3.",
    )
    alpha: _Pos = Field(
        20.0,
        description="alpha (1/s): pole of the range filter (6.15), zeta' = -alpha zeta + "
        "alpha d_AT, whose output z stands for the range rate; thesis (6.22): 20.",
    )

    def arrays(self) -> dict:
        """The shared gains as the laws hold them: name -> a JAX scalar."""
        return {name: jnp.asarray(getattr(self, name)) for name in CaptureGains.model_fields}


class TargetCaptureParams(CaptureGains):
    """The ``target_capture`` law (6.5)-(6.8), (6.15)-(6.16); defaults: the thesis's (6.22)."""

    range_rate: Literal["filtered", "measured"] = Field(
        "filtered",
        description="'filtered': (6.15)-(6.16), the range alone (the thesis's section 6.3); "
        "'measured': (6.7) with d_AT' read as v times station_range_slope, the range's slope "
        "along the heading.",
    )
    sample_period: _Pos | None = Field(
        None,
        description="Seconds between range samples, each held until the next (a zero-order "
        "hold, taken at the end of the step that reaches each period; RK4 only). None: a "
        "continuous range. formationkit's addition: the thesis's range is continuous.",
    )


_AGENT = ("agent",)


class TargetCaptureLaw(Law):
    """The capture law (6.5)-(6.8), or (6.5), (6.6), (6.8), (6.15)-(6.16), per vehicle.

    State ``zeta`` ``(V,)``, the filter (6.15); with a ``sample_period``, also the held
    range ``range_held`` and the time since its sample ``sample_age`` ``(V,)``. Vehicle v
    reads ``station_range`` row v (and ``station_range_slope`` row v with the measured range
    rate). The command is ``[v, omega]`` per vehicle (the unicycle's inputs).
    """

    name = "target_capture"
    Params = TargetCaptureParams
    problem = WorldProblem
    input = UNICYCLE
    default_plant = "unicycle"
    measurements = ("station_range", "station_range_slope")
    """Both kinds; :meth:`reads` reads the slope only with ``range_rate = "measured"``."""
    references = ()
    variables = {
        "range": Variable(
            _AGENT,
            "m",
            "ranges d_i = ||p_A - p_i|| to the stations as the law used them (5.10); d_AT of (6.2)",
        ),
        "range_rate_used": Variable(
            _AGENT, "m/s", "range rate the law used: d_AT' in (6.7) or z in (6.16)"
        ),
        "filtered_range_rate": Variable(
            _AGENT, "m/s", "filtered range rate z = -alpha zeta + alpha d_AT of (6.15)"
        ),
        "filtered_range": Variable(_AGENT, "m", "range filter state zeta of (6.15)"),
        "captured": Variable(
            _AGENT, "1", "1 once d_AT (or e_A) <= eps_d, the capture disc of (6.6): v = 0"
        ),
    }
    figures = ("station_path", "capture_signals", "heading_inputs")

    n_agents: int = eqx.field(static=True)
    vbar: jax.Array
    eps_d: jax.Array
    eps_theta: jax.Array
    gamma: jax.Array
    alpha: jax.Array
    true_targets: StationTargets
    """The target T's true position, for :meth:`tracking` only: the law never reads it."""
    range_rate: str = eqx.field(static=True, default="filtered")
    sample_period: float | None = eqx.field(static=True, default=None)

    def __init__(self, params: TargetCaptureParams, true_targets: StationTargets):
        """The law of the checked ``params`` for the vehicles whose target T's true position
        ``true_targets`` (``(V, 2)``, for :meth:`tracking` only) gives V."""
        self.n_agents = int(true_targets.targets.shape[0])
        for name, value in params.arrays().items():
            setattr(self, name, value)
        self.true_targets = true_targets
        self.range_rate = params.range_rate
        self.sample_period = params.sample_period

    @property
    def has_reset(self) -> bool:
        """A sampled range jumps to its new sample after the step that reaches it."""
        return self.sample_period is not None

    def reads(self) -> dict:
        rows = np.arange(self.n_agents)
        if self.range_rate == "measured":
            return {"station_range": rows, "station_range_slope": rows}
        return {"station_range": rows}

    def init(self, y0: Measurements):
        d = jnp.asarray(y0.take("station_range", np.arange(self.n_agents)), dtype=jnp.float64)
        state = {"zeta": d}  # zeta(0) = d_AT(0): z(0) = 0
        if self.sample_period is not None:
            state["range_held"] = d  # the first sample, at t = 0
            state["sample_age"] = jnp.zeros_like(d)
        return state

    def _range(self, y: Measurements, z):
        """The range the law uses: this instant's, or the held sample."""
        if self.sample_period is not None:
            return z["range_held"]
        return y.take("station_range", np.arange(self.n_agents))

    def _parts(self, y: Measurements, z):
        """``(d, v, rate used, distance used, z)`` of (6.6)-(6.7) or (6.15)-(6.16)."""
        rows = np.arange(self.n_agents)
        d = self._range(y, z)
        outside = d > self.eps_d
        v = jnp.where(outside, self.vbar, 0.0)  # eq. (6.6)
        filtered = -self.alpha * z["zeta"] + self.alpha * d  # eq. (6.15): z = zeta'
        if self.range_rate == "measured":
            rate, distance = v * y.take("station_range_slope", rows), d  # d_AT' = -v cos(theta_T)
        else:
            rate, distance = filtered, z["zeta"]  # (6.16): z and zeta in place of d_AT', d_AT
        return d, v, outside, rate, distance, filtered

    def command(self, t, y, z):
        """``[v, omega]``: (6.6) and (6.7) (true rate) or (6.16) (filtered)."""
        _, v, outside, rate, distance, _ = self._parts(y, z)
        omega = steering(distance, rate, self.vbar, self.gamma, self.eps_theta)
        omega = jnp.where(outside, omega, 0.0)  # eqs. (6.7), (6.16): 0 on the disc
        return jnp.stack([v, omega], axis=-1)

    def rate(self, t, y, z):
        out = {"zeta": self._parts(y, z)[5]}  # eq. (6.15)
        if self.sample_period is not None:
            out["range_held"] = jnp.zeros_like(z["range_held"])
            out["sample_age"] = jnp.ones_like(z["sample_age"])
        return out

    def reset(self, t, y, z):
        """A new range sample where ``sample_age`` reached ``sample_period`` (within 1e-9 s)."""
        if self.sample_period is None:
            return z
        due = z["sample_age"] >= self.sample_period - 1e-9
        fresh = y.take("station_range", np.arange(self.n_agents))
        return {
            **z,
            "range_held": jnp.where(due, fresh, z["range_held"]),
            "sample_age": jnp.where(due, z["sample_age"] - self.sample_period, z["sample_age"]),
        }

    def record(self, t, y, z) -> dict:
        d, _, outside, rate, _, filtered = self._parts(y, z)
        return {
            "range": d,
            "range_rate_used": rate,
            "filtered_range_rate": filtered,
            "filtered_range": z["zeta"],
            "captured": (~outside).astype(jnp.float64),
        }

    def tracking(self) -> Tracking:
        """``||p_A - p_T(t)||`` of every vehicle, T moving at ``world.station_velocity``."""
        return Tracking(self.true_targets, tuple(range(1, self.n_agents + 1)))

    @classmethod
    def build(cls, problem, params, sensor, plant):
        """The capture law for the unicycles of ``problem``, ranging to its one station T.

        FormationError on ``world.stations`` (not one point in the plane) and on
        ``initial.positions`` for a vehicle starting in ``B_eps_d(T)`` (Problem 6.2.1
        assumes ``d_AT(0) > eps_d``).
        """
        world = problem.stations
        if world.dim != 2 or world.count != 1:
            raise FormationError(
                "target capture ranges to one target in the plane; give one 2D point, got "
                f"{world.count} of dimension {world.dim}",
                field="world.stations",
            )
        positions = np.asarray(problem.initial.positions, dtype=float)
        n_vehicles = positions.shape[0]
        target = np.asarray(world.positions)[0]
        d0 = np.linalg.norm(positions - target, axis=-1)
        if np.any(d0 <= params.eps_d):
            v = int(np.argmax(d0 <= params.eps_d))
            raise FormationError(
                f"vehicle {v + 1} starts {d0[v]:.6g} from the target, inside B_eps_d "
                f"(eps_d = {params.eps_d:g}); Problem 6.2.1 assumes d_AT(0) > eps_d",
                field="initial.positions",
            )
        targets = jnp.broadcast_to(jnp.asarray(target), (n_vehicles, 2))
        return cls(params, StationTargets(targets, world.velocity))
