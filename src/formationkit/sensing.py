"""What each agent measures, per edge of its sensing graph, and the noise on it.

A sensing edge ``(i, j)`` (agents numbered 1..N) means agent ``i`` measures
agent ``j``. Along it the sensor can report the relative position
``r_ij = p_i - p_j`` (thesis notation, section 3.2), the distance
``d_ij = ||r_ij||`` and the neighbour's velocity ``v_j``. Each agent may also
measure its own position (a GPS, as the thesis's leader) and its own velocity.
Edge quantities are per-edge arrays in the sensor's edge order, never dense
``(N, N)`` arrays. Noise is zero-mean Gaussian, drawn from the key given to
:meth:`Sensor.measure`; the simulator passes one key per step, so the noise is
held constant within a step (zero-order hold).
"""

from __future__ import annotations

from collections.abc import Iterable

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from formationkit.errors import FormationError
from formationkit.measurements import Measurements, Reads, in_plan_order, measurement_kind
from formationkit.noise import dropout_levels, standard_normals


def _edge_tuple(edges: Iterable, n_agents: int) -> tuple[tuple[int, int], ...]:
    out = []
    for k, edge in enumerate(edges):
        try:
            i, j = (int(v) for v in edge)
            integral = all(float(v) == int(v) for v in edge)
        except (TypeError, ValueError):
            integral = False
        if not integral or isinstance(edge, str):
            raise FormationError(
                f"sensing edges[{k}]: expected a pair of agents, got {edge!r}"
            ) from None
        for a in (i, j):
            if not 1 <= a <= n_agents:
                raise FormationError(
                    f"sensing edges[{k}]: agent {a} is not one of 1..{n_agents} in edge ({i}, {j})"
                )
        if i == j:
            raise FormationError(
                f"sensing edges[{k}]: an agent cannot sense itself, got ({i}, {j})"
            )
        out.append((i, j))
    if len(set(out)) != len(out):
        raise FormationError("sensing edges: an edge is listed twice")
    return tuple(out)


