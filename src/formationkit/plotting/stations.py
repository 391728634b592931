"""Figures of station-keeping results (thesis Figs 5.4-5.15) and of the cost comparison.

``plot_station_path``: the vehicles' paths with the stations and targets (2D, or
3D axes for a 3D result), as the thesis's odd-numbered figures (coloured by agent number
past ten vehicles); ``plot_station_errors``:
``||p_A - p_A*||``, ``||p_A - p_hat_A||``, ``||e_i - e_hat_i||`` and
``||p_N - p_hat_N||`` over time (log axes), as its even-numbered ones (bands past a dozen
curves);
``plot_end_maps``: where the gradient laws (5.6) and (5.9) end from a grid of starts;
``plot_drift``: the error left by drifting stations against their speed.
"""

from __future__ import annotations

import numpy as np

from formationkit.plotting.scale import (
    MAX_LABELLED,
    add_legend,
    agent_colorbar,
    agent_colours,
    agent_label,
    colour_lines,
    draw_curves,
    load_pyplot,
    marker_size,
)


def plot_station_path(ds, title: str | None = None):
    """Paths of the vehicles (start circle, end square), stations (triangles), targets (stars).

    Past ten vehicles the paths are coloured by agent number (colorbar "agent").
    """
    plt = load_pyplot()
    pos = ds["position"].values
    stations = ds["station_position"].values
    targets = ds["target"].values
    three_d = pos.shape[-1] == 3
    agents = [int(a) for a in ds["agent"].values]
    fig = plt.figure(figsize=(7.5, 6))
    ax = fig.add_subplot(projection="3d") if three_d else fig.add_subplot()
    scatter = {"depthshade": False} if three_d else {}
    lines = None
    if len(agents) <= MAX_LABELLED - 2:  # a legend entry each, with the stations and target
        colors = plt.get_cmap("tab10")
        for k, agent in enumerate(agents):
            c = colors(k % 10)
            ax.plot(*pos[:, k].T, color=c, lw=0.9, label=f"vehicle {agent}")
            ax.plot(*pos[0, k][:, None], "o", color=c, ms=5)
            ax.plot(*pos[-1, k][:, None], "s", color=c, ms=5)
            ax.plot(*targets[-1, k][:, None], "*", color="black", ms=12)
    else:
        lines = colour_lines(ax, pos.transpose(1, 0, 2), agents, lw=0.6, alpha=0.7)
        ms, rgba = marker_size(len(agents), 5, 1.5), agent_colours(agents)
        for record, marker in ((0, "o"), (-1, "s")):
            ax.scatter(*pos[record].T, s=ms**2, c=rgba, marker=marker, lw=0, zorder=3, **scatter)
        star = marker_size(len(agents), 12, 3) ** 2
        ax.scatter(*targets[-1].T, s=star, c="black", marker="*", lw=0, zorder=4, **scatter)
        if three_d:
            _limits_3d(ax, pos, stations, targets)
    moved = np.abs(stations[-1] - stations[0]).max() > 0
    if moved:
        for i in range(stations.shape[1]):
            ax.plot(*stations[:, i].T, ":", color="tab:red", lw=0.8)
    ax.plot(
        *stations[-1].T,
        "^",
        color="tab:red",
        ms=9,
        label="stations" + (" (at the end)" if moved else ""),
    )
    if len(stations[-1]) <= MAX_LABELLED:
        for i, p in enumerate(stations[-1], start=1):
            ax.text(*p, f" {agent_label(i, 'S')}", color="tab:red")
    ax.plot([], [], "*", color="black", ms=10, label="target $p_A^*$")
    ax.set_xlabel("x")
    ax.set_ylabel("y")
    if three_d:
        ax.set_zlabel("z")
    else:
        ax.set_aspect("equal", adjustable="datalim")
        ax.grid(True, alpha=0.3)
    add_legend(ax, loc="best", ncol=1)
    ax.set_title(
        title or "Vehicle paths with the stations and the target (circle: start, square: end)"
    )
    if lines is not None:
        agent_colorbar(fig, lines, ax)
    fig.tight_layout()
    return fig


def _limits_3d(ax, *arrays) -> None:
    """3D limits around every finite point of ``arrays`` (collections do not autoscale)."""
    points = np.concatenate([np.asarray(a, dtype=float).reshape(-1, 3) for a in arrays])
    points = points[np.isfinite(points).all(axis=1)]
    if len(points):
        lo, hi = points.min(axis=0), points.max(axis=0)
        pad = np.where(hi > lo, 0.05 * (hi - lo), 0.5)
        ax.set(xlim=(lo[0] - pad[0], hi[0] + pad[0]), ylim=(lo[1] - pad[1], hi[1] + pad[1]))
        ax.set_zlim(lo[2] - pad[2], hi[2] + pad[2])


