"""Animations of a result dataset (the result contract of ``formationkit.sim.trajectory``).

``animate`` writes the agents' motion as a GIF (Pillow) or an MP4 (H.264 through the ffmpeg
binary of ``imageio-ffmpeg``, an optional dependency: ``pip install imageio-ffmpeg``);
``animate_many`` writes both from one drawing of each frame; ``animation_formats`` tells which
of the two can be written.
``AnimationScene`` is the figure of one animation, set to one frame at a time.

A frame draws the agents, their trails over the last ``trail`` seconds, the constraint graph
(one segment per ``edge`` label ``"i-j"``, dimmed by its distance error), the agents that
track a reference (coordinate ``tracked_agent``, e.g. the leader) circled in red, each
vehicle's target point (``target``, stars), the stations (``station_position``, triangles),
the desired positions (``desired_position``, crosses) and the time. The number of artists
does not depend on the number of agents: one scatter per role and one line collection for
all trails and one for all edges, updated with array operations (a frame of 1000 agents
costs a few times one of 5: benchmarks/results-animate.md). The axes, labels, grid, title
and legend are drawn once; each frame draws only the moving artists over them
(:class:`formationkit.plotting.blit.Blitter`), with the pixels of a full redraw.
"""

from __future__ import annotations

import numbers
import os
from contextlib import ExitStack
from pathlib import Path

import numpy as np

from formationkit.errors import ScenarioError
from formationkit.plotting.blit import Blitter
from formationkit.plotting.figures import load_pyplot
from formationkit.plotting.video import (  # noqa: F401  (animation_formats is public here)
    animation_formats,
    check_out,
    gif_sink,
    mp4_sink,
)

SINKS = {".gif": gif_sink, ".mp4": mp4_sink}
FIGSIZE = (6.4, 4.8)  # inches; a frame is FIGSIZE * dpi pixels
TRAIL_FRACTION = 0.25  # default trail: this fraction of the run's duration
MAX_TRAIL_POINTS = 100  # trail polylines are subsampled to at most this many records
EDGE_DIM_RELATIVE = 0.2  # |distance error| / current edge length at which an edge is dimmest
EDGE_ALPHA = (0.15, 1.0)  # alpha of an edge at |e| >= EDGE_DIM_RELATIVE * length, and at e = 0
EDGE_RGB = (0.15, 0.15, 0.15)
TRACKED_COLOR = "tab:red"


def _array(ds, name: str, *dims: str) -> np.ndarray:
    return np.asarray(ds[name].transpose(*dims).values, dtype=float)


def _frame_records(n_records: int, frames: int) -> np.ndarray:
    """``min(frames, n_records)`` distinct record indices spread evenly from first to last."""
    n = min(frames, n_records)
    if n == 1:
        return np.array([n_records - 1])
    return np.floor(np.linspace(0.0, n_records - 1, n) + 0.5).astype(int)


def _real(x) -> bool:
    return isinstance(x, numbers.Real) and not isinstance(x, bool) and bool(np.isfinite(x))


def _check_options(frames, fps, trail, dpi) -> None:
    if not (isinstance(frames, numbers.Integral) and not isinstance(frames, bool) and frames >= 1):
        raise ScenarioError(f"must be an integer >= 1, got {frames!r}", field="--frames")
    if not (_real(fps) and fps > 0):
        raise ScenarioError(f"must be a finite number > 0, got {fps!r}", field="--fps")
    if trail is not None and not (_real(trail) and trail >= 0):
        raise ScenarioError(f"must be a finite number >= 0, got {trail!r}", field="--trail")
    if not (_real(dpi) and dpi > 0):
        raise ScenarioError(f"must be a finite number > 0, got {dpi!r}", field="dpi")


