"""Figures and tables of the deployment experiments
(:mod:`formationkit.analysis.experiments_deploy`): the margins table, the formation error against
message loss, station keeping and capture against range faults, an agent's failure; and the
curves they draw, read from the sweeps' stores."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from formationkit.plotting.scale import agent_label, load_pyplot

LABELS = {
    "fig3.6": "regulation (3.24), fig3.6",
    "virtual-leader": "virtual leader (3.2)",
    "cfsfc": "CFSFC (3.5)",
    "hierarchical": "hierarchical (3.6)-(3.7)",
    "sliding-mode": "sliding mode (3.8)-(3.11)",
    "speed-profile": "speed profile (3.35)-(3.39)",
}
"""The laws' labels, by the short names of their sweeps."""


def by_value(ds, keys: list[str], metric: str) -> dict[tuple, np.ndarray]:
    """A sweep store's points (their values of ``keys``) -> ``metric`` of their runs, one per
    seed (NaN for a run that blew up)."""
    values = np.stack([np.asarray(ds[k].values, dtype=float) for k in keys], axis=1)
    out: dict[tuple, list] = {}
    for point, m in zip(map(tuple, values.round(10)), ds[metric].values, strict=True):
        out.setdefault(point, []).append(float(m))
    return {k: np.asarray(v) for k, v in out.items()}


def loss_curves(independent, bursts, stationary: float) -> dict:
    """``{"loss": (p, runs), "burst": (mean length, runs), "grid": [runs, ...]}`` of a law's
    sweeps of ``deployment.loss`` and of Gilbert-Elliott ``enter`` x ``leave``. Loss 0 is the
    burst sweep's ``enter = 0`` points (no stream turns bad); the burst curve is its points of
    stationary loss enter / (enter + leave) = ``stationary``, mean length 1 / leave messages;
    ``grid`` holds every point's runs of the burst sweep."""
    ind = by_value(independent, ["deployment.loss"], "rms_shape_error")
    grid = by_value(bursts, ["deployment.burst.enter", "deployment.burst.leave"], "rms_shape_error")
    ind[(0.0,)] = np.concatenate([r for k, r in grid.items() if k[0] == 0])
    line = sorted((k for k in grid if abs(k[0] / sum(k) - stationary) < 1e-6), key=lambda k: -k[1])
    return {"loss": ([k[0] for k in sorted(ind)], [ind[k] for k in sorted(ind)]),
            "burst": ([1 / k[1] for k in line], [grid[k] for k in line]),
            "grid": list(grid.values())}  # fmt: skip


def fault_curves(dropouts, outliers, metric: str) -> dict:
    """``{"loss": (p, runs), "outliers": {size: (fractions, runs)}}`` of one law's sweeps of
    ``deployment.loss`` and of ``deployment.outliers.fraction`` x ``.size``; loss 0 is the
    outlier sweep's ``fraction = 0`` points (no fault)."""
    ind = by_value(dropouts, ["deployment.loss"], metric)
    grid = by_value(outliers, ["deployment.outliers.size", "deployment.outliers.fraction"], metric)
    ind[(0.0,)] = np.concatenate([r for k, r in grid.items() if k[1] == 0])
    by_size = {}
    for size, fraction in sorted(grid):
        xs, runs = by_size.setdefault(size, ([], []))
        xs.append(fraction)
        runs.append(grid[(size, fraction)])
    return {"loss": ([k[0] for k in sorted(ind)], [ind[k] for k in sorted(ind)]),
            "outliers": by_size}  # fmt: skip


def edge_groups(edges: list, agent: int) -> tuple[list[int], list[int], list[int]]:
    """The followers of ``agent`` (agents whose constraint edges lead to it), the indices of the
    edges among it and the agents behind it (its followers and theirs), and of their edges to
    the agents ahead."""
    behind = {agent}
    for i, j in sorted(edges):  # an acyclic MPF: i follows j < i
        behind |= {i} if j in behind else set()
    followers = sorted({i for i, j in edges if j == agent})
    inner = [k for k, (i, j) in enumerate(edges) if i in behind and j in behind]
    ahead = [k for k, (i, j) in enumerate(edges) if i in behind and j not in behind]
    return followers, inner, ahead


