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
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from formationkit.atomic import atomic_target
from formationkit.sim.trajectory import estimating_agents


def load_pyplot():
    """``matplotlib.pyplot`` on the Agg backend, imported only when a figure is drawn."""
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    return plt


def _edges(ds) -> list[tuple[int, int]]:
    if "edge" not in ds.coords:
        return []
    return [tuple(int(a) for a in str(label).split("-")) for label in ds["edge"].values]


def plot_paths(ds, snapshots: int = 4, title: str | None = None):
    """Agents' paths in the plane, with the constraint graph drawn at ``snapshots`` instants.

    Each snapshot draws every constraint edge (i, j) as an arrow from follower i
    to its leader j, so the shape can be seen moving along the paths (Fig. 3.6).
    """
    plt = load_pyplot()
    fig, ax = plt.subplots(figsize=(9, 4.8))
    pos = ds["position"].values  # (T, N, dim)
    agents = [int(a) for a in ds["agent"].values]
    colors = plt.get_cmap("tab10")
    for k, agent in enumerate(agents):
        ax.plot(
            pos[:, k, 0],
            pos[:, k, 1],
            color=colors(k % 10),
            lw=0.9,
            alpha=0.75,
            label=f"$A_{agent}$",
        )
        ax.plot(pos[0, k, 0], pos[0, k, 1], "o", color=colors(k % 10), ms=5)
        ax.plot(pos[-1, k, 0], pos[-1, k, 1], "s", color=colors(k % 10), ms=5)
    index = {a: k for k, a in enumerate(agents)}
    for s in np.linspace(0, pos.shape[0] - 1, snapshots).astype(int):
        for i, j in _edges(ds):
            a, b = pos[s, index[i]], pos[s, index[j]]
            ax.annotate(
                "",
                xy=b[:2],
                xytext=a[:2],
                arrowprops=dict(arrowstyle="-|>", color="black", lw=1.1, shrinkA=3, shrinkB=3),
            )
        ax.plot(pos[s, :, 0], pos[s, :, 1], "o", color="black", ms=3)
    ax.set_xlabel("x")
    ax.set_ylabel("y")
    ax.set_aspect("equal", adjustable="datalim")
    ax.grid(True, alpha=0.3)
    ax.legend(loc="best", fontsize=8, ncol=min(len(agents), 5))
    ax.set_title(
        title or "Agents' paths (circle: start, square: end; black: constraint graph at 4 instants)"
    )
    fig.tight_layout()
    return fig


def _component_panels(ds, name: str, symbol: str, title: str, legend_loc: str):
    """One panel per axis with the component of ``ds[name]`` ``(T, N, dim)`` of every agent."""
    plt = load_pyplot()
    values = ds[name].values
    t = ds["time"].values
    names = [str(a) for a in ds["axis"].values]
    fig, axes = plt.subplots(len(names), 1, figsize=(9, 2.6 * len(names)), sharex=True)
    axes = np.atleast_1d(axes)
    for d, ax in enumerate(axes):
        for k, agent in enumerate(ds["agent"].values):
            ax.plot(t, values[:, k, d], lw=1.0, label=rf"${symbol}_{{{int(agent)},{names[d]}}}$")
        ax.set_ylabel(rf"${symbol}_{{i,{names[d]}}}$")
        ax.grid(True, alpha=0.3)
        ax.legend(loc=legend_loc, fontsize=8, ncol=5)
    axes[-1].set_xlabel("t [s]")
    axes[0].set_title(title)
    fig.tight_layout()
    return fig


def plot_zeta(ds, title: str | None = None):
    """Components of the lumped state zeta (3.12) over time, one panel per axis."""
    default = r"Lumped state $\zeta$ under $u = K\zeta$"
    return _component_panels(ds, "zeta", r"\zeta", title or default, "upper right")