class AnimationScene:
    """The figure of an animation of ``ds``, set to one frame at a time by :meth:`set_frame`.

    Parameters
    ----------
    ds:
        A result dataset with ``position(time, agent, axis)``, axis of size 2 or 3.
    frames:
        Number of frames requested; :attr:`records` holds ``min(frames, len(time))``
        record indices spread evenly from the first record to the last (one frame: the
        last record).
    trail:
        Seconds of path drawn behind each agent; ``None``: ``TRAIL_FRACTION`` of the run.
    dpi:
        Dots per inch; a frame is ``FIGSIZE * dpi`` pixels.

    Attributes
    ----------
    fig, ax:
        The figure and its axes (3D when the axis size is 3).
    records:
        ``(frames,)`` record index of each frame.
    artists:
        Role -> artist: ``agents``, ``trails``, ``time`` always; ``edges``, ``tracked``,
        ``target``, ``stations``, ``desired`` when the result has them.

    :meth:`render` draws everything but the artists once, at its first call: change the
    figure otherwise only before it (or call ``blitter.forget()``).
    """

    def __init__(self, ds, *, frames: int = 120, trail: float | None = None, dpi: float = 80):
        _check_options(frames, 1.0, trail, dpi)
        if "position" not in ds:
            raise ScenarioError(
                f"not a formationkit result: no 'position' variable (has {sorted(ds.data_vars)})",
                field="position",
            )
        dims = ds["position"].dims
        if sorted(dims) != ["agent", "axis", "time"]:
            raise ScenarioError(f"expected dims (time, agent, axis), got {dims}", field="position")
        self.pos = _array(ds, "position", "time", "agent", "axis")
        n_records, n_agents, dim = self.pos.shape
        if dim not in (2, 3) or n_records == 0 or n_agents == 0:
            raise ScenarioError(
                f"expected at least one record and agent and 2 or 3 axes, got shape "
                f"{self.pos.shape}",
                field="position",
            )
        self.dim = dim
        self.time = np.asarray(ds["time"].values, dtype=float)
        duration = float(self.time[-1] - self.time[0])
        self.trail = TRAIL_FRACTION * duration if trail is None else float(trail)
        self.records = _frame_records(n_records, frames)
        self._read_graph(ds)
        self.extra = {  # role -> (T, M, dim) points drawn as markers
            role: _array(ds, name, "time", other, "axis")
            for role, name, other in (
                ("target", "target", "agent"),
                ("stations", "station_position", "station"),
                ("desired", "desired_position", "agent"),
            )
            if name in ds and ds[name].sizes.get("axis") == dim
        }
        self._build(ds, dpi)

    def _read_graph(self, ds) -> None:
        agents = [int(a) for a in np.asarray(ds["agent"].values)]
        index = {a: k for k, a in enumerate(agents)}
        pairs = []
        for label in np.asarray(ds["edge"].values) if "edge" in ds.coords else []:
            try:
                pairs.append([index[int(a)] for a in str(label).split("-")])
            except (KeyError, ValueError):
                raise ScenarioError(
                    f"expected 'i-j' with agents in {agents[0]}..{agents[-1]}, got {label!r}",
                    field="edge",
                ) from None
        self.edges = np.asarray(pairs, dtype=int).reshape(-1, 2)
        self.distance_error = None
        if len(self.edges) and "distance_error" in ds:
            self.distance_error = _array(ds, "distance_error", "time", "edge")
        tracked = np.asarray(ds["tracked_agent"].values) if "tracked_agent" in ds.coords else []
        self.tracked = np.asarray([index[int(a)] for a in tracked if int(a) in index], dtype=int)

    def _limits(self) -> tuple[np.ndarray, np.ndarray]:
        points = [self.pos.reshape(-1, self.dim)]
        points += [p.reshape(-1, self.dim) for p in self.extra.values()]
        allp = np.concatenate(points)
        allp = allp[np.isfinite(allp).all(axis=1)]
        if not len(allp):
            raise ScenarioError("no finite position to draw", field="position")
        lo, hi = allp.min(axis=0), allp.max(axis=0)
        span = hi - lo
        pad = np.where(span > 0, 0.05 * span, 0.5) + 0.02 * span.max()
        return lo - pad, hi + pad

    def _build(self, ds, dpi: float) -> None:
        plt = load_pyplot()
        from matplotlib.collections import LineCollection
        from matplotlib.lines import Line2D

        three = self.dim == 3
        self.fig = plt.figure(figsize=FIGSIZE, dpi=dpi)
        self.ax = ax = self.fig.add_subplot(projection="3d" if three else None)
        lo, hi = self._limits()
        ax.set_xlim(lo[0], hi[0])
        ax.set_ylim(lo[1], hi[1])
        ax.set_xlabel("x")
        ax.set_ylabel("y")
        if three:
            from mpl_toolkits.mplot3d.art3d import Line3DCollection

            ax.set_zlim(lo[2], hi[2])
            ax.set_zlabel("z")
            span = hi - lo
            ax.set_box_aspect(np.maximum(span, 0.25 * span.max()))  # equal, unless very flat
            lines = Line3DCollection
        else:
            ax.set_aspect("equal", adjustable="box")
            ax.grid(True, alpha=0.3)
            lines = LineCollection
        ax.set_autoscale_on(False)
        n = self.pos.shape[1]
        size = float(np.clip(40.0 * np.sqrt(5.0 / n), 4.0, 40.0))
        colors = plt.get_cmap("tab10")(np.arange(n) % 10)
        empty = np.zeros((0, 2, self.dim))
        art = self.artists = {}
        art["trails"] = lines(empty, colors=colors, linewidths=0.9, alpha=0.6)
        if len(self.edges):
            art["edges"] = lines(empty, linewidths=1.2)
        for role in ("trails", "edges"):
            if role in art:
                (ax.add_collection3d if three else ax.add_collection)(art[role], autolim=False)
        handles = [Line2D([], [], ls="", marker="o", color="tab:blue", label="agents")]
        art["agents"] = self._scatter(self.pos[0], s=size, c=colors, zorder=3)
        if len(self.tracked):
            art["tracked"] = self._scatter(
                self.pos[0, self.tracked], s=4 * size, facecolors="none",
                edgecolors=TRACKED_COLOR, linewidths=1.5, zorder=4,
            )  # fmt: skip
            handles.append(Line2D([], [], ls="", marker="o", mfc="none", mec=TRACKED_COLOR,
                                  label="tracks a reference"))  # fmt: skip
        styles = {
            "target": dict(marker="*", s=160, c="gold", edgecolors="black", label="target"),
            "stations": dict(marker="^", s=70, c="black", label="stations"),
            "desired": dict(marker="x", s=0.8 * size + 10, c="gray", label="desired position"),
        }
        for role, points in self.extra.items():
            style = styles[role]
            art[role] = self._scatter(points[0], zorder=5, **style)
            handles.append(Line2D([], [], ls="", marker=style["marker"], label=style["label"],
                                  color=style["c"], mec=style.get("edgecolors")))  # fmt: skip
        art["time"] = self.fig.text(0.02, 0.97, "", fontsize=10, va="top")
        self.fig.legend(handles=handles, loc="lower center", ncol=len(handles), fontsize=8)
        self.fig.subplots_adjust(left=0.1, right=0.95, bottom=0.16, top=0.9)
        title = ds.attrs.get("scenario_name")
        ax.set_title(f"{title} (N = {n})" if isinstance(title, str) and title else f"N = {n}")
        self.set_frame(0)
        self.blitter = Blitter(self.fig, ax, art.values())

    def _scatter(self, points: np.ndarray, **style):
        if self.dim == 3:
            return self.ax.scatter(*points.T, depthshade=False, **style)
        return self.ax.scatter(points[:, 0], points[:, 1], **style)

    def _move(self, role: str, points: np.ndarray) -> None:
        if self.dim == 3:
            self.artists[role]._offsets3d = tuple(points.T)
            self.artists[role].stale = True
        else:
            self.artists[role].set_offsets(points)

    def trail_records(self, record: int) -> np.ndarray:
        """Record indices of the trail at ``record``: those in [t - trail, t], at most
        ``MAX_TRAIL_POINTS`` of them, always the first and the last."""
        t = self.time
        tol = 1e-9 * max(1.0, abs(float(t[record])))
        first = int(np.searchsorted(t, t[record] - self.trail - tol, side="left"))
        first = min(first, record)
        if record - first + 1 <= MAX_TRAIL_POINTS:
            return np.arange(first, record + 1)
        return np.unique(np.linspace(first, record, MAX_TRAIL_POINTS).round().astype(int))

    def edge_alpha(self, record: int) -> np.ndarray:
        """Alpha of each edge at ``record``: ``EDGE_ALPHA[1]`` at zero distance error, falling
        linearly to ``EDGE_ALPHA[0]`` at abs(error) >= ``EDGE_DIM_RELATIVE`` * current length
        (a non-finite error is dimmest)."""
        low, high = EDGE_ALPHA
        if self.distance_error is None:
            return np.full(len(self.edges), high)
        p = self.pos[record]
        length = np.linalg.norm(p[self.edges[:, 0]] - p[self.edges[:, 1]], axis=1)
        err = np.abs(self.distance_error[record])
        scale = EDGE_DIM_RELATIVE * np.maximum(length, 1e-12)
        level = np.clip(np.nan_to_num(err / scale, nan=1.0, posinf=1.0), 0.0, 1.0)
        return high - (high - low) * level

    def set_frame(self, k: int) -> list:
        """Draw frame ``k`` (record ``records[k]``); returns the artists."""
        r = int(self.records[k])
        p = self.pos[r]
        art = self.artists
        self._move("agents", p)
        art["trails"].set_segments(self.pos[self.trail_records(r)].transpose(1, 0, 2))
        if "edges" in art:
            art["edges"].set_segments(np.stack([p[self.edges[:, 0]], p[self.edges[:, 1]]], 1))
            rgba = np.empty((len(self.edges), 4))
            rgba[:, :3] = EDGE_RGB
            rgba[:, 3] = self.edge_alpha(r)
            art["edges"].set_color(rgba)
        if "tracked" in art:
            self._move("tracked", p[self.tracked])
        for role, points in self.extra.items():
            self._move(role, points[r])
        art["time"].set_text(f"t = {self.time[r]:.1f} s")
        return list(art.values())

    def render(self, k: int) -> np.ndarray:
        """Frame ``k`` drawn: ``(height, width, 3)`` uint8 RGB pixels, those a full
        ``fig.canvas.draw()`` gives, as the RGB view of a new RGBA array (only the artists
        are drawn; the rest of the figure was drawn at the first call)."""
        self.set_frame(k)
        return self.blitter.pixels()[..., :3]

    def close(self) -> None:
        """Release the figure."""
        load_pyplot().close(self.fig)