def margin_rows(rows: list[dict]) -> tuple[list[str], list[list[str]]]:
    """The margins table: one line per law, the delay and the sampling margin side by side
    (measured bracket, exact linear margin or "-"), the resolution, the test and the cost."""
    header = ["law", "delay: stable-unstable [s]", "exact [s]", "period: stable-unstable [s]",
              "exact [s]", "resolution [ms]", "test", "runs", "seconds"]  # fmt: skip
    table = []
    for law in dict.fromkeys(r["law"] for r in rows):
        by = {r["field"]: r for r in rows if r["law"] == law}
        cells = [law]
        for r in (by["delay"], by["period"]):
            cells += [f"{r['stable']:.3f}-{r['unstable']:.3f}",
                      "-" if r["exact"] is None else f"{r['exact']:.4f}"]  # fmt: skip
        resolution = sorted({r["resolution"] * 1e3 for r in by.values()})
        cells += [" / ".join(f"{x:g}" for x in resolution), by["delay"]["judge"],
                  str(sum(r["runs"] for r in by.values())),
                  f"{sum(r['seconds'] for r in by.values()):.1f}"]  # fmt: skip
        table.append(cells)
    return header, table


def write_margin_table(folder: Path, rows: list[dict], tests: dict) -> None:
    """``margins.csv``, ``margins.md`` and ``delay-and-sampling-margins.png`` in ``folder``."""
    from formationkit.atomic import write_text
    from formationkit.plotting.figures import save_figure

    header, table = margin_rows(rows)
    write_text(folder / "margins.csv", "\n".join(",".join(r) for r in [header, *table]) + "\n")
    lines = "".join(f"| {' | '.join(r)} |\n" for r in [header, ["---"] * len(header), *table])
    legend = "".join(f"\n- {key}: stable if {text}" for key, text in tests.items())
    write_text(folder / "margins.md", lines + legend + "\n")
    save_figure(plot_margin_table(header, table, tests), folder / "delay-and-sampling-margins.png")


def plot_margin_table(header: list[str], table: list[list[str]], tests: dict):
    """Delay margin and largest sampling period of each law, measured on [deployment] runs
    beside the exact margins of the linear loop, as a table."""
    plt = load_pyplot()
    fig, ax = plt.subplots(figsize=(12.5, 0.36 * (len(table) + 3)))
    ax.axis("off")
    cells = ax.table(cellText=table, colLabels=header, loc="center", cellLoc="center")
    cells.auto_set_font_size(False)
    cells.set_fontsize(8.5)
    cells.auto_set_column_width(list(range(len(header))))
    cells.scale(1.0, 1.5)
    for (row, _), cell in cells.get_celld().items():
        if row == 0:
            cell.set_facecolor("0.9")
            cell.set_text_props(weight="bold")
    ax.set_title("Delay margin and largest sampling period, measured on [deployment] runs")
    key = "stable if " + "; ".join(f"{k}: {v}" for k, v in tests.items())
    fig.text(0.5, 0.02, key, ha="center", fontsize=7.5)
    fig.subplots_adjust(left=0.01, right=0.99, top=0.86, bottom=0.12)
    return fig