def plot_station_errors(ds, title: str | None = None):
    """Four panels over time, log axes: the target, generator and localisation errors.

    Past a dozen curves in a panel (vehicles, or vehicles times pairs) it shows bands.
    """
    plt = load_pyplot()
    t = ds["time"].values
    fig, axes = plt.subplots(4, 1, figsize=(9, 9), sharex=True)
    panels = [
        ("tracking_error", r"$\|p_A - p_A^*\|$"),
        ("generator_error", r"$\|p_A - \hat p_A\|$"),
        ("e_error", r"$\|e_i - \hat e_i\|$"),
        ("p_N_error", r"$\|p_N - \hat p_N\|$"),
    ]
    for ax, (name, label) in zip(axes, panels, strict=True):
        values = ds[name].values.reshape(t.size, -1)
        tags = [_label(ds, name, k) for k in range(values.shape[1])]
        noun = "(vehicle, i)" if ds[name].dims[1:] == ("agent", "pair") else "vehicles"
        draw_curves(ax, t, values, tags, noun=noun, log=True, floor=1e-12, ranges=False, lw=0.9)
        ax.set_ylabel(label)
        ax.grid(True, which="both", alpha=0.3)
        if values.shape[1] > 1:
            add_legend(ax, loc="upper right", fontsize=7, ncol=5)
    axes[0].axhline(0.05, color="gray", ls=":", lw=0.8)
    axes[-1].set_xlabel("t [s]")
    axes[0].set_title(title or "Target, trajectory-generator and localisation errors")
    fig.tight_layout()
    return fig


def _label(ds, name: str, k: int) -> str:
    dims = ds[name].dims[1:]
    if dims == ("agent", "pair"):
        n_pairs = ds.sizes["pair"]
        return f"vehicle {k // n_pairs + 1}, i = {k % n_pairs + 1}"
    return f"vehicle {k + 1}"


def plot_end_maps(maps, titles, target, stations, suptitle: str):
    """Where gradient laws end (:func:`formationkit.analysis.cost_maps.end_map`), one panel each.

    A start is green when its end is within 1e-3 of the target, else coloured by
    ``norm(end - p_A*)``; the ends away from the target (false minima) are crosses.
    """
    plt = load_pyplot()
    fig, axes = plt.subplots(1, len(maps), figsize=(5.2 * len(maps), 5.0), squeeze=False)
    for ax, m, title in zip(axes[0], maps, titles, strict=True):
        reached = m.reached()
        ax.scatter(*m.starts[reached].T, s=5, color="tab:green", label="ends at $p_A^*$")
        if np.any(~reached):
            sc = ax.scatter(
                *m.starts[~reached].T,
                s=5,
                c=m.miss[~reached],
                cmap="magma_r",
                vmin=0.0,
                vmax=float(m.miss.max()),
                label="ends elsewhere",
            )
            fig.colorbar(sc, ax=ax, label=r"$\|p_{end} - p_A^*\|$", shrink=0.8)
            ax.scatter(*m.ends[~reached].T, s=40, marker="x", color="black", label="false minimum")
        ax.plot(*np.asarray(stations).T, "^", color="tab:red", ms=9, label="stations")
        ax.plot(*np.asarray(target), "*", color="black", ms=14, label="target")
        ax.set_aspect("equal", adjustable="box")
        ax.set_title(title, fontsize=9)
        ax.legend(loc="lower left", fontsize=7)
    fig.suptitle(f"Where the gradient laws end from each start: {suptitle}")
    fig.tight_layout()
    return fig


def plot_drift(speed, rms, final):
    """The error left by drifting stations (Remark 5.1.1) against the drift speed."""
    plt = load_pyplot()
    order = np.argsort(speed)
    fig, ax = plt.subplots(figsize=(6.4, 4.2))
    ax.plot(np.asarray(speed)[order], np.asarray(rms)[order], "o-", label="rms over 100-200 s")
    ax.plot(np.asarray(speed)[order], np.asarray(final)[order], "s--", label="at t = 200 s")
    ax.set_xlabel("station drift speed [m/s]")
    ax.set_ylabel(r"$\|p_A - p_A^*(t)\|$ [m]")
    ax.grid(True, alpha=0.3)
    ax.legend()
    ax.set_title("Case 1 with drifting stations")
    fig.tight_layout()
    return fig


STATION_FIGURES = {"station_path": plot_station_path, "station_errors": plot_station_errors}