def plot_distance_error(ds, title: str | None = None):
    """d_ij - d_ij* of every constraint edge over time."""
    plt = load_pyplot()
    fig, ax = plt.subplots(figsize=(9, 3.2))
    for e, label in enumerate(ds["edge"].values):
        ax.plot(ds["time"].values, ds["distance_error"].values[:, e], lw=1.0, label=f"({label})")
    ax.set_xlabel("t [s]")
    ax.set_ylabel(r"$d_{ij} - d_{ij}^*$")
    ax.grid(True, alpha=0.3)
    ax.legend(loc="upper right", fontsize=8, ncol=4)
    ax.set_title(title or "Distance errors on the constraint edges")
    fig.tight_layout()
    return fig


def formation_totals(ds) -> tuple[np.ndarray, np.ndarray]:
    """``(sum_edges |d_ij - d_ij*|, sum_{i<j} ||v_i - v_j||)`` over time: the totals of Fig. 4.6.

    The thesis's caption writes |sum_{i != j} (v_i - v_j)|, which is 0 for any
    velocities (the terms cancel in pairs); the sum of the norms is used instead.
    """
    distance = np.abs(ds["distance_error"].values).sum(axis=1)
    v = ds["velocity"].values  # (T, N, dim)
    i, j = np.triu_indices(v.shape[1], k=1)
    speed = np.linalg.norm(v[:, i, :] - v[:, j, :], axis=-1).sum(axis=1)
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
        ax.semilogy(t, _positive(values), lw=1.0)
        _log_floor(ax, values)
        ax.set_ylabel(label)
        ax.grid(True, which="both", alpha=0.3)
    axes[0].set_title(title or "Total distance error and total speed difference (log scale)")
    axes[-1].set_xlabel("t [s]")
    fig.tight_layout()
    return fig


def _positive(x, floor: float = 1e-16):
    """``x`` floored for a log axis (exact zeros would vanish from the plot)."""
    return np.maximum(np.asarray(x, dtype=float), floor)


def _log_floor(ax, values) -> None:
    """Start a log axis near the 1st percentile of ``values`` > 0, not at an initial exact zero.

    A run that starts on its reference has error 0 (floored to 1e-16) at t = 0
    only; letting that single point set the axis would squash the rest.
    """
    v = np.asarray(values, dtype=float).ravel()
    v = v[np.isfinite(v) & (v > 1e-15)]
    if v.size:
        ax.set_ylim(bottom=10.0 ** np.floor(np.log10(np.percentile(v, 1.0))))


def plot_tracking_error(ds, title: str | None = None):
    """||p_i - p_i*|| of every tracked agent over time, on a log axis.

    When the law records ``sliding_error`` (the sliding-mode law (3.8)-(3.11)), a
    second panel shows max_axis |e_i| of each follower's sliding variable: the
    followers track their sliding surfaces e_i = 0 rather than trajectories.
    """
    plt = load_pyplot()
    sliding = "sliding_error" in ds
    fig, axes = plt.subplots(
        2 if sliding else 1, 1, figsize=(9, 5.6 if sliding else 3.4), sharex=True
    )
    axes = np.atleast_1d(axes)
    t = ds["time"].values
    err = ds["tracking_error"].values
    for k, agent in enumerate(ds["tracked_agent"].values):
        axes[0].semilogy(t, _positive(err[:, k]), lw=1.0, label=rf"$A_{{{int(agent)}}}$")
    _log_floor(axes[0], err)
    axes[0].set_ylabel(r"$\|p_i - p_i^*\|$")
    axes[0].set_title(title or "Tracking errors of the tracked agents (log scale)")
    if sliding:
        e = np.abs(ds["sliding_error"].values).max(axis=-1)  # (T, N)
        moving = [k for k in range(e.shape[1]) if np.any(e[:, k] > 0)]
        for k in moving:
            agent = int(ds["agent"].values[k])
            axes[1].semilogy(t, _positive(e[:, k]), lw=0.8, label=rf"$e_{{{agent}}}$")
        axes[1].set_ylabel(r"$\max_{axis} |e_i|$")
        axes[1].set_title("Followers' sliding variables e_i of (3.9), (3.11) (log scale)")
    for ax in axes:
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(loc="upper right", fontsize=8, ncol=5)
    axes[-1].set_xlabel("t [s]")
    fig.tight_layout()
    return fig


