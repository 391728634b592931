"""What keeps a figure readable from 1 to 1000 agents: labelled lines, a colour scale or bands.

Up to :data:`MAX_LABELLED` curves are drawn as lines with a legend entry each (the thesis's
figures); curves that coincide on the figure are drawn once, under one entry ending in
"(equal)" (:func:`coincident_groups`). Past that, a legend would cover the plot: error-like
curves become percentile bands over the agents or edges (median, 10-90 %, min-max:
:func:`draw_bands`), and curves whose identity matters (paths, components, speeds) a colour
scale by agent number with a colorbar labelled "agent" (:func:`colour_lines`,
:func:`agent_colorbar`). Agent labels are mathtext with the whole number subscripted,
``$A_{10}$`` (:func:`agent_label`).
"""

from __future__ import annotations

import warnings

import numpy as np

MAX_LABELLED = 12
"""Most curves drawn as lines with one legend entry each; more are banded or colour-scaled."""
EQUAL_TOLERANCE = 1e-3
"""Curves closer than this fraction of the plotted span everywhere (in log10 units on a log
axis) are drawn once, as one legend entry: 0.1 % of an axes' height is below a pixel."""
AGENT_CMAP = "viridis"
"""Colormap of the colour scale by agent number."""
PERCENTILES = (0, 10, 50, 90, 100)
BAND_ALPHA = (0.15, 0.35)  # alpha of the min-max band and of the 10-90 % band
LOG_FLOOR = 1e-16


def load_pyplot():
    """``matplotlib.pyplot`` on the Agg backend, imported only when a figure is drawn."""
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    return plt


def agent_label(agent, symbol: str = "A") -> str:
    """Mathtext label of agent ``agent``: ``$A_{10}$`` (braces, so every digit is subscripted)."""
    return f"${symbol}_{{{int(agent)}}}$"


def positive(x, floor: float = LOG_FLOOR) -> np.ndarray:
    """``x`` floored for a log axis (exact zeros would vanish from the plot)."""
    return np.maximum(np.asarray(x, dtype=float), floor)


def log_bottom(values) -> float | None:
    """Bottom of a log axis near the 1st percentile of ``values`` > 0 (``None`` if none).

    A run that starts on its reference has error 0 (floored to 1e-16) at t = 0
    only; letting that single point set the axis would squash the rest.
    """
    v = np.asarray(values, dtype=float).ravel()
    v = v[np.isfinite(v) & (v > 1e-15)]
    if not v.size:
        return None
    return float(10.0 ** np.floor(np.log10(np.percentile(v, 1.0))))


def log_floor(ax, values) -> None:
    """Start the log y axis of ``ax`` at :func:`log_bottom` of ``values``."""
    bottom = log_bottom(values)
    if bottom is not None:
        ax.set_ylim(bottom=bottom)


def coincident_groups(values, log: bool = False, tol: float = EQUAL_TOLERANCE) -> list[list[int]]:
    """Columns of ``values`` ``(T, K)`` grouped where they coincide on the figure.

    Two columns coincide when they differ by at most ``tol`` times the plotted span at
    every instant (log axes: in log10, below :func:`log_bottom`, where nothing is seen,
    values count as equal); NaN only matches NaN. Groups are in column order, each
    sorted; a column that matches no other is a group of one.
    """
    v = np.asarray(values, dtype=float)
    if log:
        bottom = log_bottom(v)
        v = np.log10(np.maximum(positive(v), bottom if bottom is not None else LOG_FLOOR))
    finite = v[np.isfinite(v)]
    span = float(finite.max() - finite.min()) if finite.size else 0.0
    groups: list[list[int]] = []
    left = list(range(v.shape[1]))
    while left:
        k = left.pop(0)
        same = [
            j
            for j in left
            if np.array_equal(np.isnan(v[:, k]), np.isnan(v[:, j]))
            and np.nanmax(np.abs(v[:, k] - v[:, j]), initial=0.0) <= tol * span
        ]
        left = [j for j in left if j not in same]
        groups.append([k, *same])
    return groups


def group_label(labels: list[str], group: list[int], ranges: bool = True) -> str:
    """One legend entry for the curves ``group``: ``"$A_{1}$-$A_{3}$ (equal)"``.

    A run of three or more consecutive columns is written as a range when ``ranges``
    (agent numbers); otherwise the labels are listed.
    """
    if len(group) == 1:
        return labels[group[0]]
    names = [labels[k] for k in group]
    consecutive = group == list(range(group[0], group[-1] + 1))
    joined = f"{names[0]}-{names[-1]}" if ranges and consecutive and len(group) > 2 else None
    return f"{joined or ', '.join(names)} (equal)"


def draw_curves(
    ax,
    t,
    values,
    labels: list[str],
    *,
    noun: str = "agents",
    log: bool = False,
    floor: float = LOG_FLOOR,
    colors: list | None = None,
    max_lines: int = MAX_LABELLED,
    ranges: bool = True,
    **style,
) -> bool:
    """Draw the columns of ``values`` ``(T, K)`` over ``t``: lines, or bands past ``max_lines``.

    Up to ``max_lines`` columns: one line each, colour ``colors[k]`` (default ``"C{k}"``,
    the 11th and 12th dashed), labelled ``labels[k]``; columns that coincide
    (:func:`coincident_groups`) as one line with one label (:func:`group_label`). More:
    :func:`draw_bands` over the columns, which are ``noun``. ``log`` draws on a log y axis,
    values floored at ``floor``. Returns True when lines were drawn.
    """
    values = np.asarray(values, dtype=float).reshape(len(t), -1)
    if log:
        ax.set_yscale("log")
        values = positive(values, floor)
    if values.shape[1] > max_lines:
        draw_bands(ax, t, values, noun=noun, color=(colors or ["C0"])[0])
        return False
    colors = colors or [f"C{k % 10}" for k in range(values.shape[1])]
    for group in coincident_groups(values, log=log):
        k = group[0]
        label = group_label(labels, group, ranges) if labels else None
        dashed = {"ls": "--"} if k >= 10 and "ls" not in style else {}  # 10 colours: 11, 12
        ax.plot(t, values[:, k], color=colors[k], label=label, **style, **dashed)
    return True


