"""What a law reads: one sample of the measurements, and the contract of a measurement kind.

A measurement kind is a final subclass of :class:`Measurement`, registered by name
(:func:`formationkit.register_measurement`, or the entry-point group
``formationkit.measurements``, through which formationkit's own kinds in
:mod:`formationkit.kinds` are registered). It declares its rows (one per agent, per
sensing edge, or per (agent, station) pair), whether a row is a vector of the space's
dimension or one number, its units and the place it takes in a reading plan, and measures
the rows asked for from the plant state as the sensors see it. Kept apart from
:mod:`formationkit.sensing` (which composes the kinds) so that laws and the simulator share
one small type.
"""

import abc
from typing import ClassVar

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from formationkit.errors import FormationError

ROWS = ("agent", "edge", "station")
"""What a kind has one row per: an agent, a sensing edge ``(i, j)`` (measured by agent i),
or an (agent, station) pair (agent-major: row ``a M + s``)."""


class Measurement(eqx.Module):
    """Abstract base of measurement kinds (stateless: their methods are classmethods).

    A final kind declares ``name``, ``rows`` (one of :data:`ROWS`), ``vector`` (a row is
    a ``dim``-vector, else one number), ``order`` (its place in a reading plan, hence in
    the noise stream: formationkit's kinds take 0..6, a user's kind 100 or more),
    ``units``, ``long_name`` and ``needs`` (the plant state entries it reads besides the
    position, e.g. ``("heading",)``), and implements :meth:`measure`.
    """

    name: eqx.AbstractClassVar[str]
    rows: eqx.AbstractClassVar[str]
    vector: eqx.AbstractClassVar[bool]
    order: eqx.AbstractClassVar[int]
    units: eqx.AbstractClassVar[str]
    long_name: eqx.AbstractClassVar[str]
    needs: ClassVar[tuple[str, ...]] = ()
    ROWS: ClassVar[tuple[str, ...]] = ROWS

    @classmethod
    @abc.abstractmethod
    def measure(cls, t, x: dict, sensor, index):
        """The rows ``index`` (a static integer array, or ``None``: every row) at time ``t``.

        ``x`` is the plant state as the sensors see it (``position`` the point the law
        steers); ``sensor`` gives the sensing edges (``sensor.source``, ``sensor.target``:
        zero-based measuring and measured agent of each edge) and ``sensor.stations``.
        Returns ``(rows, dim)`` for a vector kind, ``(rows,)`` otherwise.
        """


def measurement_kind(name: str) -> type:
    """The registered :class:`Measurement` kind ``name``; FormationError naming the known ones."""
    from formationkit.registry import MEASUREMENTS

    return MEASUREMENTS.get(name)


def in_plan_order(names) -> tuple[str, ...]:
    """``names`` sorted as a reading plan lists them: by each kind's ``order``, then name."""
    return tuple(sorted(set(names), key=lambda k: (measurement_kind(k).order, k)))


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
        from formationkit.registry import MEASUREMENTS

        merged = dict(values or {})
        merged.update({k: v for k, v in kinds.items() if v is not None})
        unknown = sorted(set(merged) - set(MEASUREMENTS.names()))
        if unknown:
            raise FormationError(
                f"measurements: unknown kind {unknown[0]!r}, expected one of {MEASUREMENTS.names()}"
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
    station_range_slope = property(lambda self: self._whole("station_range_slope"))

    def __getitem__(self, kind: str):
        """Every row of measurement ``kind`` (any registered kind): ``y["bearing"]``."""
        if kind not in self.values:
            raise FormationError(f"measurements[{kind!r}]: {kind!r} is not measured")
        return self._whole(kind)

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
