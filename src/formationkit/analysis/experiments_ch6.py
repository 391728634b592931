"""Chapter 6 experiments that are not one scenario: the capture time of target capture against
the initial heading (the thesis gives none) and against the filter pole alpha. ``make
reproduce`` runs them; each writes its figure and returns its claims.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from formationkit.analysis.claims_base import Claim
from formationkit.analysis.claims_ch6 import THESIS_CAPTURE_TIME

GAMMA, EPS_THETA = 3.0, 0.1
"""fig6.4's gains (the thesis's (6.22)), those of the phase portrait."""


def capture_times(out: Path) -> list[Claim]:
    """fig6.4 (filtered) and ch6-capture-true-rate from 72 headings, and fig6.4 over alpha.

    Writes ``out/ch6-capture/`` (three sweep stores), ``out/ch6-capture/capture-times.png`` and
    the phase portrait of (6.12) for fig6.4's gains, ``out/ch6-capture/phase-portrait.png``
    (Fig. 6.3). The capture time is the sweep's settling time of ``norm(p_A - p_T)`` below eps_d.
    """
    from formationkit.plotting import save_figure
    from formationkit.plotting.range_capture import plot_capture_times, plot_phase_portrait
    from formationkit.sweep import run_builtin_sweep

    folder = Path(out) / "ch6-capture"
    times, claims = {}, []
    headings = None
    for mode, label in (("filtered", "filtered (6.16)"), ("true", "true rate (6.7)")):
        ds = run_builtin_sweep(f"ch6-headings-{mode}", folder / f"headings-{mode}")
        headings = np.asarray(ds["initial.headings"].values, dtype=float)[:, 0]
        t = ds["tracking_settling_time"].values
        times[label] = t
        captured = np.isfinite(t)
        claims.append(
            Claim(
                scenario="ch6-capture",
                where="Prop. 6.2.1 (ii)",
                claim="capture from any initial heading",
                thesis_value="every heading is captured",
                measured=f"{label}: {int(captured.sum())} of {t.size} headings captured; capture "
                f"time min {np.nanmin(t):.4g} s (heading {np.degrees(headings[np.argmin(t)]):.0f} "
                f"deg), median {np.median(t):.4g} s, max {np.max(t):.4g} s (heading "
                f"{np.degrees(headings[np.argmax(t)]):.0f} deg); thesis: about "
                f"{THESIS_CAPTURE_TIME:g} s from an unstated heading",
                holds=bool(np.all(captured)),
            )
        )
    ds = run_builtin_sweep("ch6-alpha", folder / "alpha")
    alphas = np.asarray(ds["law.alpha"].values, dtype=float)
    alpha_times = ds["tracking_settling_time"].values
    rows = "; ".join(f"{a:g}: {t:.4g} s" for a, t in zip(alphas, alpha_times, strict=True))
    claims.append(
        Claim(
            scenario="ch6-capture",
            where="Sec. 6.3, (6.15)-(6.16)",
            claim="the filtered range rate replaces d_AT' (capture without a range-rate sensor)",
            thesis_value="capture with alpha = 20; other alphas beyond the thesis",
            measured=f"capture time at theta_h(0) = 0 against alpha: {rows}",
            holds=bool(np.all(np.isfinite(alpha_times))),
        )
    )
    fig = plot_capture_times(headings, times, alphas, alpha_times, THESIS_CAPTURE_TIME)
    save_figure(fig, folder / "capture-times.png")
    save_figure(plot_phase_portrait(GAMMA, EPS_THETA), folder / "phase-portrait.png")
    return claims