class Sensor(eqx.Module):
    """Measurements along a directed sensing graph, with optional Gaussian noise.

    Parameters
    ----------
    n_agents:
        N.
    edges:
        Sensing edges ``(i, j)``, agents numbered 1..N: agent i measures agent j.
    kinds:
        The measurement kinds to produce (names of :data:`KINDS`), as a law declares
        them; when given, the flags below are ignored.
    own_position, own_velocity, relative_position, distance, neighbour_velocity:
        Which measurements to produce (when ``kinds`` is not given).
    noise:
        Standard deviation of the Gaussian noise on each measurement kind, keyed
        by the names above (missing keys and zeros mean noise-free). Only the
        kinds with a non-zero deviation are kept in ``noise_std``.
    stations:
        A :class:`formationkit.world.Stations`: the sensor then also measures
        ``station_range``, the range from every agent to every station
        (thesis ch. 5-6), unless ``station_range=False``.
    station_range_slope:
        Also measure the derivative of each range along the agent's heading,
        ``-cos(theta_hi)`` of (6.3), (6.17) (plants with a heading state only).
    dropout:
        Probability in ``[0, 1)`` that a sample of a kind is lost, per row and
        step, keyed by kind (``station_range`` only). A lost sample reads NaN;
        the law decides what to do without it. Drawn from the same
        counter-based stream as the noise.
    """

    n_agents: int = eqx.field(static=True)
    edges: tuple[tuple[int, int], ...] = eqx.field(static=True)
    kinds: tuple[str, ...] = eqx.field(static=True)
    noise_std: dict
    stations: object = None
    dropout_level: dict = None
    """Kind -> ``Phi^-1(p)``: a step's row is lost when its standard normal falls below it."""

    def __init__(
        self,
        n_agents: int,
        edges: Iterable = (),
        *,
        kinds=None,
        own_position: bool = True,
        own_velocity: bool = False,
        relative_position: bool = True,
        distance: bool = True,
        neighbour_velocity: bool = False,
        noise: dict[str, float] | None = None,
        stations=None,
        station_range: bool | None = None,
        station_range_slope: bool = False,
        dropout: dict[str, float] | None = None,
    ):
        self.n_agents = int(n_agents)
        self.edges = _edge_tuple(edges, self.n_agents)
        if kinds is None:  # the flags: a shorthand for formationkit's own kinds
            flags = dict(
                own_position=own_position,
                own_velocity=own_velocity,
                relative_position=relative_position,
                distance=distance,
                neighbour_velocity=neighbour_velocity,
                station_range=(stations is not None) if station_range is None else station_range,
                station_range_slope=station_range_slope,
            )
            kinds = [k for k, on in flags.items() if on]
        for kind in kinds:
            try:
                cls = measurement_kind(kind)
            except FormationError as err:
                raise FormationError(err.detail, field="law.measurements") from None
            if cls.rows == "station" and stations is None:
                raise FormationError(f"{kind}: the sensor has no stations to range to")
        self.stations = stations
        self.kinds = in_plan_order(kinds)
        noise = dict(noise or {})
        for name, std in noise.items():
            try:
                measurement_kind(name)
            except FormationError as err:
                raise FormationError(err.detail, field=f"sensing.noise.{name}") from None
            try:
                ok = np.ndim(std) == 0 and bool(np.isfinite(std) and std >= 0)
            except TypeError:
                ok = False
            if not ok:
                raise FormationError(
                    f"must be a finite number >= 0, got {std!r}", field=f"sensing.noise.{name}"
                )
        unmeasured = sorted(k for k, std in noise.items() if std > 0 and k not in self.kinds)
        if unmeasured:
            raise FormationError(
                f"the sensor does not measure {unmeasured[0]}",
                field=f"sensing.noise.{unmeasured[0]}",
            )
        # Only kinds with a non-zero standard deviation carry one: which kinds are noisy is a
        # static fact of the sensor, so the compiled step of a noise-free loop draws nothing.
        self.noise_std = {
            k: jnp.asarray(float(noise[k])) for k in self.kinds if float(noise.get(k, 0.0)) > 0
        }
        self.dropout_level = dropout_levels(dropout, self.kinds)

    @property
    def source(self) -> np.ndarray:
        """Zero-based index of the measuring agent of each edge."""
        return np.array([i - 1 for i, _ in self.edges], dtype=np.int32)

    @property
    def target(self) -> np.ndarray:
        """Zero-based index of the measured agent of each edge."""
        return np.array([j - 1 for _, j in self.edges], dtype=np.int32)

    def neighbours(self, agent: int) -> tuple[int, ...]:
        """Agents (1-based) that ``agent`` measures."""
        return tuple(j for i, j in self.edges if i == agent)

    def edge_index(self, i: int, j: int) -> int:
        """Position of sensing edge ``(i, j)`` in the edge order; FormationError if absent."""
        try:
            return self.edges.index((i, j))
        except ValueError:
            raise FormationError(f"sensing edges: agent {i} does not sense agent {j}") from None

    @property
    def noisy(self) -> bool:
        """True if any kind has noise or dropouts (a static fact: the step then draws samples)."""
        return bool(self.noise_std) or bool(self.dropout_level)

    def noise_free(self) -> Sensor:
        """The same sensor with every noise standard deviation and dropout removed."""
        return eqx.tree_at(lambda s: (s.noise_std, s.dropout_level), self, ({}, {}))

    def rows(self, kind: str) -> int:
        """How many rows kind ``kind`` has: agents, sensing edges or (agent, station) pairs."""
        per = measurement_kind(kind).rows
        if per == "agent":
            return self.n_agents
        if per == "station":
            return self.n_agents * (0 if self.stations is None else self.stations.count)
        return len(self.edges)

    def measurers(self, kind: str, rows=None) -> np.ndarray:
        """Zero-based agent that measures each row ``rows`` (default: all) of ``kind``."""
        index = np.arange(self.rows(kind)) if rows is None else np.asarray(rows, dtype=np.int64)
        per = measurement_kind(kind).rows
        if per == "agent":
            return index
        if per == "station":
            return index // self.stations.count
        return self.source[index]

    def plan(self, reads: dict | None = None) -> Reads:
        """Normalise a law's declared reads (:meth:`formationkit.control.Law.reads`).

        ``reads`` maps kinds to the rows read (sensing-edge positions, or
        zero-based agents for own kinds; ``None``: every row); kinds left out
        are not measured. ``None`` reads every row of every enabled kind.
        Returns ``((kind, sorted rows or None), ...)`` in kind order; rows that
        cover every row become ``None``. FormationError names the kind of a
        kind the sensor does not measure or a row out of range.
        """
        if reads is None:
            return tuple((kind, None) for kind in self.kinds)
        for kind in reads:
            try:
                measurement_kind(kind)
            except FormationError as err:
                raise FormationError(err.detail, field=f"reads.{kind}") from None
        out = []
        for kind in in_plan_order(reads):
            if kind not in self.kinds:
                raise FormationError(f"reads.{kind}: the sensor does not measure {kind}")
            limit = self.rows(kind)
            if reads[kind] is None:
                out.append((kind, None))
                continue
            rows = np.unique(np.asarray(reads[kind], dtype=np.int64).ravel())
            if rows.size and (rows[0] < 0 or rows[-1] >= limit):
                bad = int(rows[0] if rows[0] < 0 else rows[-1])
                raise FormationError(f"reads.{kind}: row {bad} is not one of 0..{limit - 1}")
            full = rows.size == limit
            out.append((kind, None if full else tuple(int(r) for r in rows)))
        return tuple(out)

    def noise_shapes(self, dim: int, plan: Reads | None = None) -> dict[str, tuple[int, ...]]:
        """Shape of each sample ``plan`` reads, for ``dim``-D positions.

        Keys are the noisy kinds, then ``"<kind>.dropout"`` for kinds with dropouts
        (one standard normal per row, compared with :attr:`dropout_level`).
        """
        plan = dict(self.plan() if plan is None else plan)
        shapes = {}
        for name in self.noise_std:
            if name in plan:
                n_rows = self.rows(name) if plan[name] is None else len(plan[name])
                vector = measurement_kind(name).vector
                shapes[name] = (n_rows, dim) if vector else (n_rows,)
        for name in self.dropout_level:
            if name in plan:
                n_rows = self.rows(name) if plan[name] is None else len(plan[name])
                shapes[f"{name}.dropout"] = (n_rows,)
        return shapes

    def noise_of_steps(self, key, steps, dim: int, plan: Reads | None = None) -> dict:
        """The noise of the simulator's steps ``steps``: kind -> ``(len(steps), *shape)``.

        Step ``k``'s sample is a function of the key and ``k`` alone: standard
        normals from the Threefry-2x32 hash of ``key`` with the counters
        ``(k, j)``, ``j = 0, 1, ...`` (two samples a counter), cut into the noisy
        kinds ``plan`` reads in kind order and scaled by their standard
        deviations. So drawing many steps in one call, as the simulator does,
        gives the samples of drawing them one by one, whatever the record
        interval. Samples are float32 normals (24 bits, tails to abs(z) ~ 5.4)
        added in float64. ``{}`` when no kind read is noisy.
        """
        if not self.noise_shapes(dim, plan):
            return {}
        steps = jnp.asarray(steps)
        return self.scale_noise(self.standard_noise(key, steps, dim, plan), dim, plan)

    def noise_size(self, dim: int, plan: Reads | None = None) -> int:
        """Samples a step draws: the noisy entries ``plan`` reads."""
        shapes = self.noise_shapes(dim, plan).values()
        return sum(int(np.prod(shape, dtype=int)) for shape in shapes)

    def standard_noise(self, key, steps, dim: int, plan: Reads | None = None):
        """The float32 standard normals of :meth:`noise_of_steps`, ``(*steps.shape, size)``."""
        return standard_normals(key, steps, self.noise_size(dim, plan))

    def scale_noise(self, z, dim: int, plan: Reads | None = None) -> dict:
        """Standard normals ``(..., size)`` cut into the noisy kinds and scaled, in float64."""
        shapes = self.noise_shapes(dim, plan)
        sizes = [int(np.prod(shape, dtype=int)) for shape in shapes.values()]
        offsets = np.cumsum([0, *sizes])
        z = jnp.asarray(z).astype(jnp.float64)
        lead = z.shape[:-1]
        out = {}
        for (name, shape), a, b in zip(shapes.items(), offsets[:-1], offsets[1:], strict=True):
            sample = z[..., a:b].reshape(*lead, *shape)
            kind, _, dropout = name.partition(".")
            if dropout:  # a lost sample: its normal falls below Phi^-1(p)
                out[name] = sample < self.dropout_level[kind]
            else:
                out[name] = self.noise_std[name] * sample
        return out

    def draw_noise(self, key, dim: int, plan: Reads | None = None) -> dict[str, jax.Array]:
        """One sample of the noise on every noisy entry read: :meth:`noise_of_steps` of step 0.

        Only the rows ``plan`` reads (default: every row) get a sample; ``{}``
        comes back when none is noisy. The simulator holds a step's sample
        through the step's stages (zero-order hold).
        """
        noise = self.noise_of_steps(key, jnp.zeros((1,), jnp.uint32), dim, plan)
        return {name: value[0] for name, value in noise.items()}

    def observe(self, t, x: dict, noise: dict | None = None, plan: Reads | None = None):
        """The measurements ``plan`` reads (default: all) of plant state ``x``, plus ``noise``.

        ``noise`` maps noisy kinds to samples of :meth:`draw_noise` drawn with
        the same plan (``None`` or ``{}``: noise-free). Rows a plan leaves out are
        not computed: the result holds only the rows read (:meth:`Measurements.take`).
        """
        plan = self.plan() if plan is None else plan
        out: dict[str, jax.Array] = {}
        for kind, rows in plan:
            index = None if rows is None else np.asarray(rows, dtype=np.int64)
            out[kind] = measurement_kind(kind).measure(t, x, self, index)
        for name, sample in (noise or {}).items():
            kind, _, dropout = name.partition(".")
            if not dropout:
                out[kind] = out[kind] + sample
        for name, lost in (noise or {}).items():
            kind, _, dropout = name.partition(".")
            if dropout:
                out[kind] = jnp.where(lost, jnp.nan, out[kind])
        partial = tuple((kind, rows) for kind, rows in plan if rows is not None)
        return Measurements(out, partial)

    def measure(self, t, x: dict, key, plan: Reads | None = None) -> Measurements:
        """Sample the measurements ``plan`` reads (default: all) of plant state ``x`` at time ``t``.

        The noise comes from ``key`` (:meth:`draw_noise`); a noise-free sensor ignores it.
        """
        noise = self.draw_noise(key, x["position"].shape[-1], plan)
        return self.observe(t, x, noise, plan)
