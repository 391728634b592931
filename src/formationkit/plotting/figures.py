"""Figures of a result dataset (the result contract of ``formationkit.sim.trajectory``).

``plot_paths`` draws the agents' paths with the constraint graph at a few
instants (thesis Fig. 3.6); ``plot_zeta`` the lumped state zeta over time
(Fig. 3.7); ``plot_distance_error`` d_ij - d_ij* per constraint edge;
``plot_tracking_error`` ||p_i - p_i*|| per tracked agent (and a sliding-mode
law's sliding variables); ``plot_velocity_error`` ||v_i - v_1|| per follower;
``plot_velocities`` the velocity components; ``plot_speeds`` ||v_i|| per agent,
or the speed terms s_1, s_2 and f_12 of the speed-profile laws (3.35)-(3.39);
``plot_prediction_error`` theta_tilde^T phi of the adaptive laws (Fig. 4.4);
``plot_formation_totals`` the total distance error and speed difference (Fig. 4.6);
``plot_parameter_error`` max abs(theta_hat - theta*) per agent (Lemma 4.3.1 (iv)).

Every figure stays readable from 1 to 1000 agents (:mod:`formationkit.plotting.scale`): up
to a dozen curves are labelled lines (coinciding ones drawn once, "(equal)"); more error
curves are percentile bands (median, 10-90 %, min-max), more paths, components or speeds a
colour scale by agent number with a colorbar labelled "agent".
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from formationkit.atomic import atomic_target
from formationkit.plotting.paths import plot_paths
from formationkit.plotting.scale import (
    MAX_LABELLED,
    add_legend,
    agent_colorbar,
    agent_label,
    draw_curves,
    load_pyplot,
    log_floor,
    positive,
    time_lines,
)
from formationkit.sim.trajectory import estimating_agents


def _component_panels(ds, name: str, symbol: str, title: str, legend_loc: str):
    """One panel per axis with the component of ``ds[name]`` ``(T, N, dim)`` of every agent.

    Past a dozen agents the lines are coloured by agent number (one colorbar, "agent").
    """
    plt = load_pyplot()
    values = ds[name].values
    t = ds["time"].values
    names = [str(a) for a in ds["axis"].values]
    agents = [int(a) for a in ds["agent"].values]
    labelled = len(agents) <= MAX_LABELLED
    fig, axes = plt.subplots(
        len(names), 1, figsize=(9, 2.6 * len(names)), sharex=True,
        layout=None if labelled else "constrained",  # a colorbar beside every panel
    )  # fmt: skip
    axes = np.atleast_1d(axes)
    for d, ax in enumerate(axes):
        if labelled:
            labels = [rf"${symbol}_{{{agent},{names[d]}}}$" for agent in agents]
            draw_curves(ax, t, values[:, :, d], labels, lw=1.0)
            add_legend(ax, loc=legend_loc, ncol=5)
        else:
            lines = time_lines(ax, t, values[:, :, d], agents)
        ax.set_ylabel(rf"${symbol}_{{i,{names[d]}}}$")
        ax.grid(True, alpha=0.3)
    axes[-1].set_xlabel("t [s]")
    axes[0].set_title(title)
    if labelled:
        fig.tight_layout()
    else:
        agent_colorbar(fig, lines, list(axes))
    return fig


def plot_zeta(ds, title: str | None = None):
    """Components of the lumped state zeta (3.12) over time, one panel per axis."""
    default = r"Lumped state $\zeta$ under $u = K\zeta$"
    return _component_panels(ds, "zeta", r"\zeta", title or default, "upper right")


def plot_distance_error(ds, title: str | None = None):
    """d_ij - d_ij* of every constraint edge over time (bands past a dozen edges)."""
    plt = load_pyplot()
    fig, ax = plt.subplots(figsize=(9, 3.2))
    labels = [f"({label})" for label in ds["edge"].values]
    err = ds["distance_error"].values
    draw_curves(ax, ds["time"].values, err, labels, noun="edges", ranges=False, lw=1.0)
    ax.set_xlabel("t [s]")
    ax.set_ylabel(r"$d_{ij} - d_{ij}^*$")
    ax.grid(True, alpha=0.3)
    add_legend(ax, loc="upper right", ncol=4)
    ax.set_title(title or "Distance errors on the constraint edges")
    fig.tight_layout()
    return fig


def formation_totals(ds) -> tuple[np.ndarray, np.ndarray]:
    """``(sum_edges |d_ij - d_ij*|, sum_{i<j} ||v_i - v_j||)`` over time: the totals of Fig. 4.6.

    The thesis's caption writes |sum_{i != j} (v_i - v_j)|, which is 0 for any
    velocities (the terms cancel in pairs); the sum of the norms is used instead.
    The pairs are summed one agent at a time (memory O(T N), not O(T N^2)).
    """
    distance = np.abs(ds["distance_error"].values).sum(axis=1)
    v = np.asarray(ds["velocity"].values, dtype=float)  # (T, N, dim)
    speed = np.zeros(v.shape[0])
    for i in range(v.shape[1] - 1):
        speed += np.linalg.norm(v[:, i + 1 :, :] - v[:, i : i + 1, :], axis=-1).sum(axis=1)
    return distance, speed


def plot_formation_totals(ds, title: str | None = None):
    """Total distance error and total speed difference over time, log axes (thesis Fig. 4.6)."""
    plt = load_pyplot()
    distance, speed = formation_totals(ds)
    t = ds["time"].values
    fig, axes = plt.subplots(2, 1, figsize=(9, 5.2), sharex=True)
    labels = [
        r"$\sum_{(i,j)} |d_{ij} - d_{ij}^*|$",
        r"$\sum_{i<j} \|v_i - v_j\|$",
    ]
    for ax, values, label in zip(axes, (distance, speed), labels, strict=True):
        ax.semilogy(t, positive(values), lw=1.0)
        log_floor(ax, values)
        ax.set_ylabel(label)
        ax.grid(True, which="both", alpha=0.3)
    axes[0].set_title(title or "Total distance error and total speed difference (log scale)")
    axes[-1].set_xlabel("t [s]")
    fig.tight_layout()
    return fig


def plot_tracking_error(ds, title: str | None = None):
    """||p_i - p_i*|| of every tracked agent over time, on a log axis.

    When the law records ``sliding_error`` (the sliding-mode law (3.8)-(3.11)), a
    second panel shows max_axis |e_i| of each follower's sliding variable: the
    followers track their sliding surfaces e_i = 0 rather than trajectories.
    Past a dozen agents each panel shows bands over the agents.
    """
    plt = load_pyplot()
    sliding = "sliding_error" in ds
    fig, axes = plt.subplots(
        2 if sliding else 1, 1, figsize=(9, 5.6 if sliding else 3.4), sharex=True
    )
    axes = np.atleast_1d(axes)
    t = ds["time"].values
    err = ds["tracking_error"].values
    labels = [agent_label(a) for a in ds["tracked_agent"].values]
    draw_curves(axes[0], t, err, labels, log=True, lw=1.0)
    log_floor(axes[0], err)
    axes[0].set_ylabel(r"$\|p_i - p_i^*\|$")
    axes[0].set_title(title or "Tracking errors of the tracked agents (log scale)")
    if sliding:
        e = np.abs(ds["sliding_error"].values).max(axis=-1)  # (T, N)
        moving = [k for k in range(e.shape[1]) if np.any(e[:, k] > 0)]
        labels = [agent_label(ds["agent"].values[k], "e") for k in moving]
        draw_curves(axes[1], t, e[:, moving], labels, noun="followers", log=True, lw=0.8)
        axes[1].set_ylabel(r"$\max_{axis} |e_i|$")
        axes[1].set_title("Followers' sliding variables e_i of (3.9), (3.11) (log scale)")
    for ax in axes:
        ax.grid(True, which="both", alpha=0.3)
        add_legend(ax, loc="upper right", ncol=5)
    axes[-1].set_xlabel("t [s]")
    fig.tight_layout()
    return fig


def plot_velocity_error(ds, title: str | None = None, level: float = 1e-3):
    """||v_i - v_1|| of every follower over time (log axis), with a dotted level line.

    The line is at ``level`` (1e-3 by default); past eleven followers, bands over them.
    """
    plt = load_pyplot()
    fig, ax = plt.subplots(figsize=(9, 3.4))
    t = ds["time"].values
    err = ds["velocity_error"].values  # (T, N); zero for the flocking leader
    moving = [k for k in range(err.shape[1]) if not np.all(err[:, k] == 0)]
    labels = [agent_label(ds["agent"].values[k]) for k in moving]
    kw = dict(noun="followers", log=True, max_lines=MAX_LABELLED - 1, lw=1.0)
    draw_curves(ax, t, err[:, moving], labels, **kw)
    ax.set_yscale("log")
    ax.axhline(level, color="black", ls=":", lw=0.8, label=f"{level:g}")
    ax.set_xlabel("t [s]")
    ax.set_ylabel(r"$\|v_i - v_1\|$")
    ax.grid(True, which="both", alpha=0.3)
    add_legend(ax, loc="upper right", ncol=4)
    ax.set_title(title or "Followers' velocity errors to the leader's velocity (log scale)")
    fig.tight_layout()
    return fig


def plot_velocities(ds, title: str | None = None):
    """Velocity components of every agent over time, one panel per axis."""
    return _component_panels(ds, "velocity", "v", title or "Velocity components", "lower right")


def plot_speeds(ds, title: str | None = None):
    """Speeds over time: ||v_i|| per agent, or s_1, s_2 and f_12 of the speed-profile laws.

    ||v_i|| is the norm of ``velocity`` for double integrators, of ``control``
    (v_i = u_i) for single integrators; past a dozen agents the lines are coloured
    by agent number. A run of the speed-profile laws (variables ``s_1``, ``s_2``,
    ``f_12``) shows the speed terms of (3.37), (3.39) in one panel and the
    backward function f_12 (3.35) in another.
    """
    plt = load_pyplot()
    t = ds["time"].values
    if {"s_1", "s_2", "f_12"} <= set(ds.data_vars):
        fig, axes = plt.subplots(2, 1, figsize=(9, 5.4), sharex=True)
        axes[0].plot(t, ds["s_1"].values, lw=1.2, label="$s_1$ (leader, (3.37))")
        axes[0].plot(t, ds["s_2"].values, lw=1.2, ls="--", label="$s_2$ (first follower, (3.39))")
        axes[0].set_ylabel("speed")
        axes[0].set_title(title or "Speed terms of the speed-profile laws")
        axes[1].plot(t, ds["f_12"].values, lw=1.2, color="tab:green", label="$f_{12}$ (3.35)")
        axes[1].set_ylabel("$f_{12}$")
        axes[1].set_ylim(-0.05, 1.05)
        for ax in axes:
            ax.grid(True, alpha=0.3)
            add_legend(ax, loc="lower right", ncol=1)
        axes[-1].set_xlabel("t [s]")
        fig.tight_layout()
        return fig
    v = ds["velocity"].values if "velocity" in ds else ds["control"].values
    speed = np.linalg.norm(v, axis=-1)  # (T, N)
    agents = [int(a) for a in ds["agent"].values]
    fig, ax = plt.subplots(figsize=(9, 3.4))
    lines = None
    if len(agents) <= MAX_LABELLED:
        draw_curves(ax, t, speed, [agent_label(a) for a in agents], lw=1.0)
        add_legend(ax, loc="upper right", ncol=5)
    else:
        lines = time_lines(ax, t, speed, agents)
    ax.set_xlabel("t [s]")
    ax.set_ylabel(r"$\|v_i\|$")
    ax.grid(True, alpha=0.3)
    ax.set_title(title or "Agents' speeds")
    if lines is not None:
        agent_colorbar(fig, lines, ax)
    fig.tight_layout()
    return fig


MAX_AGENT_PANELS = 6
"""Most agents given a panel each in :func:`plot_prediction_error`; more: a panel per channel."""


def plot_prediction_error(ds, title: str | None = None):
    """|theta_tilde^T phi| per channel over time, one panel per agent (thesis Fig. 4.4).

    Past six agents: one panel per channel, with a line per agent (bands past a dozen).
    """
    plt = load_pyplot()
    ds = estimating_agents(ds)  # leave out agents whose input ignores the estimates
    err = np.abs(ds["prediction_error"].values)  # (T, N, m)
    t = ds["time"].values
    agents = [int(a) for a in ds["agent"].values]
    channels = [str(c) for c in ds["axis"].values]
    per_agent = len(agents) <= MAX_AGENT_PANELS
    rows = len(agents) if per_agent else len(channels)
    fig, axes = plt.subplots(rows, 1, figsize=(9, 2.2 * rows + (0 if per_agent else 0.6)),
                             sharex=True)  # fmt: skip
    axes = np.atleast_1d(axes)
    symbol = r"$|\tilde\theta^\top\phi|$"
    for k, ax in enumerate(axes):
        if per_agent:
            labels = [f"channel {name}" for name in channels]
            draw_curves(ax, t, err[:, k, :], labels, noun="channels", log=True, lw=1.0)
            log_floor(ax, err[:, k])
            ax.set_ylabel(f"{symbol}, {agent_label(agents[k])}")
            add_legend(ax, loc="upper right", ncol=3)
        else:
            labels = [agent_label(a) for a in agents]
            draw_curves(ax, t, err[:, :, k], labels, log=True, lw=1.0)
            log_floor(ax, err[:, :, k])
            ax.set_ylabel(f"{symbol}, channel {channels[k]}")
            add_legend(ax, loc="upper right", ncol=6)
        ax.grid(True, which="both", alpha=0.3)
    axes[-1].set_xlabel("t [s]")
    axes[0].set_title(
        title
        or r"Prediction error $\tilde\theta^\top\phi = -(z - \hat z)$ of the LS estimator (4.9)"
    )
    fig.tight_layout()
    return fig


def plot_parameter_error(ds, title: str | None = None):
    """max abs(theta_hat - theta*) per agent over time, log axis (Lemma 4.3.1 (iv))."""
    plt = load_pyplot()
    ds = estimating_agents(ds)
    err = ds["parameter_error"].values  # (T, N)
    fig, ax = plt.subplots(figsize=(9, 3.4))
    labels = [agent_label(a) for a in ds["agent"].values]
    draw_curves(ax, ds["time"].values, err, labels, log=True, lw=1.0)
    log_floor(ax, err)
    ax.set_xlabel("t [s]")
    ax.set_ylabel(r"$\max |\hat\theta - \theta^*|$")
    ax.grid(True, which="both", alpha=0.3)
    add_legend(ax, loc="upper right", ncol=5)
    ax.set_title(title or "Parameter estimation errors (log scale)")
    fig.tight_layout()
    return fig


FIGURES = {
    "paths": plot_paths,
    "zeta": plot_zeta,
    "distance_error": plot_distance_error,
    "tracking_error": plot_tracking_error,
    "velocity_error": plot_velocity_error,
    "velocities": plot_velocities,
    "speeds": plot_speeds,
    "prediction_error": plot_prediction_error,
    "formation_totals": plot_formation_totals,
    "parameter_error": plot_parameter_error,
}


def save_figure(fig, path: str | os.PathLike, dpi: int = 120) -> Path:
    """Save ``fig`` as PNG atomically (temporary name, then rename) and close it."""
    plt = load_pyplot()
    try:
        with atomic_target(path) as tmp:
            fig.savefig(tmp, dpi=dpi, format="png")
    finally:
        plt.close(fig)
    return Path(path)
