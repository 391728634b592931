"""A formation's constraint graph drawn with its roles, and the flexes of a non-rigid one.

``formationkit graph FILE --plot FILE.png`` draws it: agents at ``formation.shape`` (or a
spring layout without one), directed constraint edges ``(i, j)`` as arrows from the follower
i to the agent j it keeps its distance to, the acyclic-MPF roles (leader, first follower,
second follower in 3D) by colour, and each flex of a realisation that is not
infinitesimally rigid as arrows of agent velocities, one panel a flex (at most four).
"""

from __future__ import annotations

import numpy as np

from formationkit.plotting.figures import load_pyplot

__all__ = ["plot_formation_graph"]

_ROLE_COLOURS = {
    "leader": "tab:red",
    "first follower": "tab:orange",
    "second follower": "tab:olive",
}
MAX_FLEX_PANELS = 4


def _positions_2d(edges, positions, n: int) -> tuple[np.ndarray, str]:
    """Positions to draw at (x-y when 3D, said in the title) and the axes' note."""
    if positions is None:
        import networkx as nx

        graph = nx.Graph([(i - 1, j - 1) for i, j in edges])
        graph.add_nodes_from(range(n))
        layout = nx.spring_layout(graph, seed=0)
        return np.array([layout[k] for k in range(n)]), "spring layout (no formation.shape)"
    p = np.asarray(positions, dtype=float)
    return p[:, :2], "x-y projection" if p.shape[1] == 3 else "formation.shape"


def plot_formation_graph(edges, n_agents: int, positions=None, roles=None, flexes=None):
    """The figure: the graph with roles, and one panel per flex (``(k, N, d)``), if any."""
    plt = load_pyplot()
    flexes = np.zeros((0, n_agents, 2)) if flexes is None else np.asarray(flexes)
    panels = 1 + min(len(flexes), MAX_FLEX_PANELS)
    fig, axes = plt.subplots(1, panels, figsize=(4.2 * panels, 4.2), squeeze=False)
    p, note = _positions_2d(edges, positions, n_agents)
    role_of = {}
    if roles is not None:
        role_of[roles.leader] = "leader"
        if roles.first_follower is not None:
            role_of[roles.first_follower] = "first follower"
        if roles.second_follower is not None:
            role_of[roles.second_follower] = "second follower"
    for k, ax in enumerate(axes[0]):
        for i, j in edges:
            a, b = p[i - 1], p[j - 1]
            ax.annotate("", xy=b, xytext=a, arrowprops={"arrowstyle": "->", "color": "0.45"})
        colours = [_ROLE_COLOURS.get(role_of.get(a + 1), "tab:blue") for a in range(n_agents)]
        ax.scatter(p[:, 0], p[:, 1], c=colours, s=60, zorder=3)
        for a in range(n_agents):
            ax.annotate(f"$A_{{{a + 1}}}$", p[a], textcoords="offset points", xytext=(5, 5))
        if k == 0:
            ax.set_title(f"constraint graph ({note})", fontsize=10)
            for role, colour in _ROLE_COLOURS.items():
                if role in role_of.values():
                    ax.scatter([], [], c=colour, s=60, label=role)
            if role_of:
                ax.legend(fontsize=8, loc="best")
        else:
            flex = flexes[k - 1][:, :2]
            span = np.ptp(p, axis=0).max() or 1.0
            scale = 0.3 * span / max(np.abs(flex).max(), 1e-12)
            ax.quiver(p[:, 0], p[:, 1], flex[:, 0] * scale, flex[:, 1] * scale,
                      angles="xy", scale_units="xy", scale=1, color="tab:purple")  # fmt: skip
            tips = p + flex * scale
            ax.scatter(tips[:, 0], tips[:, 1], s=0)  # the axes' limits hold the arrows
            ax.set_title(f"flex {k} of {len(flexes)}: agent velocities", fontsize=10)
        ax.set_aspect("equal", adjustable="datalim")
        ax.margins(0.2)
    fig.tight_layout()
    return fig
