"""Figures of range-only target capture (thesis chapter 6): the phase portrait of Fig. 6.3."""

from __future__ import annotations

import numpy as np

from formationkit.plotting.figures import _plt


def plot_phase_portrait(gamma, eps_theta, v_over_d=(0.05, 0.2, 1.0)):
    """``theta_T'`` of (6.12) against ``theta_T`` on ``[0, 2 pi)`` (Fig. 6.3), one curve per
    ``v / d_AT``, with the equilibria of :func:`formationkit.control.range_capture.equilibria`
    marked (filled: stable) and arrows of the flow on the axis."""
    from formationkit.control.range_capture import angle_rate, equilibria

    plt = _plt()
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
