"""Figures of results: the only package that imports matplotlib (lazily, Agg backend)."""

from formationkit.plotting.figures import (
    FIGURES,
    load_pyplot,
    plot_distance_error,
    plot_paths,
    plot_zeta,
    save_figure,
)
from formationkit.plotting.range_capture import CAPTURE_FIGURES
from formationkit.plotting.stations import STATION_FIGURES

FIGURES.update(STATION_FIGURES)
FIGURES.update(CAPTURE_FIGURES)

__all__ = [
    "FIGURES",
    "load_pyplot",
    "plot_distance_error",
    "plot_paths",
    "plot_zeta",
    "save_figure",
]