def band_quantiles(values) -> np.ndarray:
    """``(5, T)`` min, 10th, 50th, 90th percentile and max over the columns of ``values``."""
    values = np.asarray(values, dtype=float)
    if np.isfinite(values).all():
        return np.percentile(values, PERCENTILES, axis=1)
    with warnings.catch_warnings():  # an instant where every column is NaN stays NaN
        warnings.simplefilter("ignore", RuntimeWarning)
        return np.nanpercentile(values, PERCENTILES, axis=1)


def draw_bands(
    ax, t, values, *, noun: str = "agents", color="C0", prefix: str = "", label_bands=True
) -> None:
    """Median line, 10-90 % and min-max bands over the ``K`` columns of ``values`` ``(T, K)``.

    The legend entries read ``"{prefix}median of K {noun}"``, ``"10-90 %"``, ``"min-max"``;
    without ``label_bands`` only the median's (several series in one axes: one
    :func:`band_key` for them all).
    """
    q = band_quantiles(values)
    n = np.asarray(values).shape[1]
    ax.plot(t, q[2], color=color, lw=1.2, zorder=3, label=f"{prefix}median of {n} {noun}")
    inner, outer = ("10-90 %", "min-max") if label_bands else (None, None)
    ax.fill_between(t, q[1], q[3], color=color, alpha=BAND_ALPHA[1], lw=0, label=inner)
    ax.fill_between(t, q[0], q[4], color=color, alpha=BAND_ALPHA[0], lw=0, label=outer)


def band_key(ax) -> None:
    """Legend entries (grey) for the 10-90 % and min-max bands of every series of ``ax``."""
    for alpha, label in zip(BAND_ALPHA[::-1], ("10-90 %", "min-max"), strict=True):
        ax.fill_between([], [], color="0.45", alpha=alpha, lw=0, label=label)


def add_legend(ax, loc: str = "upper right", ncol: int = 5, fontsize: float = 8, **kw):
    """The legend of ``ax``'s labelled artists, in at most ``ncol`` columns; ``None`` (no
    legend) if there are none or more than :data:`MAX_LABELLED`, which would cover the plot."""
    handles, labels = ax.get_legend_handles_labels()
    if not handles or len(handles) > MAX_LABELLED:
        return None
    return ax.legend(handles, labels, loc=loc, fontsize=fontsize, ncol=min(ncol, len(labels)), **kw)


def agent_norm(agents):
    """Normalisation of agent numbers onto the colormap (the first agent to the last)."""
    from matplotlib.colors import Normalize

    a = np.asarray(agents, dtype=float)
    return Normalize(vmin=float(a.min()), vmax=float(max(a.max(), a.min() + 1)))


def agent_colours(agents) -> np.ndarray:
    """``(N, 4)`` RGBA colour of each agent on the colour scale by agent number."""
    import matplotlib

    return matplotlib.colormaps[AGENT_CMAP](agent_norm(agents)(np.asarray(agents, dtype=float)))


def colour_lines(ax, segments, agents, lw: float = 0.8, alpha: float = 0.8):
    """One line per agent, ``segments`` ``(N, T, 2 or 3)``, coloured by agent number.

    A single (3D) line collection, so 1000 lines draw about as fast as one; returns it
    (the mappable of :func:`agent_colorbar`).
    """
    segments = np.asarray(segments, dtype=float)
    if segments.shape[-1] == 3:
        from mpl_toolkits.mplot3d.art3d import Line3DCollection

        lines = Line3DCollection(segments, cmap=AGENT_CMAP, norm=agent_norm(agents))
        lines.set(linewidths=lw, alpha=alpha, array=np.asarray(agents, dtype=float))
        ax.add_collection3d(lines)
        return lines
    from matplotlib.collections import LineCollection

    lines = LineCollection(segments, cmap=AGENT_CMAP, norm=agent_norm(agents))
    lines.set(linewidths=lw, alpha=alpha, array=np.asarray(agents, dtype=float))
    ax.add_collection(lines)
    ax.autoscale_view()
    return lines


def time_lines(ax, t, values, agents, **style):
    """:func:`colour_lines` of the columns of ``values`` ``(T, N)`` against ``t``."""
    values = np.asarray(values, dtype=float)
    segments = np.stack([np.broadcast_to(np.asarray(t, float), values.T.shape), values.T], -1)
    return colour_lines(ax, segments, agents, **style)


def agent_colorbar(fig, mappable, ax, label: str = "agent", **kw):
    """A colorbar beside ``ax`` (an axes or a list of them) labelled ``label``, integer ticks;
    ``kw`` overrides ``fig.colorbar``'s placement (``fraction``, ``pad``, ``shrink``)."""
    from matplotlib.ticker import MaxNLocator

    place = {"fraction": 0.04, "pad": 0.02, "aspect": 30} | kw
    bar = fig.colorbar(mappable, ax=ax, label=label, **place)
    bar.locator = MaxNLocator(integer=True)
    bar.update_ticks()
    return bar


def marker_size(n: int, size: float, smallest: float = 1.0) -> float:
    """A marker size (points) that shrinks as ``1 / sqrt(n)`` past :data:`MAX_LABELLED`."""
    return float(np.clip(size * np.sqrt(MAX_LABELLED / max(n, 1)), smallest, size))
