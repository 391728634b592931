"""Units and one-line descriptions of every variable a result records.

:data:`VARIABLES` maps each name to ``(units, description)``; :func:`annotate` writes
them onto a dataset's variables as the attributes ``units`` and ``long_name``.

Units are SI, written ``m``, ``m/s``, ``m/s^2``, ``rad``, ``rad/s``, ``s``, ``m^2``,
``1`` for a dimensionless number (a flag, a count, an index, a ratio). The input of a
Brunovsky chain (4.22) ``x_r' = alpha + beta u`` is taken in ``m/s^r`` with ``beta``
dimensionless. A variable whose last axis mixes units lists them in the order of that
axis, separated by commas: the unicycle's ``control`` (v, omega) is ``"m/s, rad/s"``,
chapter 4's ``theta_hat`` (alpha, then the columns of beta) ``"m/s^2, 1"``.

Some units depend on the plant, not on the name: ``control`` is a velocity for single
integrators (2.1), an acceleration for double integrators (2.2), ``m/s^r`` for a chain of
order r. The table holds the units of the built-in scenarios' plants (order 2 for
chapter 4); :func:`plant_units` gives the units of a given plant, which
:meth:`Trajectory.from_records` and the runner use.
"""

from __future__ import annotations

import re

VARIABLES: dict[str, tuple[str, str]] = {
    # the closed loop (sim/system.py) and the plants (dynamics/)
    "position": ("m", "agent positions p_i, (2.1)-(2.5); p_A of chapters 5-6"),
    "velocity": ("m/s", "agent velocities v_i of the double integrator (2.2), x_i2 of (4.22)"),
    "control": (
        "m/s",
        "input u_i: velocity for (2.1), acceleration for (2.2), u_i of (4.22), [v, omega] of the "
        "unicycle (2.3)-(2.5), (6.1)",
    ),
    "heading": ("rad", "unicycle heading theta_h of (2.3)-(2.5), (6.1)"),
    "distance_error": ("m", "distance error d_ij - d_ij* on each constraint edge (i, j) of G_c"),
    "tracking_error": (
        "m",
        "tracking error ||p_i - p_i*(t)||; eps_A = ||p_A - p_A*|| of (5.40) in chapters 5-6",
    ),
    # chapter 3 laws (control/)
    "zeta": ("m", "lumped error state zeta of the regulation model (3.13), (3.16)-(3.17)"),
    "sliding_error": ("m", "sliding-mode error e_i = sum_j (r_ij - r_ij*) of (3.9), (3.11)"),
    "desired_position": ("m", "desired position p_i* = p_i + delta_i of the go-to law (3.6)"),
    "goal_error": ("m", "go-to error ||delta_i|| = ||p_i* - p_i|| of (3.6)"),
    "speed": ("m/s", "speed ||v_i|| = vbar_i gamma(||delta_i||) of (3.6)-(3.7)"),
    "waypoint": ("1", "index of the leader's current target: waypoints, then the final point"),
    "leader_velocity_estimate": (
        "m/s",
        "first follower's estimate of the leader's velocity (feed-forward variant of (3.6))",
    ),
    "velocity_error": ("m/s", "velocity mismatch ||v_i - v_1|| with the leader, CFSFC (3.4)-(3.5)"),
    "delta_1f": ("m", "leader's error delta_1f = p_1 - p_1f to its final point (3.37)-(3.38)"),
    "delta_12": ("m", "first follower's error delta_12 = r_12 - r_12* (3.38)"),
    "f_12": ("1", "backward function f_12(||delta_12||) of (3.35), the leader's view"),
    "s_1": ("m/s", "leader's speed s_1 of (3.37)"),
    "s_2": ("m/s", "first follower's speed s_2 of (3.39)"),
    # chapter 4: the estimator (estimation/adaptation.py) and the runner's truth
    "prediction_error": (
        "m/s^2",
        "prediction error z - theta_hat^T phi = -theta_tilde^T phi of (4.8)-(4.9) (z: m/s^r)",
    ),
    "theta_hat": (
        "m/s^2, 1",
        "estimates theta_hat_j = [alpha_hat_j, beta_hat_j^T] of (4.7), (4.9) (alpha in m/s^r)",
    ),
    "det_beta_hat": ("1", "det(beta_hat), kept away from 0 by the projection (4.10), Remark 4.3.2"),
    "uses_estimate": ("1", "1 where the agent's input (4.6) applies its estimates, else 0"),
    "theta_star": (
        "m/s^2, 1",
        "true parameters theta_j* = [alpha_j(t), beta_j^T] of (4.7), (4.22), from the plant",
    ),
    "parameter_error": (
        "m/s^2, 1",
        "max over entries of |theta_hat - theta*| (Lemma 4.3.1 iv): alpha (m/s^r) and beta (1) "
        "entries mixed",
    ),
    # chapter 5: station keeping (control/station_keeping.py)
    "p_hat_A": ("m", "trajectory generator p_hat_A of (5.33)"),
    "e_hat": ("m", "estimates e_hat_i of e_i = p_i - p_N (5.21), (5.24)"),
    "p_hat_N": ("m", "estimate p_hat_N of the reference station p_N (5.21), (5.24)"),
    "station_estimate": ("m", "estimated station positions p_hat_i (5.14), (5.21), (5.24)"),
    "sigma_a": ("1", "dither signal sigma_a of (5.35), scaled by f (m) in (5.34)"),
    "dither_gain": ("m", "dither gain f(||D* - D||_inf) of (5.34), Assumption 5.4.1"),
    "range": (
        "m",
        "ranges d_i = ||p_A - p_i|| to the stations as the law used them (5.10); d_AT of (6.2)",
    ),
    "range_received": ("1", "1 where the range sample arrived, 0 where it was dropped"),
    "model_output": (
        "m^2",
        "filtered model outputs z_iN, z_N (5.20), (5.23) or z_i (5.11)-(5.12), from d_i^2",
    ),
    "phi": ("m", "regressor phi = s/(s + alpha) [p_A] of (5.13)"),
    "P_lambda_min": ("m^-2 s^-1", "smallest eigenvalue of the adaptive gain P of (5.14)-(5.16)"),
    "P_lambda_max": ("m^-2 s^-1", "largest eigenvalue of P, bounded by rho_max (5.15)"),
    "A_hat_lambda_min": ("m^2", "smallest eigenvalue of A_hat of (5.25), >= eps_A"),
    "bound_held": ("1", "1 where the bound (5.15) holds P' = 0"),
    "resets": ("1", "covariance resets (5.16) so far"),
    # chapter 5: what only the run knows (analysis/stations.py)
    "station_position": ("m", "true station positions p_i, p_N (from the run, never the law)"),
    "target": ("m", "target point p_A* (5.8), drifting with the stations (Remark 5.1.1)"),
    "generator_error": ("m", "generator error ||p_A - p_hat_A|| of (5.33)-(5.34)"),
    "e_error": ("m", "estimation error ||e_i - e_hat_i|| = ||e_tilde_i|| of (5.29)"),
    "p_N_error": ("m", "estimation error ||p_N - p_hat_N|| = ||p_tilde_N|| of (5.30)"),
    "station_error": ("m", "station estimation error ||p_i - p_hat_i|| of (5.14)"),
    "delta": ("m^2", "filter errors delta_i = theta_i^T phi - z_i of (5.27)-(5.28)"),
    # chapter 6: range-only unicycles (control/target_capture.py, range_station_keeping.py)
    "range_rate_used": ("m/s", "range rate the law used: d_AT' in (6.7) or z in (6.16)"),
    "filtered_range": ("m", "range filter state zeta of (6.15)"),
    "filtered_range_rate": ("m/s", "filtered range rate z = -alpha zeta + alpha d_AT of (6.15)"),
    "captured": ("1", "1 once d_AT (or e_A) <= eps_d, the capture disc of (6.6): v = 0"),
    "range_error": ("m", "range error e_A = ||D - D*|| / sqrt(M) of (6.18) (or Remark 6.4.1)"),
    "range_error_rate": ("m/s", "filtered rate z_e of e_A, the filter (6.15) on (6.18)"),
    "station_angle": ("rad", "angle theta_hi from p_i - p_A to the heading (6.3)-(6.4), (6.17)"),
    "station_range_rate": ("m/s", "true range rate d_i' = -v cos(theta_hi) of (6.3)"),
    # Brunovsky chain states x3, x4, ... (4.22): any order, by describe()
}

