"""Thesis chapter 4 claims (Theorem 4.3.1, Lemma 4.3.1, Proposition 4.4.1) checked on results."""

from __future__ import annotations

import numpy as np

from formationkit.analysis.claims_base import Claim, below_from, projection_claim, scenario_of


def fig42(ds, transient: float) -> list[Claim]:
    _, params = scenario_of(ds)
    t = ds["time"].values
    track = ds["tracking_error"].values.max(axis=1)
    pred = np.abs(ds["prediction_error"].values).max(axis=(1, 2))
    last = t >= t[-1] - 10.0
    early = (t > 0) & (t <= 10.0)
    return [
        Claim(
            scenario="fig4.2",
            where="Thm 4.3.1, Cor. 4.4.1, Sec. 4.5",
            claim="every agent tracks p_i* asymptotically despite the uncertainty (tracks "
            "perfectly)",
            thesis_value="p_i -> p_i* asymptotically, tracks perfectly",
            measured=f"max over agents of norm(p_i - p_i*): {track[-1]:.3g} at t = {t[-1]:g} s, "
            f"max over the last 10 s {track[last].max():.3g}, "
            f"{below_from(t, track, 1e-3)} (alpha_i(t) varies slowly; the theorem "
            "treats it as piecewise constant)",
            holds=bool(track[last].max() < 1e-4),
        ),
        Claim(
            scenario="fig4.2",
            where="Thm 4.3.1, Fig. 4.4",
            claim="theta_tilde^T phi converges to zero",
            thesis_value="-> 0 asymptotically",
            measured=f"max abs(theta_tilde^T phi): {pred[early].max():.3g} for t <= 10 s, "
            f"{pred[last].max():.3g} over the last 10 s",
            holds=bool(pred[last].max() < 1e-4),
        ),
        projection_claim("fig4.2", ds, params),
    ]


def ch4_pe(ds, transient: float) -> list[Claim]:
    _, params = scenario_of(ds)
    t = ds["time"].values
    track = ds["tracking_error"].values.max(axis=1)
    theta_err = ds["parameter_error"].values.max(axis=1)
    return [
        Claim(
            scenario="ch4-pe",
            where="Thm 4.3.1",
            claim="every agent tracks p_i* asymptotically (alpha_i constant)",
            thesis_value="p_i -> p_i* asymptotically",
            measured=f"max norm(p_i - p_i*): {track[-1]:.3g} at t = {t[-1]:g} s; "
            f"{below_from(t, track, 1e-3)}",
            holds=bool(track[-1] < 1e-4),
        ),
        Claim(
            scenario="ch4-pe",
            where="Lemma 4.3.1 (iv)",
            claim="with phi / psi persistently exciting, theta_hat -> theta* (the true alpha, "
            "beta)",
            thesis_value="theta_hat -> theta* under PE",
            measured=f"max abs(theta_hat - theta*): {theta_err[0]:.3g} at t = 0, "
            f"{theta_err[-1]:.3g} at t = {t[-1]:g} s; {below_from(t, theta_err, 1e-3)}",
            holds=bool(theta_err[-1] < 1e-4),
        ),
        projection_claim("ch4-pe", ds, params),
    ]


def fig45(ds, transient: float) -> list[Claim]:
    _, params = scenario_of(ds)
    t = ds["time"].values
    v_err = ds["velocity_error"].values[:, 1:].max(axis=1)  # followers' norm(v_i - v_1)
    d_err = np.abs(ds["distance_error"].values).max(axis=1)
    return [
        Claim(
            scenario="fig4.5",
            where="Prop. 4.4.1, Figs 4.6-4.7",
            claim="the followers' velocities converge to v_c despite the uncertainty",
            thesis_value="v_i -> v_c asymptotically",
            measured=f"max norm(v_i - v_c): {v_err.max():.3g} over the run, {v_err[-1]:.3g} at t = "
            f"{t[-1]:g} s; {below_from(t, v_err, 1e-3)}",
            holds=bool(v_err[-1] < 1e-3),
        ),
        Claim(
            scenario="fig4.5",
            where="Prop. 4.4.1, Fig. 4.6",
            claim="the desired shape is acquired: every d_ij -> d_ij* = 3",
            thesis_value="3 (equilateral triangle)",
            measured=f"max abs(d_ij - d_ij*): {d_err.max():.3g} over the run, {d_err[-1]:.3g} at "
            f"the end; {below_from(t, d_err, 1e-3)}",
            holds=bool(d_err[-1] < 1e-3),
        ),
        projection_claim("fig4.5", ds, params),
    ]


CLAIMS_CH4 = {"fig4.2": fig42, "fig4.5": fig45, "ch4-pe": ch4_pe}
