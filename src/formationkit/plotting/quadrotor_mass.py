"""The table and figure of ``ch4-crazyflie-mass``
(:mod:`formationkit.analysis.experiments_quad_adaptive`): chapter 4's adaptive law on
Crazyflies of three masses, against the law with its estimates held."""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np

from formationkit.plotting.quadrotors import markdown_lines
from formationkit.plotting.scale import load_pyplot

STYLES = ("-", "--", ":")
COLORS = ("tab:blue", "tab:red", "tab:orange", "tab:gray")


def write_mass_table(folder: Path, runs: dict) -> None:
    """``mass.csv`` and ``crazyflie-mass.md``: a row per law and true mass, with the late
    tracking error, the lowest height and agent 1's final estimates."""
    header = ["law", "mass (kg)", "rms |e| (m)", "max |e| (m)", "lowest (m)", "alpha_hat_z",
              "beta_hat diagonal", "estimate drift"]  # fmt: skip
    rows = []
    for label, (records, summary) in runs.items():
        for k, mass in enumerate(records["mass"]):
            beta = np.diag(summary["beta_hat"][k, 0])
            rows.append([
                label, f"{mass:.4g}", f"{summary['rms'][k]:.4g}", f"{summary['max'][k]:.4g}",
                f"{summary['lowest'][k]:.3g}", f"{summary['alpha_hat'][k, 0, 2]:.4g}",
                " ".join(f"{b:.3g}" for b in beta), f"{summary['drift'][k]:.2g}",
            ])  # fmt: skip
    with open(folder / "mass.csv", "w", newline="") as f:
        csv.writer(f).writerows([header, *rows])
    lines = ["# Chapter 4's adaptive law on Crazyflies with an unknown mass", ""]
    lines += markdown_lines(header, rows)
    lines += [
        "",
        "Errors after 20 s; estimates of agent 1 at 40 s; drift: the largest change of "
        "theta_hat over the last 10 s over its largest entry.",
    ]
    (folder / "crazyflie-mass.md").write_text("\n".join(lines) + "\n")


def plot_mass_study(runs: dict, late: float):
    """Left: the largest tracking error over time, a line per law (colour) and mass (style).
    Right: agent 1's alpha_hat_z over time for the adaptive law, one line per mass."""
    plt = load_pyplot()
    fig, (left, right) = plt.subplots(1, 2, figsize=(11, 5.6))
    for color, (label, (records, _)) in zip(COLORS, runs.items(), strict=False):
        worst = np.abs(records["tracking_error"]).max(axis=2)
        for k, mass in enumerate(records["mass"]):
            left.plot(records["time"], worst[k], STYLES[k % 3], color=color, lw=1,
                      label=f"{label}, {mass * 1000:.1f} g")  # fmt: skip
    left.axvline(late, color="k", lw=0.5)
    left.set_yscale("log")
    left.set_ylim(1e-3, 10)
    left.set_xlabel("time (s)")
    left.set_ylabel("largest tracking error (m)")
    handles, labels = left.get_legend_handles_labels()
    records, _ = runs["adaptive"]
    for k, mass in enumerate(records["mass"]):
        right.plot(records["time"], records["theta_hat"][k, :, 0, 2, 0], STYLES[k % 3],
                   color=COLORS[0], label=f"{mass * 1000:.1f} g")  # fmt: skip
    right.set_xlabel("time (s)")
    right.set_ylabel("agent 1's alpha_hat_z (m/s^2)")
    right.set_title("the thrust surplus the firmware's model leaves, as estimated", fontsize=9)
    right.legend(fontsize=8)
    fig.tight_layout(rect=(0, 0.22, 1, 1))
    fig.legend(handles, labels, loc="lower center", ncol=3, fontsize=7, frameon=False)
    return fig