ERRORS: tuple[str, ...] = (
    "distance_error",
    "tracking_error",
    "zeta",
    "sliding_error",
    "goal_error",
    "velocity_error",
    "delta_1f",
    "delta_12",
    "prediction_error",
    "parameter_error",
    "generator_error",
    "e_error",
    "p_N_error",
    "station_error",
    "delta",
    "range_error",
)
"""The error-like variables, in the order ``formationkit show`` lists their final values."""

TIME = ("s", "time t")
"""Units and description of the ``time`` coordinate."""

_CHAIN = re.compile(r"^x(\d+)$")


def describe(name: str) -> tuple[str, str] | None:
    """``(units, description)`` of a recorded variable, or ``None`` if it has no entry."""
    if name in VARIABLES:
        return VARIABLES[name]
    m = _CHAIN.match(name)
    if m and int(m.group(1)) >= 3:  # chain states beyond position and velocity (4.22)
        k = int(m.group(1))
        return f"m/s^{k - 1}", f"chain state x_i{k} = p_i^({k - 1}) of (4.22)"
    return None


def _order(plant) -> int | None:
    """How many times the input is integrated to give the position, or None (unicycle)."""
    from formationkit.dynamics.integrators import DoubleIntegrator, SingleIntegrator

    if plant.input_names:
        return None
    if hasattr(plant, "order"):
        return int(plant.order)
    if isinstance(plant, DoubleIntegrator):
        return 2
    if isinstance(plant, SingleIntegrator):
        return 1
    return None


