"""Claims of the built-ins that run a thesis law on another vehicle (beyond the thesis).

``ch3-unicycles`` runs fig3.6's regulation law (3.24)-(3.26) on unicycles (2.3)-(2.5)
through the point q_i = p_i + l e_i ahead of each axle. The near-identity mapping makes
q_i' = u_i exactly, so the steered points must move as fig3.6's single integrators (the
reference run is fig3.6 itself on the same time grid), the axles must trail them by l, and
the turn rate is bounded by norm(u_i) / l: the price of a small offset.

``ch3-crazyflies`` (and ``ch3-crazyflies-3d``) fly fig3.6's law on crazyflow's Crazyflies at
0.25 x the thesis's gains: they must fly (nobody falls), and in the plane keep the shape
within 1.5 x of fig3.6's single integrators at the same gains.

``ch4-crazyflies`` flies chapter 4's adaptive virtual-leader law through the feedforward
setpoint: the drones must fly, the projection (4.10) must keep beta_hat in S, and Theorem
4.3.1's tracking and prediction errors are measured against the thesis's zero (the firmware's
lag and the rotor drag are no part of (4.22)).

``ch5-crazyflie`` flies chapter 5's 3D station keeping: the estimate must reach the target,
and the drone must keep station there (Theorem 5.4.1), which it does not.
"""

from __future__ import annotations

import numpy as np

from formationkit.analysis.claims_base import Claim, projection_claim, scenario_of
from formationkit.analysis.metrics import shape_error


def _single_integrator_run(sc):
    """fig3.6 on the time grid of scenario ``sc`` (the reference the steered points follow)."""
    from formationkit.runner import run_scenario

    sim = sc.simulation
    overrides = [f"simulation.duration={sim.duration}", f"simulation.dt={sim.dt}"]
    if sim.save_dt is not None:
        overrides.append(f"simulation.save_dt={sim.save_dt}")
    return run_scenario("fig3.6", overrides=overrides).dataset


def _unicycles(ds, transient: float) -> list[Claim]:
    sc, _ = scenario_of(ds)
    offset = float((sc.plant.adapter or {}).get("offset", 0.1))
    reference = _single_integrator_run(sc)
    gap = float(np.abs(ds["position"].values - reference["position"].values).max())
    mine, theirs = shape_error(ds, transient)["max"], shape_error(reference, transient)["max"]
    trail = np.linalg.norm(ds["position"].values - ds["axle_position"].values, axis=-1)
    omega = np.abs(ds["vehicle_input"].sel(input="omega").values)
    bound = np.linalg.norm(ds["control"].values, axis=-1) / offset
    return [
        Claim(
            scenario="ch3-unicycles",
            where="Sec. 3.5.2 on (2.3)-(2.5)",
            claim="the steered points q_i move as fig3.6's single integrators (q_i' = u_i)",
            thesis_value="(beyond the thesis)",
            measured=f"max norm(q_i - p_i of fig3.6) over the run = {gap:.2e} m",
            holds=bool(gap < 1e-6),
        ),
        Claim(
            scenario="ch3-unicycles",
            where="Thm 3.5.1, Fig. 3.6",
            claim="the formation error after the transient is fig3.6's",
            thesis_value="(beyond the thesis)",
            measured=f"max abs(d_ij - d_ij*) for t >= {transient:g} s = {mine:.6f} m "
            f"(fig3.6: {theirs:.6f} m)",
            holds=bool(abs(mine - theirs) < 1e-6),
        ),
        Claim(
            scenario="ch3-unicycles",
            where="(2.3)-(2.5)",
            claim=f"the axles trail the steered points by l = {offset:g} m",
            thesis_value="(beyond the thesis)",
            measured=f"norm(q_i - p_i) in [{trail.min():.12f}, {trail.max():.12f}] m",
            holds=bool(np.abs(trail - offset).max() < 1e-9),
        ),
        Claim(
            scenario="ch3-unicycles",
            where="(2.3)-(2.5)",
            claim="the turn rate pays for the offset: abs(omega_i) <= norm(u_i) / l",
            thesis_value="(beyond the thesis)",
            measured=f"max abs(omega_i) = {omega.max():.3f} rad/s, max norm(u_i) / l = "
            f"{bound.max():.3f} rad/s at l = {offset:g} m",
            holds=bool(np.all(omega <= bound + 1e-12)),
        ),
    ]


