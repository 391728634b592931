"""Chapter 5 experiments that are not one scenario: the cost maps of section 5.2 and the drift
of Remark 5.1.1. ``make reproduce`` runs both; each writes its figures and returns its claims.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from formationkit.analysis.claims_base import Claim

STATIONS = [[2.0, 0.0], [10.0, 0.0], [6.0, 6.0]]
"""The stations of Cases 1-5."""
INSIDE, OUTSIDE = [8.0, 2.0], [7.0, -2.0]
"""The targets of Cases 1 and 2: inside and outside the stations' triangle."""
WEIGHTS = [0.1, 10.0, 2.0]
"""Unequal lambda_i of (5.9) under which the outside target has a false minimum."""


def false_minima(out: Path, n: int = 40) -> list[Claim]:
    """Where (5.6) and (5.9) end from an ``n x n`` grid of starts on [-20, 30]^2, per target.

    (5.9) runs with equal weights and with :data:`WEIGHTS`. Writes
    ``out/ch5-false-minima/{inside,outside}.png``.
    """
    from formationkit.analysis.cost_maps import critical_points, end_map, grid, hessian_eigenvalues
    from formationkit.plotting import save_figure
    from formationkit.plotting.stations import plot_end_maps

    folder = Path(out) / "ch5-false-minima"
    starts = grid([-20.0, -20.0], [30.0, 30.0], n)
    claims = []
    for label, target in (("inside", INSIDE), ("outside", OUTSIDE)):
        maps = [
            end_map("convex", STATIONS, target, starts),
            end_map("nonconvex", STATIONS, target, starts),
            end_map("nonconvex", STATIONS, target, starts, weights=WEIGHTS),
        ]
        titles = [
            "(5.6), radical-axis cost",
            "(5.9), equal weights",
            f"(5.9), weights {WEIGHTS}",
        ]
        fig = plot_end_maps(maps, titles, target, STATIONS, f"target {target} ({label})")
        save_figure(fig, folder / f"{label}.png")
        convex, equal, weighted = maps
        claims.append(
            Claim(
                scenario="ch5-false-minima",
                where="Prop. 5.2.1, (5.6)",
                claim=f"the convex law ends at p_A* from every start (target {label} the triangle)",
                thesis_value="p_A -> p_A* from every start (global)",
                measured=f"{convex.reached().sum()} of {len(starts)} starts end within 1e-3 of "
                f"p_A* (max miss {convex.miss.max():.2g})",
                holds=bool(convex.reached().all()),
            )
        )
        for name, m, w in (
            ("equal weights", equal, None),
            (f"weights {WEIGHTS}", weighted, WEIGHTS),
        ):
            points = critical_points(m.ends, m.miss)
            minima = [p for p in points if hessian_eigenvalues(p, STATIONS, target, w).min() > 0]
            where = ", ".join(f"({p[0]:.3f}, {p[1]:.3f})" for p in minima) or "none"
            outside = label == "outside"
            claims.append(
                Claim(
                    scenario="ch5-false-minima",
                    where="Sec. 5.2, (5.1), (5.9)",
                    claim="the non-convex law has false minima when the target lies outside the "
                    "stations' region"
                    if outside
                    else "inside the stations' region the non-convex law reaches the target",
                    thesis_value="false stable minima outside the ellipsoidal region"
                    if outside
                    else "global convergence inside the ellipsoidal region",
                    measured=f"{name}, target {label}: {(~m.reached()).sum()} of {len(starts)} "
                    "starts end away from p_A*; false minima (Hessian of (5.1) positive "
                    f"definite): {where}",
                    holds=bool(minima) if outside else not minima,
                )
            )
    return claims


def drift(out: Path) -> list[Claim]:
    """Case 1 with drifting stations (the sweep ``scenarios/sweeps/ch5-drift.toml``).

    Writes ``out/ch5-drift/`` (the sweep store) and ``out/ch5-drift/drift.png``:
    the rms of ``norm(p_A - p_A*(t))`` over the second half of the run against the speed.
    """
    from formationkit.plotting import save_figure
    from formationkit.plotting.stations import plot_drift
    from formationkit.sweep import run_builtin_sweep

    folder = Path(out) / "ch5-drift"
    ds = run_builtin_sweep("ch5-drift", folder)
    speed = np.linalg.norm(np.asarray(ds["world.station_velocity"].values, dtype=float), axis=-1)
    rms = ds["rms_tracking_error"].values
    final = ds["final_tracking_error"].values
    save_figure(plot_drift(speed, rms, final), folder / "drift.png")
    rows = "; ".join(f"{v:g} m/s: {r:.3g}" for v, r in zip(speed, rms, strict=True))
    slope = np.polyfit(speed[speed > 0], rms[speed > 0], 1)[0] if np.sum(speed > 0) > 1 else np.nan
    return [
        Claim(
            scenario="ch5-drift",
            where="Remark 5.1.1",
            claim="slowly drifting stations: the vehicle keeps station up to an error that grows "
            "with the drift speed",
            thesis_value="not studied (beyond the thesis)",
            measured=f"rms norm(p_A - p_A*(t)) over 100-200 s per speed: {rows} (about "
            f"{slope:.3g} s times the speed)",
            holds=bool(
                np.all(np.isfinite(rms)) and np.all(np.diff(rms[np.argsort(speed)]) > -1e-3)
            ),
        )
    ]
