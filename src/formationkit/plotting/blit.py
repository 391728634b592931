"""Blitting: a figure's static parts drawn once, only its moving artists drawn each frame.

A full ``fig.canvas.draw()`` of an animation frame repaints the axes, ticks, labels, grid,
title and legend, which do not change; :class:`Blitter` draws them once (the background),
then for each frame puts the background back and draws the moving artists over it in the
order a full draw paints them, so a frame's pixels are those of a full draw (the tests
compare them).
"""

from __future__ import annotations

import numpy as np


class Blitter:
    """The pixels of ``fig`` with only the ``moving`` artists redrawn at each :meth:`pixels`.

    Parameters
    ----------
    fig:
        A figure on an Agg canvas (``copy_from_bbox``, ``restore_region``, ``buffer_rgba``).
    ax:
        Its axes (2D, or 3D with ``name == "3d"``), holding the moving artists but those of
        the figure itself (such as a ``fig.text``).
    moving:
        The artists that change from frame to frame. Nothing else may change after the
        first :meth:`pixels` (or call :meth:`forget` after a change).

    The spines of a 2D ``ax`` are drawn with the moving artists: a full draw paints them over
    the axes' lines and collections (zorder 2.5). Everything else that a full draw paints
    after a moving artist must not overlap it: here the figure's legend and the axes'
    title, outside the axes.
    """

    def __init__(self, fig, ax, moving) -> None:
        self.fig, self.ax = fig, ax
        moving = list(moving)
        self.three = ax.name == "3d"
        spines = [] if self.three else [s for s in ax.spines.values() if s.get_visible()]
        in_ax = {id(a) for a in moving if a.axes is ax} | {id(s) for s in spines}
        # a full draw's order: the axes' children by zorder (a stable sort of get_children),
        # then the figure's, by zorder; the axes come first (zorder 0, below the figure's text)
        self.over_ax = [a for a in ax.get_children() if id(a) in in_ax]
        self.over_fig = sorted(
            (a for a in fig.get_children() if any(a is m for m in moving)),
            key=lambda a: a.get_zorder(),
        )
        self.hidden = self.over_ax + self.over_fig
        self._background = None

    def forget(self) -> None:
        """Drop the background: the next :meth:`pixels` draws the whole figure again."""
        self._background = None

    def _draw_background(self) -> None:
        canvas = self.fig.canvas
        shown = [a.get_visible() for a in self.hidden]
        try:
            for artist in self.hidden:
                artist.set_visible(False)
            canvas.draw()
        finally:
            for artist, visible in zip(self.hidden, shown, strict=True):
                artist.set_visible(visible)
        self._background = (canvas.get_width_height(), canvas.copy_from_bbox(self.fig.bbox))

    def _axes_order(self) -> list:
        order = sorted(self.over_ax, key=lambda a: a.get_zorder())
        if not self.three:
            return order
        # Axes3D.draw projects its collections and patches; with computed_zorder (the
        # default) it draws them far to near (a stable sort of its children), above the rest
        from matplotlib.collections import Collection
        from matplotlib.patches import Patch

        projected = [a for a in order if isinstance(a, (Collection, Patch))]
        depth = {id(a): a.do_3d_projection() for a in projected}
        if not self.ax.computed_zorder:
            return order
        flat = [a for a in order if id(a) not in depth]
        deep = [a for a in self.over_ax if id(a) in depth]
        return flat + sorted(deep, key=lambda a: depth[id(a)], reverse=True)

    def pixels(self) -> np.ndarray:
        """The figure drawn now: a new ``(height, width, 4)`` uint8 RGBA array."""
        canvas = self.fig.canvas
        if self._background is None or self._background[0] != canvas.get_width_height():
            self._draw_background()
        canvas.restore_region(self._background[1])
        renderer = canvas.get_renderer()
        for artist in self._axes_order() + self.over_fig:
            if artist.get_visible():
                artist.draw(renderer)
        return np.array(canvas.buffer_rgba(), dtype=np.uint8, copy=True)