def _spread(ax, x, runs: list, label: str, color, marker="o", floor=1e-9):
    """The mean over seeds (line) and the min-max range (band) of ``runs`` at each ``x``, each
    value at least ``floor``; runs that blew up (NaN) are left out and counted in the label."""
    finite = [r[np.isfinite(r)] for r in runs]
    stats = np.array([[f.mean(), f.min(), f.max()] if f.size else [np.nan] * 3 for f in finite])
    stats = np.maximum(stats, floor)
    blew = sum(int(np.sum(~np.isfinite(r))) for r in runs)
    label += f" ({blew} runs blew up)" if blew else ""
    ax.plot(x, stats[:, 0], marker=marker, ms=4, lw=1.1, color=color, label=label)
    ax.fill_between(x, stats[:, 1], stats[:, 2], color=color, alpha=0.15, lw=0)
    for xi, f in zip(x, finite, strict=True):  # every run, as a dot
        ax.plot(np.full(f.size, xi), np.maximum(f, floor), ".", ms=2.5, color=color, alpha=0.5)


def _plain_log(ax, axis: str = "y") -> None:
    """Log-axis ticks as plain numbers (0.02, not 2 x 10^-2), the minor 2 and 5 labelled too on
    an axis of less than 1.5 decades; call it once the data are drawn."""
    from matplotlib.ticker import FuncFormatter, NullFormatter

    which, (lo, hi) = (ax.yaxis, ax.get_ylim()) if axis == "y" else (ax.xaxis, ax.get_xlim())

    def minor(v, _):
        return f"{v:g}" if round(v / 10 ** np.floor(np.log10(v))) in (2, 5) else ""

    which.set_major_formatter(FuncFormatter(lambda v, _: f"{v:g}"))
    which.set_minor_formatter(FuncFormatter(minor) if hi / lo < 30 else NullFormatter())


def plot_loss(curves: dict, stationary: float, period: float):
    """The rms distance error after the transient against the independent loss probability
    and against the mean burst length of Gilbert-Elliott loss at a fixed stationary loss, per
    law (mean over the seeds, min-max band)."""
    plt = load_pyplot()
    fig, (left, right) = plt.subplots(1, 2, figsize=(12, 5.0))
    lengths = []
    for k, (law, c) in enumerate(curves.items()):
        _spread(left, c["loss"][0], c["loss"][1], LABELS.get(law, law), f"C{k}")
        lengths = np.asarray(c["burst"][0]) * period * 1e3
        _spread(right, lengths, c["burst"][1], LABELS.get(law, law), f"C{k}", "s")
    left.set_xlabel("probability a message is lost (independent)")
    right.set_xlabel(f"mean burst length [ms] (a message every {period * 1e3:g} ms)")
    right.set_xscale("log")
    right.set_xticks(lengths, [f"{x:.3g}" for x in lengths])
    right.minorticks_off()
    for ax in (left, right):
        ax.set_yscale("log")
        ax.set_ylabel("rms |d_ij - d_ij*| after the transient [m]")
        ax.grid(alpha=0.3, which="both")
    left.set_title("Independent message loss")
    right.set_title(f"Bursts (Gilbert-Elliott) at a stationary loss of {stationary:g}")
    handles, labels = left.get_legend_handles_labels()
    fig.legend(handles, labels, loc="lower center", ncol=len(labels), fontsize=8.5)
    fig.tight_layout(rect=(0, 0.07, 1, 1))
    return fig


