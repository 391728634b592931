"""formationkit's measurement kinds, registered by its entry points as a plugin's would be.

Along a sensing edge ``(i, j)`` (agent i measures agent j, thesis section 3.2) the relative
position ``r_ij = p_i - p_j``, the distance ``d_ij = ||r_ij||`` and the neighbour's velocity
``v_j``; per agent its own position (a GPS, as the thesis's leader) and velocity; per
(agent, station) pair the range to the station (chapters 5-6) and the range's slope along
the vehicle's heading, ``-cos(theta_hi)`` of (6.3), (6.17), what a range-rate sensor reads
divided by the vehicle's own speed.
"""

from __future__ import annotations

import jax.numpy as jnp

from formationkit.errors import FormationError
from formationkit.measurements import Measurement, rows_of


def _rows(value, index):
    return value if index is None else rows_of(value, index)


def _edges(sensor, index):
    """Zero-based (measuring, measured) agents of the edges ``index`` (``None``: all)."""
    src, dst = sensor.source, sensor.target
    return (src, dst) if index is None else (src[index], dst[index])


def _velocity(x: dict, kind: str):
    velocity = x.get("velocity")
    if velocity is None:
        raise FormationError(
            f"the law measures {kind}, but the plant has no velocity state", field="plant.model"
        )
    return velocity


class OwnPosition(Measurement):
    """Each agent's own position p_i (a GPS), ``(N, dim)``."""

    name = "own_position"
    rows = "agent"
    vector = True
    order = 0
    units = "m"
    long_name = "own position p_i"

    @classmethod
    def measure(cls, t, x, sensor, index):
        return _rows(x["position"], index)


class OwnVelocity(Measurement):
    """Each agent's own velocity v_i, ``(N, dim)``."""

    name = "own_velocity"
    rows = "agent"
    vector = True
    order = 1
    units = "m/s"
    long_name = "own velocity v_i"
    needs = ("velocity",)

    @classmethod
    def measure(cls, t, x, sensor, index):
        return _rows(_velocity(x, cls.name), index)


class RelativePosition(Measurement):
    """``r_ij = p_i - p_j`` along each sensing edge (i, j), ``(E, dim)``."""

    name = "relative_position"
    rows = "edge"
    vector = True
    order = 2
    units = "m"
    long_name = "relative position r_ij = p_i - p_j"

    @classmethod
    def measure(cls, t, x, sensor, index):
        s, d = _edges(sensor, index)
        return rows_of(x["position"], s) - rows_of(x["position"], d)  # r_ij = p_i - p_j


class Distance(Measurement):
    """``d_ij = ||p_i - p_j||`` along each sensing edge, ``(E,)``."""

    name = "distance"
    rows = "edge"
    vector = False
    order = 3
    units = "m"
    long_name = "distance d_ij"

    @classmethod
    def measure(cls, t, x, sensor, index):
        return jnp.linalg.norm(RelativePosition.measure(t, x, sensor, index), axis=-1)


class NeighbourVelocity(Measurement):
    """The measured agent's velocity v_j along each sensing edge (i, j), ``(E, dim)``."""

    name = "neighbour_velocity"
    rows = "edge"
    vector = True
    order = 4
    units = "m/s"
    long_name = "neighbour velocity v_j"
    needs = ("velocity",)

    @classmethod
    def measure(cls, t, x, sensor, index):
        return rows_of(_velocity(x, cls.name), _edges(sensor, index)[1])


class StationRange(Measurement):
    """The range ``d_i = ||p_a - p_i||`` from agent a to station i, row ``a M + i``."""

    name = "station_range"
    rows = "station"
    vector = False
    order = 5
    units = "m"
    long_name = "range d_i from a vehicle to a station (5.10)"

    @classmethod
    def measure(cls, t, x, sensor, index):
        return _rows(sensor.stations.ranges(t, x["position"]).reshape(-1), index)


class StationRangeSlope(Measurement):
    """``dd_i/ds = -cos(theta_hi)`` (6.3), (6.17): the range's slope along the heading."""

    name = "station_range_slope"
    rows = "station"
    vector = False
    order = 6
    units = "1"
    long_name = "slope -cos(theta_hi) of the range along the heading (6.3), (6.17)"
    needs = ("heading",)

    @classmethod
    def measure(cls, t, x, sensor, index):
        if "heading" not in x:
            raise FormationError(
                "the law measures station_range_slope, but the plant has no heading to "
                "measure along",
                field="plant.model",
            )
        slopes = sensor.stations.range_slopes(t, x["position"], x["heading"])
        return _rows(slopes.reshape(-1), index)
