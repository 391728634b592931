"""The agents' paths with the constraint graph at a few instants (thesis Fig. 3.6), 2D or 3D.

Up to :data:`~formationkit.plotting.scale.MAX_LABELLED` agents: one coloured line and legend
entry per agent and an arrow per constraint edge (the thesis's look). More agents: the
paths are one line collection coloured by agent number with a colorbar labelled "agent",
and each snapshot of the graph one collection of segments, so 1000 agents draw in about a
second. A 3D formation is drawn on 3D axes.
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
    load_pyplot,
    marker_size,
)


def edge_pairs(ds) -> list[tuple[int, int]]:
    """The constraint edges ``(i, j)`` of a result (agent numbers), from labels ``"i-j"``."""
    if "edge" not in ds.coords:
        return []
    return [tuple(int(a) for a in str(label).split("-")) for label in ds["edge"].values]


def plot_paths(ds, snapshots: int = 4, title: str | None = None):
    """Agents' paths, with the constraint graph drawn at a few instants (3D axes for 3D).

    Each of the ``snapshots`` instants draws every constraint edge (i, j), as an arrow
    from follower i to its leader j up to a dozen agents, so the shape can be seen moving
    along the paths (Fig. 3.6); past a dozen agents the paths are coloured by agent number
    (colorbar "agent") and the edges drawn as plain segments.
    """
    plt = load_pyplot()
    pos = np.asarray(ds["position"].values, dtype=float)  # (T, N, dim)
    agents = [int(a) for a in ds["agent"].values]
    n, three = len(agents), pos.shape[-1] == 3
    labelled = n <= MAX_LABELLED
    fig = plt.figure(figsize=(9, 5.6) if three else (9, 4.8))
    ax = fig.add_subplot(projection="3d") if three else fig.add_subplot()
    xyz = slice(0, 3 if three else 2)
    ms = 5 if labelled else marker_size(n, 5, 1.5)
    if labelled:
        colors = plt.get_cmap("tab10")
        for k, agent in enumerate(agents):
            c = colors(k % 10)
            ls = "--" if k >= 10 else "-"  # tab10 has 10 colours: the 11th and 12th dashed
            ax.plot(*pos[:, k, xyz].T, color=c, ls=ls, lw=0.9, alpha=0.75, label=agent_label(agent))
            ax.plot(*pos[0, k, xyz][:, None], "o", color=c, ms=ms)
            ax.plot(*pos[-1, k, xyz][:, None], "s", color=c, ms=ms)
    else:
        lines = colour_lines(ax, pos[:, :, xyz].transpose(1, 0, 2), agents, lw=0.6, alpha=0.7)
        rgba = agent_colours(agents)
        for record, marker in ((0, "o"), (-1, "s")):
            _scatter(ax, pos[record, :, xyz], s=ms**2, c=rgba, marker=marker, lw=0, zorder=3)
        bar = {"shrink": 0.75, "pad": 0.1} if three else {}  # clear of the z axis label
        agent_colorbar(fig, lines, ax, label="agent", **bar)
    _draw_graph(ax, ds, pos, agents, snapshots, arrows=labelled, three=three)
    _axes_style(ax, pos, three)
    if labelled:
        add_legend(ax, loc="upper right" if three else "best", ncol=5)
    graph = f"{'black' if labelled else 'grey'}: constraint graph at {snapshots} instants"
    if title is None:
        where = "Agents' paths in 3D" if three else "Agents' paths"
        colour = "" if labelled else ", coloured by agent number"
        gap = "\n" if three and not labelled else " "  # 3D axes leave less width to a title
        title = f"{where}{colour}{gap}(circle: start, square: end; {graph})"
    longest = max(len(line) for line in title.splitlines())
    ax.set_title(title, **({"fontsize": 11} if longest > 90 else {}))
    fig.tight_layout()
    return fig


def _scatter(ax, points, **style):
    return ax.scatter(*points.T, **style, **({"depthshade": False} if points.shape[1] == 3 else {}))


def _draw_graph(ax, ds, pos, agents, snapshots: int, arrows: bool, three: bool) -> None:
    """The constraint edges and the agents (black dots) at ``snapshots`` instants."""
    index = {a: k for k, a in enumerate(agents)}
    pairs = np.asarray(
        [(index[i], index[j]) for i, j in edge_pairs(ds) if i in index and j in index], dtype=int
    ).reshape(-1, 2)
    dim = 3 if three else 2
    dot = 3 if arrows else marker_size(len(agents), 3, 0.8)
    for s in np.linspace(0, pos.shape[0] - 1, snapshots).astype(int):
        a, b = pos[s, pairs[:, 0], :dim], pos[s, pairs[:, 1], :dim]
        if arrows and not three:
            for p, q in zip(a, b, strict=True):
                ax.annotate(
                    "",
                    xy=q,
                    xytext=p,
                    arrowprops=dict(arrowstyle="-|>", color="black", lw=1.1, shrinkA=3, shrinkB=3),
                )
        elif arrows and len(pairs):
            ax.quiver(*a.T, *(b - a).T, color="black", lw=1.1, arrow_length_ratio=0.12)
        elif len(pairs):
            _segments(ax, np.stack([a, b], axis=1), three)
        ax.plot(*pos[s, :, :dim].T, "o", color="black", ms=dot)


def _segments(ax, segments, three: bool) -> None:
    """Edges as plain segments, fainter the more there are (the paths stay visible)."""
    alpha = float(np.clip(0.5 * np.sqrt(50 / max(len(segments), 1)), 0.1, 0.5))
    style = dict(colors="black", linewidths=0.4, alpha=alpha)
    if three:
        from mpl_toolkits.mplot3d.art3d import Line3DCollection

        ax.add_collection3d(Line3DCollection(segments, **style))
    else:
        from matplotlib.collections import LineCollection

        ax.add_collection(LineCollection(segments, **style))


def _axes_style(ax, pos, three: bool) -> None:
    ax.set_xlabel("x")
    ax.set_ylabel("y")
    if not three:
        ax.set_aspect("equal", adjustable="datalim")
        ax.grid(True, alpha=0.3)
        ax.autoscale_view()
        return
    ax.set_zlabel("z")
    points = pos.reshape(-1, 3)
    points = points[np.isfinite(points).all(axis=1)]
    if not len(points):
        return
    lo, hi = points.min(axis=0), points.max(axis=0)
    span = hi - lo
    pad = np.where(span > 0, 0.05 * span, 0.5)
    ax.set(xlim=(lo[0] - pad[0], hi[0] + pad[0]), ylim=(lo[1] - pad[1], hi[1] + pad[1]))
    ax.set_zlim(lo[2] - pad[2], hi[2] + pad[2])
    box = span + 2 * pad
    ax.set_box_aspect(np.maximum(box, 0.3 * box.max()), zoom=1.15)