def animate_many(
    ds,
    outs: list[str | os.PathLike],
    *,
    frames: int = 120,
    fps: float = 15,
    trail: float | None = None,
    dpi: float = 80,
) -> list[Path]:
    """Write one animation of ``ds`` to each of ``outs`` (``.gif`` / ``.mp4``), drawing each
    frame once for all of them; see :func:`animate` for the options. Returns ``outs``."""
    paths = [Path(o) for o in outs]
    suffixes = [check_out(path) for path in paths]
    _check_options(frames, fps, trail, dpi)
    scene = AnimationScene(ds, frames=frames, trail=trail, dpi=dpi)
    try:
        with ExitStack() as stack:
            # MP4s first: closed last, ffmpeg finishes its encoding while the GIFs are written
            order = sorted(range(len(paths)), key=lambda i: suffixes[i] != ".mp4")
            sinks = [stack.enter_context(SINKS[suffixes[i]](paths[i], fps)) for i in order]
            for k in range(len(scene.records)):
                rgb = scene.render(k)
                for sink in sinks:
                    sink(rgb)
    except OSError as err:
        raise ScenarioError(
            f"cannot write {', '.join(map(str, paths))}: {err}", field="--out"
        ) from None
    finally:
        scene.close()
    return paths


def animate(
    ds,
    out: str | os.PathLike,
    *,
    frames: int = 120,
    fps: float = 15,
    trail: float | None = None,
    dpi: float = 80,
) -> Path:
    """Write an animation of the motion of ``ds`` to ``out`` (``.gif`` or ``.mp4``).

    Parameters
    ----------
    ds:
        A result dataset (``position(time, agent, axis)``; see :class:`AnimationScene` for
        what else is drawn).
    out:
        Output file; the suffix picks the format (GIF by Pillow, its frames in one palette
        of 255 colours; MP4 by the ffmpeg of imageio-ffmpeg, H.264). Written atomically: a
        failure leaves nothing at ``out``.
    frames:
        Frames requested, spread evenly over the record (at most one per record).
    fps:
        Frames per second of playback.
    trail:
        Seconds of path behind each agent; ``None``: ``TRAIL_FRACTION`` of the run.
    dpi:
        Dots per inch; a frame is ``FIGSIZE * dpi`` pixels.

    Returns
    -------
    pathlib.Path
        ``out``.

    Raises
    ------
    ScenarioError
        An unknown suffix, ``.mp4`` without imageio-ffmpeg, a dataset without ``position``,
        ``frames < 1``, ``fps <= 0``, ``trail < 0``.
    """
    return animate_many(ds, [out], frames=frames, fps=fps, trail=trail, dpi=dpi)[0]
