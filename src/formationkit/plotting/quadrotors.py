"""Tables and the figure of the quadrotor experiments
(:mod:`formationkit.analysis.experiments_quad`): the formation error against a common gain
scale on single integrators and on Crazyflies, and the gradient tuning."""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np

from formationkit.plotting.scale import load_pyplot

COLORS = {
    "single integrator": "tab:blue",
    "crazyflie, integrated setpoint": "tab:red",
    "crazyflie, measured setpoint": "tab:orange",
}


def write_gain_tables(folder: Path, grids: dict, tuned: dict) -> None:
    """``gains.csv`` (a row per plant and scale), ``tuning.csv`` (a row per iterate) and
    ``quadrotor-gains.md`` (both, and the gradient check)."""
    rows = [
        [label, f"{s:g}", f"{g['rms'][i]:.6g}", f"{g['max'][i]:.6g}", f"{g['lowest'][i]:.4g}",
         "yes" if g["crashed"][i] else "no"]
        for label, g in grids.items() for i, s in enumerate(g["scales"])
    ]  # fmt: skip
    header = ["plant", "gain scale", "rms |e| (m)", "max |e| (m)", "lowest altitude (m)", "crashed"]
    with open(folder / "gains.csv", "w", newline="") as f:
        csv.writer(f).writerows([header, *rows])
    history = tuned["history"]
    n = len(history[0]["gains"])
    tune_header = ["iteration", "cost J", "effort E", "bound", *(f"k{i + 1}" for i in range(n))]
    tune_rows = [
        [str(h["iteration"]), f"{h['cost']:.6g}", f"{h['effort']:.6g}", f"{h['bound']:.6g}",
         *(f"{k:.4g}" for k in h["gains"])]
        for h in history
    ]  # fmt: skip
    with open(folder / "tuning.csv", "w", newline="") as f:
        csv.writer(f).writerows([tune_header, *tune_rows])
    lines = ["# fig3.6's regulation law on Crazyflies: gains", ""]
    lines += markdown_lines(header, rows)
    horizon = f"{tuned['horizon']:g} s"
    lines += ["", f"## Tuned by gradient (J = integral of ||zeta||^2 over {horizon}, E <= bound)"]
    lines += [""]
    lines += markdown_lines(tune_header, tune_rows)
    lines += [
        "",
        f"Gradient at the start against central differences: max relative difference "
        f"{tuned['relative_error']:.2e}; the first gradient (compile and run) took "
        f"{tuned['first_gradient_seconds']:.1f} s.",
        f"Over 50 s, rms |e| after 10 s: {tuned['rerun_start']['rms']:.4g} m at the grid's "
        f"best, {tuned['rerun']['rms']:.4g} m tuned.",
    ]
    (folder / "quadrotor-gains.md").write_text("\n".join(lines) + "\n")


def markdown_lines(header: list[str], rows: list[list[str]]) -> list[str]:
    """The lines of a Markdown table of ``header`` and ``rows``."""
    return [
        "| " + " | ".join(header) + " |",
        "|" + "---|" * len(header),
        *("| " + " | ".join(r) + " |" for r in rows),
    ]


def plot_gain_grid(grids: dict, tuned: dict):
    """Left: rms distance error after the transient against the gain scale, per plant, a
    crash marked x. Right: the largest |distance error| over time at the thesis's gains
    (both plants) and at the grid's best on Crazyflies."""
    plt = load_pyplot()
    fig, (left, right) = plt.subplots(1, 2, figsize=(11, 4.2))
    for label, g in grids.items():
        color = COLORS.get(label)
        ok = ~g["crashed"]
        left.plot(g["scales"][ok], g["rms"][ok], "o-", color=color, label=label)
        if np.any(~ok):
            left.plot(g["scales"][~ok], g["rms"][~ok], "x", color=color, ms=9)
    left.set_xscale("log")
    left.set_yscale("log")
    left.set_xlabel("gain scale s (gains s k, k the thesis's)")
    left.set_ylabel("rms distance error after 10 s (m)")
    left.set_title("x: crashed (altitude < 0.2 m)", fontsize=9)
    left.legend(fontsize=8)
    thesis = list(grids["single integrator"]["scales"]).index(1.0)
    best = tuned["best"]
    for label, i, style in (
        ("single integrator", thesis, "-"),
        ("crazyflie, integrated setpoint", thesis, ":"),
        ("crazyflie, integrated setpoint", best, "-"),
    ):
        g = grids[label]
        s = g["scales"][i]
        right.plot(
            g["time"], g["worst_edge"][i], style, color=COLORS[label], label=f"{label}, s = {s:g}"
        )
    right.set_yscale("log")
    right.set_ylim(1e-3, None)
    right.set_xlabel("time (s)")
    right.set_ylabel("largest |distance error| (m)")
    right.legend(fontsize=8)
    fig.tight_layout()
    return fig