def _per_order(r: int) -> str:
    return "m/s" if r == 1 else f"m/s^{r}"


def plant_units(plant) -> dict[str, str]:
    """The units that depend on ``plant``: its input ``control`` and chapter 4's estimates.

    Single integrators (2.1): ``m/s``; double integrators (2.2): ``m/s^2``; a chain of
    order r (4.22): ``m/s^r`` (beta dimensionless); the unicycle: ``"m/s, rad/s"``.
    A plant of another kind gets ``{}`` (the table's units).
    """
    if tuple(plant.input_names) == ("v", "omega"):
        return {"control": "m/s, rad/s"}
    r = _order(plant)
    if r is None:
        return {}
    out = {"control": _per_order(r)}
    if hasattr(plant, "alpha"):  # chapter 4's plant: z and alpha are the r-th derivative
        out["prediction_error"] = _per_order(r)
        for name in ("theta_hat", "theta_star", "parameter_error"):
            out[name] = f"{_per_order(r)}, 1"
    return out


def annotate(ds, units: dict[str, str] | None = None, names=None):
    """``ds`` with ``units`` and ``long_name`` on each variable that has an entry (in place).

    ``units`` overrides the table's units by name (:func:`plant_units`); ``names``
    restricts the variables annotated (default: every data variable). The ``time``
    coordinate gets ``units = "s"``. Variables without an entry are left as they are.
    """
    units = units or {}
    for name in ds.data_vars if names is None else names:
        if name not in ds.data_vars:
            continue
        entry = describe(str(name))
        if entry is None:
            continue
        ds[name].attrs["units"] = units.get(str(name), entry[0])
        ds[name].attrs["long_name"] = entry[1]
    if "time" in ds.coords and names is None:
        ds["time"].attrs.setdefault("units", TIME[0])
        ds["time"].attrs.setdefault("long_name", TIME[1])
    return ds
