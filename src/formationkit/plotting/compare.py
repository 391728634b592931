"""The figure of ``formationkit compare``: every law's shape and tracking errors over time."""

from __future__ import annotations

import numpy as np

from formationkit.plotting.figures import load_pyplot


def plot_comparison(datasets: dict, leader: int, reference, title: str = ""):
    """Max |d_ij - d_ij*| over the constraint edges, and the leader's tracking error, per law."""
    plt = load_pyplot()
    fig, (ax1, ax2) = plt.subplots(2, 1, figsize=(10, 6), sharex=True)
    for name, ds in datasets.items():
        t = ds["time"].values
        shape = np.abs(ds["distance_error"].values).max(axis=1)
        ref = np.stack([np.asarray(reference(float(tk))) for tk in t])
        track = np.linalg.norm(ds["position"].sel(agent=leader).values - ref, axis=-1)
        ax1.semilogy(t, np.maximum(shape, 1e-16), lw=1.0, label=name)
        ax2.semilogy(t, np.maximum(track, 1e-16), lw=1.0, label=name)
    ax1.set_ylabel(r"max $|d_{ij} - d_{ij}^*|$")
    ax2.set_ylabel(r"$\|p_1 - p_1^*\|$")
    ax2.set_xlabel("t [s]")
    for ax in (ax1, ax2):
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=8, loc="center left", bbox_to_anchor=(1.01, 0.5))
    ax1.set_title(title or "Shape error and leader tracking error of every law")
    fig.tight_layout()
    return fig