def plot_faults(station: dict, capture: dict, duration: float):
    """Station keeping (fig5.4: its rms error late in the run) and target capture (fig6.4: the
    capture time, none in the run drawn at its end) against range dropouts and outliers (mean
    over the seeds, min-max band)."""
    plt = load_pyplot()
    fig, axes = plt.subplots(2, 2, figsize=(11.5, 7.5))
    for row, data in enumerate((station, capture)):
        loss_ax, out_ax = axes[row]
        log = row == 0

        def shown(runs, log=log):  # no capture: at the run's end
            return runs if log else [np.where(np.isfinite(r), r, duration) for r in runs]

        _spread(loss_ax, data["loss"][0], shown(data["loss"][1]), "dropouts", "C0")
        for k, (size, (fractions, runs)) in enumerate(sorted(data["outliers"].items())):
            x = np.maximum(np.asarray(fractions, dtype=float), 1e-4)
            _spread(out_ax, x, shown(runs), f"outliers of {size:g} m", f"C{k + 1}", "s")
        out_ax.set_xscale("log")
        _plain_log(out_ax, "x")
        out_ax.set_xlabel("fraction of the ranges that are outliers (none drawn at 1e-4)")
        loss_ax.set_xlabel("probability a range is lost (independent)")
        for ax in (loss_ax, out_ax):
            ax.set_ylabel("rms norm(p_A - p_A*) late in the run [m]" if log else "capture time [s]")
            ax.grid(alpha=0.3, which="both")
            if log:
                ax.set_yscale("log")
                _plain_log(ax)
            else:
                ax.axhline(duration, color="gray", ls=":", lw=1.0, label="no capture in the run")
            ax.legend(fontsize=8, loc="upper left")
    axes[0, 0].set_title("fig5.4 station keeping: range dropouts")
    axes[0, 1].set_title("fig5.4 station keeping: range outliers")
    axes[1, 0].set_title("fig6.4 target capture: range dropouts")
    axes[1, 1].set_title("fig6.4 target capture: range outliers")
    fig.tight_layout()
    return fig


def plot_failure(runs: dict, edges: list, agent: int, at: float):
    """An agent failing at a time in each mode: the distance errors of every edge (left; the
    edges among it and the agents behind it solid, the run without failure in grey) and the
    paths (right; thin before the failure, dots at it)."""
    plt = load_pyplot()
    modes = [m for m in runs if m != "none"]
    _, inner, _ = edge_groups(edges, agent)
    palette = plt.get_cmap("Dark2").colors
    fig, axes = plt.subplots(len(modes), 2, figsize=(12, 3.2 * len(modes)), squeeze=False,
                             gridspec_kw={"width_ratios": [1.6, 1]})  # fmt: skip
    base = runs["none"]
    for ax_e, ax_p, mode in zip(axes[:, 0], axes[:, 1], modes, strict=True):
        t, e, p = runs[mode]["time"], np.abs(runs[mode]["distance_error"]), runs[mode]["position"]
        ax_e.plot(base["time"], np.abs(base["distance_error"]), color="0.8", lw=0.7)
        ax_e.plot([], [], color="0.8", label="no failure")
        for k, (i, j) in enumerate(edges):
            ax_e.plot(t, np.maximum(e[:, k], 1e-6), "-" if k in inner else "--", lw=1.0,
                      color=palette[k % len(palette)], label=f"({i},{j})")  # fmt: skip
        ax_e.axvline(at, color="k", ls=":", lw=0.8)
        ax_e.set(yscale="log", ylim=(1e-4, None), ylabel="|d_ij - d_ij*| [m]")
        ax_e.set_title(f"agent {agent} fails at t = {at:g} s: {mode}", fontsize=10)
        ax_e.grid(alpha=0.3)
        k0 = int(np.searchsorted(t, at))
        for a in range(p.shape[1]):
            ax_p.plot(p[: k0 + 1, a, 0], p[: k0 + 1, a, 1], lw=0.5, alpha=0.5, color=f"C{a}")
            ax_p.plot(p[k0:, a, 0], p[k0:, a, 1], lw=1.2, color=f"C{a}", label=agent_label(a + 1))
            ax_p.plot(*p[k0, a], "o", ms=4, color=f"C{a}")
        ax_p.set_aspect("equal", adjustable="datalim")
        ax_p.set_ylabel("y [m]")
        ax_p.grid(alpha=0.3)
    axes[0, 0].legend(fontsize=7, ncol=4, loc="upper left")
    axes[0, 1].legend(fontsize=7, ncol=5, loc="upper left")
    axes[-1, 0].set_xlabel("t [s]")
    axes[-1, 1].set_xlabel("x [m]")
    fig.tight_layout()
    return fig