def _crazyflies(ds, transient: float) -> list[Claim]:
    """fig3.6's law on Crazyflies at 0.25 x the thesis's gains: they fly (no one below 0.2 m),
    and keep the shape within what single integrators keep at those gains, 1.5 x (the grid
    of make reproduce's ch3-quadrotor-gains)."""
    sc, _ = scenario_of(ds)
    t = ds["time"].values
    e = np.abs(ds["distance_error"].values[t >= transient])
    rms = float(np.sqrt((e**2).mean()))
    heights = ds["altitude"].values if "altitude" in ds else ds["position"].values[..., 2]
    lowest = float(heights.min())
    gains = [float(k) for k in sc.law.model_dump()["gains"]]
    overrides = [f"law.gains={gains}", f"simulation.duration={sc.simulation.duration}"]
    reference = None
    if sc.formation.dim == 2:
        from formationkit.runner import run_scenario

        reference = run_scenario("fig3.6", overrides=overrides).dataset
    claims = [
        Claim(
            scenario=sc.name,
            where="(3.24) on crazyflow's Crazyflies",
            claim="the Crazyflies fly the formation (none falls below 0.2 m)",
            thesis_value="(beyond the thesis)",
            measured=f"lowest height {lowest:.3g} m; rms distance error after "
            f"{transient:g} s {rms:.3g} m",
            holds=lowest > 0.2,
        )
    ]
    if reference is not None:
        r = np.abs(reference["distance_error"].values[reference["time"].values >= transient])
        theirs = float(np.sqrt((r**2).mean()))
        claims.append(
            Claim(
                scenario=sc.name,
                where="(3.24), fig3.6 at the same gains",
                claim="they keep the shape within 1.5 x of single integrators at the same gains",
                thesis_value="(beyond the thesis)",
                measured=f"rms {rms:.3g} m against {theirs:.3g} m ({rms / theirs:.2f} x)",
                holds=rms <= 1.5 * theirs,
            )
        )
    return claims


def _adaptive_crazyflies(ds, transient: float) -> list[Claim]:
    """ch4-crazyflies: they fly, beta_hat stays in S, and the errors after the transient."""
    sc, params = scenario_of(ds)
    t = ds["time"].values
    late = t >= transient
    track = ds["tracking_error"].values.max(axis=1)
    prediction = np.abs(ds["prediction_error"].values).max(axis=(1, 2))
    lowest = float(ds["position"].values[..., 2].min())
    return [
        Claim(
            scenario=sc.name,
            where="(4.6), (4.15) on crazyflow's Crazyflies",
            claim="the Crazyflies fly the adaptive law (none falls below 0.2 m)",
            thesis_value="(beyond the thesis)",
            measured=f"lowest height {lowest:.3g} m",
            holds=lowest > 0.2,
        ),
        Claim(
            scenario=sc.name,
            where="Thm 4.3.1, Cor. 4.4.1 on Crazyflies",
            claim="every Crazyflie tracks p_i* asymptotically (below 5 cm after the transient)",
            thesis_value="p_i -> p_i* asymptotically",
            measured=f"max over agents of norm(p_i - p_i*) after {transient:g} s: "
            f"{track[late].max():.3g} m, at t = {t[-1]:g} s {track[-1]:.3g} m",
            holds=bool(track[late].max() < 0.05),
        ),
        Claim(
            scenario=sc.name,
            where="Thm 4.3.1 on Crazyflies",
            claim="theta_tilde^T phi converges to zero (below 0.05 m/s^2 after the transient)",
            thesis_value="-> 0 asymptotically",
            measured=f"max abs(theta_tilde^T phi) after {transient:g} s: "
            f"{prediction[late].max():.3g} m/s^2",
            holds=bool(prediction[late].max() < 0.05),
        ),
        projection_claim(sc.name, ds, params),
    ]


def _station_crazyflie(ds, transient: float) -> list[Claim]:
    """ch5-crazyflie: p_hat_A reaches p_A*, and the Crazyflie keeps station there."""
    sc, _ = scenario_of(ds)
    t = ds["time"].values
    target = np.asarray(sc.law.model_dump()["target_points"], dtype=float)
    estimate = np.linalg.norm(ds["p_hat_A"].values[-1] - target, axis=-1).max()
    error = float(ds["tracking_error"].values[-1].max())
    lowest = float(ds["position"].values[..., 2].min())
    fell = float(t[np.argmax(ds["position"].values[..., 2].min(axis=1) < 0.2)])
    command = np.linalg.norm(ds["control"].values[t <= 1.0], axis=-1).max()
    return [
        Claim(
            scenario=sc.name,
            where="(5.25)-(5.26), (5.33) on a Crazyflie",
            claim="the trajectory generator's p_hat_A converges to the target p_A*",
            thesis_value="p_hat_A -> p_A*",
            measured=f"norm(p_hat_A - p_A*) = {estimate:.3g} m at t = {t[-1]:g} s",
            holds=bool(estimate < 0.05),
        ),
        Claim(
            scenario=sc.name,
            where="Theorem 5.4.1 on a Crazyflie",
            claim="the Crazyflie keeps station at p_A* (norm(p_A - p_A*) -> 0)",
            thesis_value="p_A -> p_A*",
            measured=f"norm(p_A - p_A*) = {error:.3g} m at t = {t[-1]:g} s; lowest height "
            f"{lowest:.3g} m"
            + (f" (below 0.2 m from t = {fell:.3g} s)" if lowest < 0.2 else "")
            + f"; the law's largest command in the first second {command:.3g} m/s",
            holds=bool(lowest > 0.2 and error < 0.05),
        ),
    ]


CLAIMS_VEHICLES = {
    "ch3-unicycles": _unicycles,
    "ch3-crazyflies": _crazyflies,
    "ch3-crazyflies-3d": _crazyflies,
    "ch4-crazyflies": _adaptive_crazyflies,
    "ch5-crazyflie": _station_crazyflie,
}
"""Built-in scenario name -> its check, for the thesis's laws on other vehicles."""
