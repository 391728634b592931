"""Figures of range-only target capture (thesis chapter 6): the phase portrait of Fig. 6.3."""

from __future__ import annotations

import numpy as np

from formationkit.plotting.scale import (
    add_legend,
    band_key,
    draw_bands,
    draw_curves,
    load_pyplot,
)


def plot_phase_portrait(gamma, eps_theta, v_over_d=(0.05, 0.2, 1.0)):
    """``theta_T'`` of (6.12) against ``theta_T`` on ``[0, 2 pi)`` (Fig. 6.3), one curve per
    ``v / d_AT``, with the equilibria of :func:`formationkit.control.range_capture.equilibria`
    marked (filled: stable) and arrows of the flow on the axis."""
    from formationkit.control.range_capture import angle_rate, equilibria

    plt = load_pyplot()
    theta = np.linspace(0.0, 2 * np.pi, 2001)
    fig, ax = plt.subplots(figsize=(7.5, 4.2))
    for ratio in v_over_d:
        rate = np.asarray(angle_rate(theta, ratio, gamma, eps_theta))
        ax.plot(theta, rate, lw=1.1, label=f"v / d_AT = {ratio:g}")
    eq = equilibria(gamma, eps_theta, v_over_d[0])
    ax.plot(eq["stable"], [0.0] * len(eq["stable"]), "o", color="black", ms=7, label="stable")
    ax.plot(
        eq["unstable"],
        [0.0] * len(eq["unstable"]),
        "o",
        mfc="white",
        color="black",
        ms=7,
        label="unstable",
    )
    ax.axhline(0.0, color="gray", lw=0.6)
    for x in np.linspace(0.3, 2 * np.pi - 0.3, 12):
        sign = np.sign(float(angle_rate(x, v_over_d[0], gamma, eps_theta)))
        ax.annotate(
            "",
            xy=(x + 0.12 * sign, 0.0),
            xytext=(x, 0.0),
            arrowprops=dict(arrowstyle="->", color="gray", lw=0.8),
        )
    ax.set_xticks(np.arange(5) * np.pi / 2, ["0", "pi/2", "pi", "3pi/2", "2pi"])
    ax.set_xlabel("theta_T [rad]")
    ax.set_ylabel("theta_T' [rad/s]")
    ax.set_title(f"Phase portrait of (6.12): gamma = {gamma:g}, eps_theta = {eps_theta:g}")
    ax.legend(fontsize=8, loc="upper right")
    ax.grid(alpha=0.3)
    fig.tight_layout()
    return fig


LINES_PER_PANEL = 6
"""Most curves in one of the small panels below drawn as labelled lines; more: bands."""


def _over_time(ds, panels, title: str, figsize=(7.5, 5.5)):
    """Stacked panels over time, one curve per vehicle and series.

    ``panels`` is ``[(ylabel, [(values (T, N), style, label), ...]), ...]``. A ``label``
    with ``{vehicle}`` is filled with the vehicle's number; another one, with several
    vehicles, gets ", vehicle k" appended; ``""`` leaves the series out of the legend. A
    panel of more than :data:`LINES_PER_PANEL` curves shows each series as bands over the
    vehicles (median, 10-90 %, min-max).
    """
    plt = load_pyplot()
    t = ds["time"].values
    vehicles = [int(a) for a in ds["agent"].values]
    fig, axes = plt.subplots(len(panels), 1, figsize=figsize, sharex=True)
    for ax, (ylabel, series) in zip(axes, panels, strict=True):
        lines = len(series) * len(vehicles) <= LINES_PER_PANEL
        for s, (values, style, label) in enumerate(series):
            if lines:
                colors = [f"C{(s + k * len(series)) % 10}" for k in range(len(vehicles))]
                labels = [_vehicle_label(label, v, len(vehicles)) for v in vehicles]
                draw_curves(ax, t, values, labels if label else [], colors=colors, ls=style,
                            lw=1.0, ranges=False)  # fmt: skip
            else:
                name = label.replace("vehicle {vehicle}", "").strip(" ,")
                prefix = f"{name}: " if name and len(series) > 1 else ""
                draw_bands(ax, t, values, noun="vehicles", color=f"C{s % 10}", prefix=prefix,
                           label_bands=len(series) == 1)  # fmt: skip
        if not lines and len(series) > 1:
            band_key(ax)
        ax.set_ylabel(ylabel)
        ax.grid(alpha=0.3)
        entries = len(ax.get_legend_handles_labels()[1])
        add_legend(ax, loc="best", ncol=1 if entries <= 3 else 2)
    axes[0].set_title(title)
    axes[-1].set_xlabel("t [s]")
    fig.tight_layout()
    return fig