def plot_velocity_error(ds, title: str | None = None, level: float = 1e-3):
    """||v_i - v_1|| of every follower over time (log axis), with the level ``level`` dotted."""
    plt = load_pyplot()
    fig, ax = plt.subplots(figsize=(9, 3.4))
    t = ds["time"].values
    err = ds["velocity_error"].values  # (T, N); zero for the flocking leader
    for k, agent in enumerate(ds["agent"].values):
        if np.all(err[:, k] == 0):
            continue
        ax.semilogy(t, _positive(err[:, k]), lw=1.0, label=rf"$A_{{{int(agent)}}}$")
    ax.axhline(level, color="black", ls=":", lw=0.8, label=f"{level:g}")
    ax.set_xlabel("t [s]")
    ax.set_ylabel(r"$\|v_i - v_1\|$")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(loc="upper right", fontsize=8, ncol=4)
    ax.set_title(title or "Followers' velocity errors to the leader's velocity (log scale)")
    fig.tight_layout()
    return fig


def plot_velocities(ds, title: str | None = None):
    """Velocity components of every agent over time, one panel per axis."""
    return _component_panels(ds, "velocity", "v", title or "Velocity components", "lower right")


def plot_speeds(ds, title: str | None = None):
    """Speeds over time: ||v_i|| per agent, or s_1, s_2 and f_12 of the speed-profile laws.

    ||v_i|| is the norm of ``velocity`` for double integrators, of ``control``
    (v_i = u_i) for single integrators. A run of the speed-profile laws
    (variables ``s_1``, ``s_2``, ``f_12``) shows the speed terms of (3.37),
    (3.39) in one panel and the backward function f_12 (3.35) in another.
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
            ax.legend(loc="lower right", fontsize=8)
        axes[-1].set_xlabel("t [s]")
        fig.tight_layout()
        return fig
    v = ds["velocity"].values if "velocity" in ds else ds["control"].values
    speed = np.linalg.norm(v, axis=-1)  # (T, N)
    fig, ax = plt.subplots(figsize=(9, 3.4))
    for k, agent in enumerate(ds["agent"].values):
        ax.plot(t, speed[:, k], lw=1.0, label=rf"$A_{{{int(agent)}}}$")
    ax.set_xlabel("t [s]")
    ax.set_ylabel(r"$\|v_i\|$")
    ax.grid(True, alpha=0.3)
    ax.legend(loc="upper right", fontsize=8, ncol=5)
    ax.set_title(title or "Agents' speeds")
    fig.tight_layout()
    return fig


def plot_prediction_error(ds, title: str | None = None):
    """|theta_tilde^T phi| per channel over time, one panel per agent (thesis Fig. 4.4)."""
    plt = load_pyplot()
    ds = estimating_agents(ds)  # leave out agents whose input ignores the estimates
    err = np.abs(ds["prediction_error"].values)  # (T, N, m)
    agents = [int(a) for a in ds["agent"].values]
    fig, axes = plt.subplots(len(agents), 1, figsize=(9, 2.2 * len(agents)), sharex=True)
    axes = np.atleast_1d(axes)
    for k, ax in enumerate(axes):
        for j, name in enumerate(ds["axis"].values):
            ax.semilogy(ds["time"].values, _positive(err[:, k, j]), lw=1.0, label=f"channel {name}")
        _log_floor(ax, err[:, k])
        ax.set_ylabel(rf"$|\tilde\theta^\top\phi|$, $A_{agents[k]}$")
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=8, loc="upper right", ncol=3)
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
    for k, agent in enumerate(ds["agent"].values):
        ax.semilogy(ds["time"].values, _positive(err[:, k]), lw=1.0, label=rf"$A_{{{int(agent)}}}$")
    _log_floor(ax, err)
    ax.set_xlabel("t [s]")
    ax.set_ylabel(r"$\max |\hat\theta - \theta^*|$")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(loc="upper right", fontsize=8, ncol=5)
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
