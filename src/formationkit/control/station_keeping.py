"""Adaptive station keeping with range-only localisation, thesis section 5.4, (5.32)-(5.35).

Each vehicle A (a single integrator p_A' = u) knows its own position, measures the
ranges ``d_i`` to M stations it cannot see, and is given the distances ``d_i*``
that define its target ``p_A*``. It runs

* the localiser of section 5.3 (:class:`RangeLocaliser`): filtered models
  (5.19)-(5.23), least squares with forgetting, the bounded update and resetting
  (5.15)-(5.16), (5.21), (5.24), and ``A_hat``, ``b_hat`` of (5.25)-(5.26);
* the trajectory generator ``p_hat_A' = -A_hat p_hat_A + b_hat`` (5.33), the
  gradient flow of the estimated radical-axis cost (5.32);
* the control law (5.34) ``p_A' = p_hat_A' - kappa (p_A - p_hat_A) + f(||D* - D||_inf) sigma_a'``
  with the dither ``sigma_a' = H(t) sigma_a`` (5.35) (:mod:`formationkit.control.dither`).

Vehicles do not sense each other: each has its own estimator and targets, and
``check_locality`` finds every vehicle depending on itself alone. The law computes with
``d_i*`` and its own initial guesses, never a station position; it keeps the true targets
``p_A*(t)`` only for what the loop records as ``tracking_error``.
"""

from __future__ import annotations

from typing import ClassVar

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from formationkit.control.dither import DitherGain, DitherMatrix
from formationkit.control.law import Law, Tracking
from formationkit.control.problems import WorldProblem
from formationkit.control.station_keeping_params import StationKeepingParams
from formationkit.dynamics.plant import VELOCITY
from formationkit.errors import FormationError
from formationkit.estimation.localisation import RangeLocaliser
from formationkit.linalg import symmetric_eigvalsh
from formationkit.measurements import Measurements
from formationkit.variables import Variable


class StationTargets(eqx.Module):
    """``p_A*(t)`` of every vehicle ``(V, n)``: the targets, drifting with the stations."""

    targets: jax.Array
    velocity: jax.Array

    def __call__(self, t):
        return self.targets + jnp.asarray(t, dtype=self.targets.dtype) * self.velocity


def _per_vehicle(value, n_vehicles: int, shape: tuple, field: str) -> np.ndarray:
    """``value`` shared by every vehicle (``shape``) or given per vehicle ``(V, *shape)``."""
    arr = np.asarray(value, dtype=float)
    if arr.shape == shape:
        return np.broadcast_to(arr, (n_vehicles, *shape)).copy()
    if arr.shape == (n_vehicles, *shape):
        return arr
    shapes = f"{list(shape)} (shared) or {[n_vehicles, *shape]} (one per vehicle)"
    raise FormationError(f"expected shape {shapes}, got {list(arr.shape)}", field=field)


def distances_and_targets(params, stations: np.ndarray, n_vehicles: int):
    """``(d_i* (V, M), p_A* (V, n))`` from ``params.target_points`` or ``.target_distances``.

    The Params gave exactly one of them, each distance >= 0. FormationError on
    ``law.target_points`` (not one point, or one per vehicle, of the stations' dimension)
    and ``law.target_distances`` (not one list of M per vehicle; distances no point has,
    (5.8), naming the stations).
    """
    from formationkit.control.radical_axis import distances_to, target_point

    m = stations.shape[0]
    if params.target_points is not None:
        field = "law.target_points"
        points = _per_vehicle(params.target_points, n_vehicles, (stations.shape[1],), field)
        d = np.stack([distances_to(p, stations) for p in points])
        return d, np.stack([target_point(stations, row, field=field) for row in d])
    rows = params.target_distances
    if len(rows) != n_vehicles:
        raise FormationError(
            f"need one list of {m} distances per vehicle ({n_vehicles} vehicles), got "
            f"{len(rows)} lists",
            field="law.target_distances",
        )
    targets = np.stack(
        [target_point(stations, d, field=f"law.target_distances[{v}]") for v, d in enumerate(rows)]
    )
    return np.asarray(rows, dtype=float), targets  # target_point: M distances per vehicle


_AGENT, _AXIS, _STATION = ("agent",), ("agent", "axis"), ("agent", "station")
_PAIR, _EST = ("agent", "pair", "axis"), ("agent", "station", "axis")