def _vehicle_label(label: str, vehicle: int, n: int) -> str:
    if "{vehicle}" in label:
        return label.format(vehicle=vehicle)
    return f"{label}, vehicle {vehicle}" if label and n > 1 else label


def plot_capture_signals(ds, title: str | None = None):
    """Fig. 6.5: the range ``d_AT`` (top), the true range rate ``d_AT'`` and the filtered
    ``z`` of (6.15) (bottom), per vehicle."""
    panels = [
        ("d_AT [m]", [(ds["range"].values, "-", "vehicle {vehicle}")]),
        (
            "[m/s]",
            [
                (ds["station_range_rate"].values[:, :, 0], "-", "d_AT' (true)"),
                (ds["filtered_range_rate"].values, "--", "z, filtered (6.15)"),
            ],
        ),
    ]
    return _over_time(ds, panels, title or "Range and range rate")


def plot_heading_inputs(ds, title: str | None = None):
    """Fig. 6.6: the heading ``theta_h`` and the inputs ``v``, ``omega`` over time."""
    control = ds["control"].values
    panels = [
        ("theta_h [rad]", [(ds["heading"].values, "-", "vehicle {vehicle}")]),
        ("v [m/s]", [(control[:, :, 0], "-", "")]),
        ("omega [rad/s]", [(control[:, :, 1], "-", "")]),
    ]
    return _over_time(ds, panels, title or "Heading and inputs", (7.5, 6.5))


def plot_range_error(ds, title: str | None = None):
    """Fig. 6.8: the range error ``e_A`` of (6.18) and its filtered derivative over time, with
    ``norm(p_A - p_A*)`` (which the vehicle does not know) beside ``e_A``."""
    panels = [
        (
            "[m]",
            [
                (ds["range_error"].values, "-", "e_A, vehicle {vehicle}"),
                (ds["tracking_error"].values, ":", "norm(p_A - p_A*)"),
            ],
        ),
        ("[m/s]", [(ds["range_error_rate"].values, "-", "e_A', filtered (6.15)")]),
    ]
    return _over_time(ds, panels, title or "Range error and its derivative")


CAPTURE_FIGURES = {
    "capture_signals": plot_capture_signals,
    "heading_inputs": plot_heading_inputs,
    "range_error": plot_range_error,
}


def plot_capture_times(headings, times, alphas, alpha_times, thesis_time=None):
    """Capture time against the initial heading (one curve per law, ``times`` a dict of
    arrays) and, beside it, against the filter pole alpha of (6.15)."""
    plt = load_pyplot()
    fig, (left, right) = plt.subplots(1, 2, figsize=(11, 4.2))
    degrees = np.degrees(np.asarray(headings))
    for label, values in times.items():
        left.plot(degrees, values, "o-", ms=3, lw=1.0, label=label)
    right.semilogx(alphas, alpha_times, "s-", ms=4, lw=1.0, label="filtered (6.16)")
    for ax in (left, right):
        if thesis_time is not None:
            ax.axhline(thesis_time, color="gray", ls=":", lw=1.0, label="thesis: about 22 s")
        ax.set_ylabel("capture time [s]")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    left.set_xlabel("initial heading theta_h(0) [deg]")
    left.set_xticks(np.arange(0, 361, 45))
    right.set_xlabel("filter pole alpha [1/s]")
    left.set_title("Capture time against the initial heading")
    right.set_title("... and against alpha (theta_h(0) = 0)")
    fig.tight_layout()
    return fig
