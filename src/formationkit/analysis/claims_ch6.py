"""Thesis chapter 6 claims (Proposition 6.2.1, section 6.5) checked on results.

A run of the capture law records the range; the capture time is the first record time
with ``d_AT <= eps_d``. The angle theta_T of (6.3)-(6.4) comes from the run's truth
(:func:`formationkit.analysis.stations.with_station_truth`).
"""

from __future__ import annotations

import tomllib

import numpy as np

from formationkit.analysis.claims_base import Claim

THESIS_CAPTURE_TIME = 22.0
"""Section 6.5: "it enters the disc in a finite time (22 seconds)"."""


def _law(ds) -> dict:
    return tomllib.loads(ds.attrs["scenario"])["law"]


def capture_time(t, d, eps_d) -> float:
    """The first time with ``d <= eps_d`` (``inf`` if never)."""
    inside = np.flatnonzero(d <= eps_d)
    return float(t[inside[0]]) if inside.size else np.inf


def _capture(name, ds) -> list[Claim]:
    # the law's closed forms, imported here: reading a result's claims needs no JAX
    from formationkit.control.range_capture import claim_6_11, theta_epsilon

    law = _law(ds)
    eps_d, gamma, eps_theta = law["eps_d"], law["gamma"], law["eps_theta"]
    vbar = law["vbar"]
    t = ds["time"].values
    d = ds["range"].values[:, 0]
    t_cap = capture_time(t, d, eps_d)
    after = t >= t_cap
    still = bool(np.all(ds["control"].values[after, 0, 0] == 0)) if np.any(after) else False
    kept = bool(np.all(d[after] <= eps_d)) if np.any(after) else False
    t_eps = theta_epsilon(gamma, eps_theta)
    angle = ds["station_angle"].values[:, 0, 0]
    # theta_T over the approach: from 5 s on to 1 s before capture
    approach = (t >= 5.0) & (t <= t_cap - 1.0)
    settled = angle[approach] if np.any(approach) else angle[:1]
    rate = ds["station_range_rate"].values[approach, 0, 0] if np.any(approach) else d[:1]
    c611 = claim_6_11(gamma, eps_theta)
    mode = law.get("range_rate", "filtered")
    return [
        Claim(
            scenario=name,
            where="Prop. 6.2.1 (ii), Sec. 6.5",
            claim=f"the vehicle enters B_eps_d(T) in finite time (about {THESIS_CAPTURE_TIME:g} s) "
            "and stops there",
            thesis_value=f"about {THESIS_CAPTURE_TIME:g} s, then stops",
            measured=f"{mode} range rate: inside eps_d = {eps_d:g} from t = {t_cap:.4g} s; "
            + ("stopped (v = 0) and inside from then on" if still and kept else "not kept"),
            holds=bool(np.isfinite(t_cap) and still and kept),
        ),
        Claim(
            scenario=name,
            where="Prop. 6.2.1 (i), (6.10)",
            claim="theta_T settles at the stable equilibrium theta_eps in (0, pi/2) (statement); "
            "at 2 pi - theta_eps (proof, case 6.b)",
            thesis_value="theta_eps in (0, pi/2); proof: 2 pi - theta_eps",
            measured=f"theta_eps = {np.degrees(t_eps):.4g} deg; over the approach (5 s to capture "
            "- 1 s) theta_T spans "
            f"{np.degrees(settled.min()):.4g}-{np.degrees(settled.max()):.4g} deg, ending at "
            f"{np.degrees(settled[-1]):.4g} deg (2 pi - theta_eps = {360 - np.degrees(t_eps):.4g} "
            "deg): the proof's angle, not the statement's",
            holds=bool(abs(settled[-1] - (2 * np.pi - t_eps)) < np.radians(2.0)),
        ),
        Claim(
            scenario=name,
            where="Prop. 6.2.1 (ii) proof",
            claim="d_AT' -> -vbar cos(theta_eps)",
            thesis_value="-vbar cos(theta_eps)",
            measured=f"d_AT' at the end of the approach {rate[-1]:.4g} m/s; -vbar cos(theta_eps) = "
            f"{-vbar * np.cos(t_eps):.4g} m/s",
            holds=bool(abs(rate[-1] + vbar * np.cos(t_eps)) < 0.02 * vbar),
        ),
        Claim(
            scenario=name,
            where="Prop. 6.2.1 (i), (6.11)",
            claim="cos(theta_eps) < 1 - theta_eps",
            thesis_value="cos(theta_eps) < 1 - theta_eps",
            measured=f"cos(theta_eps) = {c611['cos_theta_eps']:.4g}, 1 - theta_eps = "
            f"{1 - c611['theta_eps']:.4g}: false as printed; read as 1 - eps_theta = "
            f"{1 - eps_theta:g}: {'true' if c611['with_eps_theta'] else 'false'}",
            holds=bool(c611["as_printed"]),
        ),
    ]


CLAIMS_CH6 = {
    "fig6.4": lambda ds, transient: _capture("fig6.4", ds),
    "ch6-capture-true-rate": lambda ds, transient: _capture("ch6-capture-true-rate", ds),
}


def _station_keeping(name, ds) -> list[Claim]:
    law = _law(ds)
    eps_d, vbar = law["eps_d"], law["vbar"]
    t = ds["time"].values
    e = ds["range_error"].values[:, 0]
    err = ds["tracking_error"].values[:, 0]
    t_in = capture_time(t, e, eps_d)
    moving = (t > 20.0) & (t < t_in - 1.0)
    speed = ds["control"].values[moving, 0, 0] if np.any(moving) else np.array([np.nan])
    stopped = (
        bool(np.all(ds["control"].values[t >= t_in, 0, 0] == 0)) if np.isfinite(t_in) else False
    )
    return [
        Claim(
            scenario=name,
            where="Sec. 6.5, Figs 6.7-6.8",
            claim="the vehicle reaches p_A* while e_A decays",
            thesis_value="reaches p_A*, e_A decays asymptotically",
            measured=f"e_A <= eps_d = {eps_d:g} from t = {t_in:.4g} s, then stopped; norm(p_A - "
            f"p_A*) {err[0]:.4g} at t = 0, {err[-1]:.4g} at the end (within eps_d in range, not "
            "in position)"
            if np.isfinite(t_in)
            else f"e_A stays above eps_d = {eps_d:g}: {e[-1]:.4g} at t = {t[-1]:g} s",
            holds=bool(np.isfinite(t_in) and stopped),
        ),
        Claim(
            scenario=name,
            where="Sec. 6.4.2, (6.20)",
            claim="v = vbar unless e_A starts increasing",
            thesis_value="v = vbar unless e_A increases",
            measured=f"median v over 20 s to capture {np.median(speed):.3g} m/s = "
            f"{np.median(speed) / vbar:.3g} vbar: with -e_A'/vbar below 1 - eps_theta, sigma of "
            "(6.20) keeps v near its slow fixed point v = vbar (1 - sigma(v / vbar))",
            holds=bool(np.median(speed) > 0.5 * vbar),
        ),
    ]


CLAIMS_CH6["fig6.7"] = lambda ds, transient: _station_keeping("fig6.7", ds)
