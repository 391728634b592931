"""What a law reads: one sample of the measurements, and the kinds a sensor can make.

Kept apart from :mod:`formationkit.sensing` (which makes them) so that laws and
the simulator share one small type.
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from formationkit.errors import FormationError

AGENT_KINDS = ("own_position", "own_velocity")
"""Measurement kinds with one row per agent."""
EDGE_KINDS = ("relative_position", "distance", "neighbour_velocity")
"""Measurement kinds with one row per sensing edge."""
STATION_KINDS = ("station_range", "station_range_slope")
"""Measurement kinds with one row per (agent, station) pair, agent-major: row ``a M + s``.

``station_range_slope`` is the derivative of the range along the vehicle's heading,
``dd_i/ds = (p_A - p_i)^T [cos theta_h, sin theta_h] / d_i = -cos(theta_hi)`` (6.3), (6.17):
what a range-rate sensor reads divided by the vehicle's own speed, for plants with a heading."""
KINDS = AGENT_KINDS + EDGE_KINDS + STATION_KINDS
"""Every measurement kind, in the order a reading plan lists them."""

Reads = tuple[tuple[str, "tuple[int, ...] | None"], ...]
"""A normalised reading plan: (kind, sorted rows read or ``None`` for every row), in kind order."""


def rows_of(array, index: np.ndarray):
    """``array[index]`` for a static integer index: a slice when it is a contiguous run."""
    if index.ndim == 0:
        return array[int(index)]
    run = index.ndim == 1 and index.size and index[0] >= 0
    if run and np.array_equal(index, np.arange(index[0], index[-1] + 1)):
        return array[int(index[0]) : int(index[-1]) + 1]
    return array[jnp.asarray(index, dtype=jnp.int32)]


def _static_index(index, kind: str) -> np.ndarray:
    try:
        idx = np.asarray(index)
    except (jax.errors.TracerArrayConversionError, jax.errors.ConcretizationTypeError):
        raise FormationError(
            f"measurements.take({kind!r}): the rows must be static (ints or NumPy arrays), "
            "not traced values"
        ) from None
    if idx.size and not np.issubdtype(idx.dtype, np.integer):
        raise FormationError(f"measurements.take({kind!r}): rows must be integers, got {idx.dtype}")
    return idx.astype(np.int64)


class Measurements(eqx.Module):
    """One sample of the measurements a law reads; kinds it does not read are ``None``.

    Attributes
    ----------
    own_position, own_velocity:
        ``(N, dim)`` each agent's own position / velocity.
    relative_position:
        ``(E, dim)`` ``r_ij = p_i - p_j`` for sensing edge ``e = (i, j)``.
    distance:
        ``(E,)`` ``d_ij``.
    neighbour_velocity:
        ``(E, dim)`` ``v_j`` for sensing edge ``(i, j)``.
    station_range:
        ``(N M,)`` the range ``d_i = ||p_a - p_i||`` from agent a to station i
        (row ``a M + i``, zero-based), NaN where the sample was dropped.

    When the law declares that it reads only some rows of a kind
    (:meth:`formationkit.control.Law.reads`), only those rows are measured: they
    are read with :meth:`take`, and the whole-array attribute of that kind
    refuses (it would not hold the sensor's layout).
    """

    values: dict
    partial: tuple[tuple[str, tuple[int, ...]], ...] = eqx.field(static=True)

    def __init__(self, values: dict | None = None, partial=(), **kinds):
        merged = dict(values or {})
        merged.update({k: v for k, v in kinds.items() if v is not None})
        unknown = sorted(set(merged) - set(KINDS))
        if unknown:
            raise FormationError(
                f"measurements: unknown kind {unknown[0]!r}, expected one of {KINDS}"
            )
        self.values = merged
        self.partial = tuple(partial)

    def _whole(self, kind: str):
        if kind in dict(self.partial):
            raise FormationError(
                f"measurements.{kind}: only the rows the law declared in reads() were measured; "
                f"read them with take({kind!r}, rows)"
            )
        return self.values.get(kind)

    own_position = property(lambda self: self._whole("own_position"))
    own_velocity = property(lambda self: self._whole("own_velocity"))
    relative_position = property(lambda self: self._whole("relative_position"))
    distance = property(lambda self: self._whole("distance"))
    neighbour_velocity = property(lambda self: self._whole("neighbour_velocity"))
    station_range = property(lambda self: self._whole("station_range"))

    def take(self, kind: str, rows):
        """Rows ``rows`` of measurement ``kind``, as ``array[rows]`` on the sensor's layout.

        ``rows`` are sensing-edge positions for edge kinds and zero-based agents
        for own kinds: a static int or integer array of any shape (a scalar
        gives one row). Raises FormationError at trace time for a kind that is
        not measured or a row the law did not declare in
        :meth:`formationkit.control.Law.reads`.
        """
        value = self.values.get(kind)
        if value is None:
            raise FormationError(f"measurements.take: {kind!r} is not measured")
        idx = _static_index(rows, kind)
        kept = dict(self.partial).get(kind)
        if kept is not None:
            position = {row: k for k, row in enumerate(kept)}
            missing = [int(r) for r in idx.ravel() if int(r) not in position]
            if missing:
                raise FormationError(
                    f"measurements.take: row {missing[0]} of {kind} is read but not declared in "
                    f"the law's reads() (declared rows: {list(kept)[:10]}...)"
                )
            idx = np.vectorize(position.__getitem__, otypes=[np.int64])(idx) if idx.size else idx
        return rows_of(value, idx)