class StationKeepingLaw(Law):
    """The adaptive law (5.32)-(5.35) on the localiser (5.21), (5.24), (5.25)-(5.26), per vehicle.

    The trajectory generator (5.33) is the gradient flow of the estimated cost (5.32).

    State: the localiser's (``zeta``, ``varphi`` and ``r``, ``Q``, or ``theta_hat``,
    ``P``), the trajectory generator ``p_hat_A`` ``(V, n)``, the dither ``sigma_a``
    ``(V, n)``, the last received ranges ``range_held`` ``(V, M)``, the mode of the
    bound ``bound_held`` ``(V,)`` (1 where (5.15) holds ``P' = 0``) and the count of
    resets ``resets`` ``(V,)``.
    Vehicle v reads ``own_position[v]`` and ``station_range`` rows ``v M .. v M + M - 1``.
    A range that did not arrive (NaN, a dropout) is replaced by the last one
    received (a zero-order hold, the state ``range_held``, renewed after every
    step), and the estimator rows that use it are not updated for that step.
    """

    name = "station_keeping"
    Params = StationKeepingParams
    problem = WorldProblem
    input = VELOCITY
    default_plant = "single_integrator"
    measurements = ("own_position", "station_range")
    references = ()
    variables = {
        "p_hat_A": Variable(_AXIS, "m", "trajectory generator p_hat_A of (5.33)"),
        "e_hat": Variable(_PAIR, "m", "estimates e_hat_i of e_i = p_i - p_N (5.21), (5.24)"),
        "p_hat_N": Variable(
            _AXIS, "m", "estimate p_hat_N of the reference station p_N (5.21), (5.24)"
        ),
        "station_estimate": Variable(
            _EST, "m", "estimated station positions p_hat_i (5.14), (5.21), (5.24)"
        ),
        "sigma_a": Variable(
            _AXIS, "1", "dither signal sigma_a of (5.35), scaled by f (m) in (5.34)"
        ),
        "dither_gain": Variable(
            _AGENT, "m", "dither gain f(||D* - D||_inf) of (5.34), Assumption 5.4.1"
        ),
        "range": Variable(
            _STATION,
            "m",
            "ranges d_i = ||p_A - p_i|| to the stations as the law used them (5.10); d_AT of (6.2)",
        ),
        "range_received": Variable(
            _STATION, "1", "1 where the range sample arrived, 0 where it was dropped"
        ),
        "model_output": Variable(
            _STATION,
            "m^2",
            "filtered model outputs z_iN, z_N (5.20), (5.23) or z_i (5.11)-(5.12), from d_i^2",
        ),
        "phi": Variable(_AXIS, "m", "regressor phi = s/(s + alpha) [p_A] of (5.13)"),
        "P_lambda_min": Variable(
            _AGENT, "m^-2 s^-1", "smallest eigenvalue of the adaptive gain P of (5.14)-(5.16)"
        ),
        "P_lambda_max": Variable(
            _AGENT, "m^-2 s^-1", "largest eigenvalue of P, bounded by rho_max (5.15)"
        ),
        "A_hat_lambda_min": Variable(
            _AGENT, "m^2", "smallest eigenvalue of A_hat of (5.25), >= eps_A"
        ),
        "bound_held": Variable(_AGENT, "1", "1 where the bound (5.15) holds P' = 0"),
        "resets": Variable(_AGENT, "1", "covariance resets (5.16) so far"),
    }
    figures = ("station_path", "station_errors")

    n_agents: int = eqx.field(static=True)
    localiser: RangeLocaliser
    d_star: jax.Array
    kappa: jax.Array
    H: DitherMatrix
    f: DitherGain
    theta_hat0: jax.Array
    p_hat_A0: jax.Array | None
    sigma_a0: jax.Array
    true_targets: StationTargets
    """The true ``p_A*(t)``, for :meth:`tracking` only: the law never reads it."""
    has_reset: ClassVar[bool] = True
    """P clipped to rho_max, reset at rho_min, estimates projected, after every fixed step."""
    locates_resets: ClassVar[bool] = True
    """The adaptive method locates lambda_min(P) = rho_min (5.16) and the switches of the
    bound (5.15) as events."""
    has_linear_part: ClassVar[bool] = True
    """The trajectory generator (5.33) is the stiff linear part (:meth:`linear_part`)."""

    def __init__(self, params: StationKeepingParams, d_star, true_targets: StationTargets):
        """The law of the checked ``params`` for vehicles given the distances ``d_star``
        ``(V, M)`` to their targets, whose true ``p_A*(t)`` (``(V, n)``, for
        :meth:`tracking` only) fixes n.

        FormationError on ``law.station_guess``, ``law.p_hat_A0``, ``law.sigma_a0`` (not
        shared or one per vehicle, of the right shape), ``law.R`` (guesses outside the
        ball (5.14)), ``law.h`` (not fitting n) and those of the localiser (M > n).
        """
        d_star = np.asarray(d_star, dtype=float)
        n_vehicles, m = d_star.shape
        dim = true_targets.targets.shape[-1]
        localiser = RangeLocaliser(dim, m, params)
        guess = _per_vehicle(params.station_guess, n_vehicles, (m, dim), "law.station_guess")
        theta0 = localiser.rows_from_positions(guess)
        norms = np.linalg.norm(theta0, axis=-1)
        if np.any(norms > params.R):
            v, i = np.unravel_index(int(np.argmax(norms)), norms.shape)
            raise FormationError(
                f"R = {params.R:g} is smaller than ||theta_hat(0)|| = {norms[v, i]:.6g} "
                f"(vehicle {v + 1}, row {i + 1}); the estimates must start in the ball (5.14)",
                field="law.R",
            )
        p_hat0 = params.p_hat_A0
        if p_hat0 is not None:
            p_hat0 = _per_vehicle(p_hat0, n_vehicles, (dim,), "law.p_hat_A0").copy()
        sigma0 = _per_vehicle(params.sigma_a0, n_vehicles, (dim,), "law.sigma_a0")
        self.n_agents = n_vehicles
        self.localiser = localiser
        self.d_star = d_star.copy()  # the caller's arrays are not aliased
        self.kappa = np.asarray(float(params.kappa))
        self.H = DitherMatrix(dim, params.h, params.rho, checked=True)
        self.f = DitherGain(params.dither, checked=True)
        self.theta_hat0 = np.array(theta0, dtype=float)
        self.p_hat_A0 = p_hat0
        self.sigma_a0 = sigma0.copy()
        self.true_targets = true_targets

    @property
    def n_stations(self) -> int:
        return self.localiser.n_stations

    def reads(self) -> dict:
        return {"own_position": None, "station_range": None}

    def _measured(self, y: Measurements):
        """``(d (V, M), received (V, M))``: the ranges of this sample, NaN where lost."""
        d = y.take("station_range", np.arange(self.n_agents * self.n_stations))
        d = d.reshape(self.n_agents, self.n_stations)
        return d, ~jnp.isnan(d)

    def _ranges(self, y: Measurements, z):
        """``(d, received)``: this sample's ranges, the last received where a sample was lost."""
        d, received = self._measured(y)
        return jnp.where(received, d, z["range_held"]), received

    def init(self, y0: Measurements):
        p = y0.take("own_position", np.arange(self.n_agents))
        d, _ = self._measured(y0)  # the first sample: noise-free
        state = self.localiser.init(p, d, self.theta_hat0)
        state["range_held"] = d
        p_hat = p if self.p_hat_A0 is None else jnp.broadcast_to(self.p_hat_A0, p.shape)
        state["p_hat_A"] = jnp.asarray(p_hat, dtype=jnp.float64)
        state["sigma_a"] = jnp.broadcast_to(self.sigma_a0, p.shape).astype(jnp.float64)
        state["resets"] = jnp.zeros(p.shape[:1])  # covariance resets (5.16) so far, per vehicle
        return state

    def _parts(self, t, y, z):
        p = y.take("own_position", np.arange(self.n_agents))
        d, received = self._ranges(y, z)
        A_hat, b_hat = self.localiser.system(self.localiser.estimates(z)[0], self.d_star)
        p_hat_rate = -jnp.einsum("vnm,vm->vn", A_hat, z["p_hat_A"]) + b_hat  # eq. (5.33)
        sigma_rate = jnp.einsum("nm,vm->vn", self.H(t), z["sigma_a"])  # eq. (5.35)
        gain = self.f(jnp.max(jnp.abs(self.d_star - d), axis=-1))  # f(||D* - D||_inf)
        u = (
            p_hat_rate - self.kappa * (p - z["p_hat_A"]) + gain[:, None] * sigma_rate  # eq. (5.34)
        )
        return p, d, received, u, p_hat_rate, sigma_rate, gain, A_hat

    def linear_part(self, t, y, z):
        """The stiff linear part of (5.33)-(5.34) for the exponential method:
        ``p_hat_A' = -A_hat p_hat_A + b_hat`` with ``A_hat`` of (5.25) (eigenvalues up to the
        squared station spread), followed by ``u = p_hat_A' - kappa (p_A - p_hat_A) + ...``."""
        from formationkit.sim.exponential import LinearPart

        A_hat, _ = self.localiser.system(self.localiser.estimates(z)[0], self.d_star)
        return LinearPart("p_hat_A", A_hat, self.kappa)

    def command(self, t, y, z):
        """``u = p_hat_A' - kappa (p_A - p_hat_A) + f(||D* - D||_inf) sigma_a'``, eq. (5.34)."""
        return self._parts(t, y, z)[3]

    def rate(self, t, y, z):
        p, d, received, _, p_hat_rate, sigma_rate, _, _ = self._parts(t, y, z)
        out = self.localiser.rate(self._localiser_state(z), p, d, received)
        out["p_hat_A"] = p_hat_rate
        out["sigma_a"] = sigma_rate
        out["resets"] = jnp.zeros_like(z["resets"])
        out["range_held"] = jnp.zeros_like(z["range_held"])
        return out

    @staticmethod
    def _localiser_state(z):
        own = ("p_hat_A", "sigma_a", "resets", "range_held")
        return {k: v for k, v in z.items() if k not in own}

    def reset(self, t, y, z):
        p = y.take("own_position", np.arange(self.n_agents))
        due = self.localiser.reset_margin(z) < 0
        new = self.localiser.reset(self._localiser_state(z), p, due)
        held, _ = self._ranges(y, z)  # a received sample replaces the held one
        return {**z, **new, "resets": z["resets"] + due, "range_held": held}

    def _margins(self, y, z):
        """``(reset, bound)`` margins per vehicle ``(V,)``: (5.16) and the mode of (5.15)."""
        p = y.take("own_position", np.arange(self.n_agents))
        state = self._localiser_state(z)
        return self.localiser.reset_margin(state), self.localiser.bound_margin(state, p)

    def reset_margin(self, t, y, z):
        """The adaptive method's event: the smallest margin of every vehicle's reset (5.16),
        ``(lambda_min(P) - rho_min) / rho_min``, and of its bound's mode (5.15).

        +inf when resetting is off and ``rho_max`` is infinite.
        """
        reset, bound = self._margins(y, z)
        return jnp.minimum(jnp.min(reset), jnp.min(bound))

    def jump(self, t, y, z):
        """At a located event: the vehicles whose ``lambda_min(P)`` reached ``rho_min`` get
        ``rho0 I`` (5.16); those whose bound (5.15) switched, the other mode."""
        reset, bound = self._margins(y, z)
        level = jnp.maximum(jnp.minimum(jnp.min(reset), jnp.min(bound)), 0.0) + 1e-9
        due = reset <= level
        p = y.take("own_position", np.arange(self.n_agents))
        new = self.localiser.reset(self._localiser_state(z), p, due, switch=bound <= level)
        return {**z, **new, "resets": z["resets"] + due}

    def record(self, t, y, z) -> dict:
        _, d, received, _, _, _, gain, A_hat = self._parts(t, y, z)
        theta_hat, P = self.localiser.estimates(z)
        e_hat, p_hat_n = self.localiser.relative_estimates(theta_hat)
        model, phi = self.localiser.model(z, y.take("own_position", np.arange(self.n_agents)), d)
        lam_P = symmetric_eigvalsh(P)
        return {
            "p_hat_A": z["p_hat_A"],
            "e_hat": e_hat,
            "p_hat_N": p_hat_n,
            "station_estimate": self.localiser.station_estimates(theta_hat),
            "sigma_a": z["sigma_a"],
            "dither_gain": gain,
            "range": d,
            "range_received": received.astype(jnp.float64),
            "model_output": model,
            "phi": phi,
            "P_lambda_min": lam_P[:, 0],
            "P_lambda_max": lam_P[:, -1],
            "A_hat_lambda_min": symmetric_eigvalsh(A_hat)[:, 0],
            "bound_held": z["bound_held"],
            "resets": z["resets"],
        }

    def tracking(self) -> Tracking:
        """``eps_A = ||p_A - p_A*(t)||`` of every vehicle (5.40); p_A* drifts with the stations."""
        return Tracking(self.true_targets, tuple(range(1, self.n_agents + 1)))

    @classmethod
    def build(cls, problem, params, sensor, plant):
        """The law (5.32)-(5.35) for the vehicles of ``problem``; ``p_A*`` from ``d_i*`` (5.8).

        FormationError on ``world.stations``, ``law.target_*``
        (:func:`distances_and_targets`) and those of the constructor.
        """
        from formationkit.control.radical_axis import check_stations

        world = problem.stations
        n_vehicles = np.asarray(problem.initial.positions).shape[0]
        stations = check_stations(np.asarray(world.positions), field="world.stations")
        d_star, targets = distances_and_targets(params, stations, n_vehicles)
        return cls(params, d_star, StationTargets(np.asarray(targets, dtype=float), world.velocity))
