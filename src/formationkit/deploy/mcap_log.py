"""Logs that robotics tools open: a run as an MCAP file of ROS 2 messages (docs/mcap.md).

:class:`McapLog` streams a run one record at a time (a live run writes it as it goes;
``formationkit export RESULT.nc --mcap FILE.mcap`` writes a saved result through it). The
file follows MCAP's ROS 2 profile (``ros2msg`` schemas, CDR messages, ``mcap_ros2``'s
writer): ``/agent_<i>/pose`` (``geometry_msgs/msg/PoseStamped``, frame ``world``),
``/formation/edges`` and ``/world/markers`` (``visualization_msgs/msg/MarkerArray``), and,
where foxglove-sdk is importable, ``/scene`` (Foxglove ``SceneUpdate`` in its protobuf schema,
through the same MCAP writer). A record at run time ``t`` s is stamped ``t`` (ROS
``sec``/``nanosec``; MCAP ``log_time``/``publish_time`` in ns from 0). The file is written
under a temporary name beside its place and renamed onto it by :meth:`McapLog.close`: a
failed or interrupted log never leaves a half-written file under the final name.
"""

from __future__ import annotations

import math
import os
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np

from formationkit.errors import FormationError

__all__ = ["ROS_DISTROS", "McapLog", "foxglove_available"]

FRAME = "world"
ROS_DISTROS = ("humble", "iron", "jazzy", "kilted", "rolling")
"""ROS 2 distributions whose ``visualization_msgs/msg/Marker`` layout a log can take: Humble's,
or the later one (Iron on: texture and mesh-file fields added)."""
MAX_SECONDS = 2**31 - 1  # builtin_interfaces/Time.sec is an int32

_SEP = "=" * 80
_TYPES = {  # the ROS 2 interface definitions a log's schemas carry (fields only)
    "builtin_interfaces/Time": "int32 sec\nuint32 nanosec",
    "builtin_interfaces/Duration": "int32 sec\nuint32 nanosec",
    "std_msgs/Header": "builtin_interfaces/Time stamp\nstring frame_id",
    "std_msgs/ColorRGBA": "float32 r\nfloat32 g\nfloat32 b\nfloat32 a",
    "geometry_msgs/Point": "float64 x\nfloat64 y\nfloat64 z",
    "geometry_msgs/Vector3": "float64 x\nfloat64 y\nfloat64 z",
    "geometry_msgs/Quaternion": "float64 x 0\nfloat64 y 0\nfloat64 z 0\nfloat64 w 1",
    "geometry_msgs/Pose": "geometry_msgs/Point position\ngeometry_msgs/Quaternion orientation",
    "sensor_msgs/CompressedImage": "std_msgs/Header header\nstring format\nuint8[] data",
    "visualization_msgs/UVCoordinate": "float32 u\nfloat32 v",
    "visualization_msgs/MeshFile": "string filename\nuint8[] data",
}
_SHAPES = ("ARROW CUBE SPHERE CYLINDER LINE_STRIP LINE_LIST CUBE_LIST SPHERE_LIST POINTS "
           "TEXT_VIEW_FACING MESH_RESOURCE TRIANGLE_LIST").split()  # fmt: skip
_MARKER = (
    "".join(f"int32 {name}={value}\n" for value, name in enumerate(_SHAPES))
    + "int32 ADD=0\nint32 MODIFY=0\nint32 DELETE=2\nint32 DELETEALL=3\n"
    "std_msgs/Header header\nstring ns\nint32 id\nint32 type\nint32 action\n"
    "geometry_msgs/Pose pose\ngeometry_msgs/Vector3 scale\nstd_msgs/ColorRGBA color\n"
    "builtin_interfaces/Duration lifetime\nbool frame_locked\ngeometry_msgs/Point[] points\n"
    "std_msgs/ColorRGBA[] colors\n"
)
_MARKER_TAIL = {
    "humble": "string text\nstring mesh_resource\nbool mesh_use_embedded_materials",
    "jazzy": "string texture_resource\nsensor_msgs/CompressedImage texture\n"
    "visualization_msgs/UVCoordinate[] uv_coordinates\nstring text\nstring mesh_resource\n"
    "visualization_msgs/MeshFile mesh_file\nbool mesh_use_embedded_materials",
}
_COLORS = {  # RGBA of what a log draws
    "agents": (0.12, 0.47, 0.71, 1.0),
    "edges": (0.55, 0.55, 0.6, 1.0),
    "stations": (0.15, 0.15, 0.15, 1.0),
    "targets": (1.0, 0.8, 0.0, 1.0),
}


def _definition(body: str, types: Mapping[str, str]) -> str:
    """A concatenated ros2msg definition: ``body``, then each type it needs after a separator."""
    needs, bodies = [], [body]
    while bodies:
        for line in bodies.pop().splitlines():
            name = line.split()[0].removesuffix("[]")
            if name in types and name not in needs:
                needs.append(name)
                bodies.append(types[name])
    return "\n".join([body, *(f"{_SEP}\nMSG: {name}\n{types[name]}" for name in needs)])


def foxglove_available() -> bool:
    """Whether foxglove-sdk is importable, so that a log holds the ``/scene`` topic."""
    return _foxglove() is not None


def _foxglove():
    try:
        import foxglove.messages as messages
    except (ImportError, OSError):
        return None
    return messages


def _points(value, name: str, dim: int) -> np.ndarray:
    """``value`` as float64 rows of ``dim`` coordinates, the finite ones (none for ``None``)."""
    try:
        array = np.zeros((0, dim)) if value is None else np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise FormationError(f"must be numbers, got {str(value)[:60]}", field=name) from None
    if array.size == 0:
        return np.zeros((0, dim))
    if array.ndim != 2 or array.shape[1] != dim:
        raise FormationError(f"must have shape (M, {dim}), got {array.shape}", field=name)
    return array[np.isfinite(array).all(axis=1)]


def _xyz(p) -> dict:
    return {"x": float(p[0]), "y": float(p[1]), "z": float(p[2]) if len(p) > 2 else 0.0}


class McapLog:
    """A streaming MCAP writer of one run: open it, :meth:`write` each record, :meth:`close` it.

    Parameters
    ----------
    path:
        The ``.mcap`` file; written under a temporary name beside it (its folder is made),
        renamed onto it by :meth:`close`, removed by :meth:`abort` or an error in a ``with``.
    agents:
        The number N of agents (labels 1..N) or their labels: agent i logs ``/agent_<i>/pose``.
    dim:
        2 or 3: the coordinates of a position.
    edges:
        Constraint edges ``(i, j)`` of agent labels, drawn on ``/formation/edges``.
    stations, targets:
        Points ``(M, dim)`` drawn on ``/world/markers`` at every record (a record may move them).
    scene:
        Write the Foxglove ``/scene`` topic: ``None`` when foxglove-sdk is importable,
        ``True`` to require it, ``False`` for a file of ROS 2 topics only.
    ros_distro:
        Whose ``Marker`` layout to write (:data:`ROS_DISTROS`): ``humble``'s or the later one.
    metadata:
        Strings kept in the file's ``formationkit`` metadata record.
    option:
        The name of ``path`` in error messages.
    """

    def __init__(
        self,
        path: str | os.PathLike,
        agents: int | Sequence[int],
        dim: int,
        edges: Sequence[Sequence[int]] = (),
        *,
        stations=None,
        targets=None,
        scene: bool | None = None,
        ros_distro: str = "jazzy",
        metadata: Mapping[str, str] | None = None,
        option: str = "--mcap",
    ):
        if dim not in (2, 3):
            raise FormationError(f"must be 2 or 3, got {dim!r}", field="dim")
        count = isinstance(agents, (int, np.integer))
        labels = list(range(1, int(agents) + 1)) if count else list(agents)
        if not labels or len(set(labels)) < len(labels) or any(
            not isinstance(a, (int, np.integer)) or a < 0 for a in labels
        ):  # fmt: skip
            raise FormationError(
                f"must be N >= 1 or distinct labels, got {agents!r}", field="agents"
            )
        if ros_distro not in ROS_DISTROS:
            raise FormationError(
                f"must be one of {', '.join(ROS_DISTROS)}, got {ros_distro!r}", field="ros_distro"
            )
        self.agents, self.dim = [int(a) for a in labels], dim
        index = {a: k for k, a in enumerate(self.agents)}
        try:
            pairs = [[index[i], index[j]] for i, j in edges]
        except (KeyError, TypeError, ValueError):
            raise FormationError(
                f"must be pairs of the agents {self.agents}, got {list(edges)!r}", field="edges"
            ) from None
        self.edges = np.asarray(pairs, dtype=int).reshape(-1, 2)
        given = {"stations": stations, "targets": targets}
        self._static = {name: _points(value, name, dim) for name, value in given.items()}
        fox = _foxglove()
        if scene and fox is None:
            raise FormationError(
                "needs foxglove-sdk: pip install 'formationkit[foxglove]'", field="scene"
            )
        self._fox = fox if scene is None or scene else None
        self.path, self.records, self._last_ns, self._sequence = Path(path), 0, -1, 0
        self._state, self._diameter = "opening", None
        self._open(option, "humble" if ros_distro == "humble" else "jazzy", metadata or {})

    @property
    def scene(self) -> bool:
        """Whether the file holds the Foxglove ``/scene`` topic."""
        return self._fox is not None

    def _open(self, option: str, layout: str, metadata: Mapping[str, str]) -> None:
        from mcap.writer import Writer as RawWriter
        from mcap_ros2.writer import Writer

        from formationkit.atomic import atomic_target

        self._target = atomic_target(self.path)
        try:
            tmp = self._target.__enter__()
        except OSError as err:
            why = err.strerror or type(err).__name__
            raise FormationError(f"cannot write {self.path} ({why})", field=option) from None
        self._state = "open"
        try:
            self._stream = open(tmp, "wb")  # noqa: SIM115  (closed by close or abort)
            self._ros = Writer(self._stream)
            pose = _definition("std_msgs/Header header\ngeometry_msgs/Pose pose", _TYPES)
            self._pose = self._ros.register_msgdef("geometry_msgs/msg/PoseStamped", pose)
            marker = {"visualization_msgs/Marker": _MARKER + _MARKER_TAIL[layout]}
            array = _definition("visualization_msgs/Marker[] markers", {**_TYPES, **marker})
            self._markers = self._ros.register_msgdef("visualization_msgs/msg/MarkerArray", array)
            self._ros.add_metadata("formationkit", {k: str(v) for k, v in metadata.items()})
            if self._fox is not None:
                # mcap_ros2 writes through an mcap Writer (its _writer): the scene's protobuf
                # channel joins the same file through it
                self._raw = getattr(self._ros, "_writer", None)
                if not isinstance(self._raw, RawWriter):
                    raise FormationError("this mcap-ros2-support hides its writer", field="scene")
                schema = self._fox.SceneUpdate.get_schema()
                sid = self._raw.register_schema(schema.name, schema.encoding, schema.data)
                self._scene_channel = self._raw.register_channel("/scene", schema.encoding, sid)
        except BaseException:
            self.abort()
            raise

    def write(self, t: float, positions, headings=None, *, stations=None, targets=None) -> None:
        """Log one record at run time ``t`` (seconds, >= 0, not before the last record).

        ``positions`` ``(N, dim)`` in the agents' order; ``headings`` ``(N,)`` in radians
        (yaw about z) or ``None`` (identity orientations); ``stations``, ``targets``
        ``(M, dim)`` replace the static ones for this record (non-finite rows are not drawn).
        """
        if self._state != "open":
            raise FormationError(f"the log of {self.path} is {self._state}: no more records")
        n = len(self.agents)
        try:
            t = float(t)
            p = np.asarray(positions, dtype=np.float64)
            yaw = None if headings is None else np.asarray(headings, dtype=np.float64)
        except (TypeError, ValueError):
            raise FormationError(f"must be numbers, at t = {t!r}", field="positions") from None
        if not (math.isfinite(t) and 0 <= t <= MAX_SECONDS):
            raise FormationError(f"must be in [0, {MAX_SECONDS}] s, got {t!r}", field="t")
        if p.shape != (n, self.dim):
            raise FormationError(
                f"must have shape {(n, self.dim)}, got {p.shape}", field="positions"
            )
        if yaw is not None and yaw.shape != (n,):
            raise FormationError(f"must have shape ({n},), got {yaw.shape}", field="headings")
        ns = round(t * 1e9)
        if ns < self._last_ns:
            raise FormationError(
                f"must not go back: {t!r} s after {self._last_ns / 1e9!r} s", field="t"
            )
        self._last_ns = ns
        points = dict(self._static)
        for name, value in {"stations": stations, "targets": targets}.items():
            if value is not None:
                points[name] = _points(value, name, self.dim)
        sec, nanosec = divmod(ns, 1_000_000_000)
        header = {"stamp": {"sec": sec, "nanosec": nanosec}, "frame_id": FRAME}
        for k, agent in enumerate(self.agents):
            half = 0.0 if yaw is None or not math.isfinite(yaw[k]) else 0.5 * float(yaw[k])
            turn = {"x": 0.0, "y": 0.0, "z": math.sin(half), "w": math.cos(half)}
            pose = {"position": _xyz(p[k]), "orientation": turn}
            self._emit(f"/agent_{agent}/pose", self._pose, {"header": header, "pose": pose}, ns)
        size = self._size(p, points)
        if len(self.edges):
            ends = p[self.edges].reshape(-1, self.dim)
            marker = _marker("edges", _SHAPES.index("LINE_LIST"), ends, 0.25 * size, header)
            self._emit("/formation/edges", self._markers, {"markers": [marker]}, ns)
        world = [_marker(name, _SHAPES.index("SPHERE_LIST"), rows, size, header)
                 for name, rows in points.items() if len(rows)]  # fmt: skip
        if world:
            self._emit("/world/markers", self._markers, {"markers": world}, ns)
        if self._fox is not None:
            update = _scene_update(self._fox, ns, self.agents, p, self.edges, points, size)
            self._raw.add_message(self._scene_channel, ns, update, ns, self.records)
        self.records += 1

    def _size(self, p: np.ndarray, points: dict) -> float:
        """Sphere diameter in m: 2 % of the first record's extent (at least 5 cm)."""
        if self._diameter is None:
            allp = np.concatenate([p, *points.values()])
            allp = allp[np.isfinite(allp).all(axis=1)]
            self._diameter = max(0.02 * float(np.ptp(allp, axis=0).max()) if len(allp) else 0, 0.05)
        return self._diameter

    def _emit(self, topic: str, schema, message: dict, ns: int) -> None:
        self._sequence += 1
        self._ros.write_message(topic, schema, message, ns, ns, self._sequence)

    def close(self) -> Path:
        """Finish the file and rename it onto :attr:`path` (an error removes it); the path.

        Closing a closed log does nothing; closing a discarded one is refused.
        """
        if self._state == "aborted":
            raise FormationError(f"the log of {self.path} was discarded: nothing to close")
        if self._state == "open":
            try:
                self._ros.finish()
                self._stream.close()
            except BaseException:
                self.abort()
                raise
            self._state = "closed"
            self._target.__exit__(None, None, None)
        return self.path

    def abort(self) -> None:
        """Discard the log: its temporary file is removed, :attr:`path` left as it was.

        Does nothing to a closed log (its file is in place).
        """
        if self._state != "open":
            return
        self._state = "aborted"
        stream = getattr(self, "_stream", None)
        if stream is not None and not stream.closed:
            stream.close()
        discard = FormationError("log discarded")
        try:
            self._target.__exit__(FormationError, discard, None)
        except FormationError as err:
            if err is not discard:
                raise

    def __enter__(self) -> McapLog:
        return self

    def __exit__(self, kind, value, traceback) -> None:
        if kind is None:
            self.close()
        else:
            self.abort()


def _marker(name: str, kind: int, rows: np.ndarray, size: float, header: dict) -> dict:
    """A ``visualization_msgs/msg/Marker`` (as a dict) of ``rows`` in ``name``'s colour."""
    r, g, b, a = _COLORS[name]
    return {
        "header": header, "ns": name, "id": 0, "type": kind, "action": 0,
        "pose": {"orientation": {"w": 1.0}}, "scale": {"x": size, "y": size, "z": size},
        "color": {"r": r, "g": g, "b": b, "a": a}, "points": [_xyz(q) for q in rows],
    }  # fmt: skip


def _scene_update(fm, ns: int, agents, p: np.ndarray, edges, points: dict, size: float) -> bytes:
    """One record's Foxglove ``SceneUpdate``: agents, edges, stations and targets, encoded."""
    stamp, identity = fm.Timestamp(*divmod(ns, 1_000_000_000)), fm.Quaternion(w=1.0)

    def pose(q):
        return fm.Pose(position=fm.Vector3(**_xyz(q)), orientation=identity)

    def color(name):
        r, g, b, a = _COLORS[name]
        return fm.Color(r=r, g=g, b=b, a=a)

    def entity(name, **primitives):
        return fm.SceneEntity(timestamp=stamp, frame_id=FRAME, id=name, **primitives)

    def spheres(name, rows, labels, d):
        ball = [
            fm.SpherePrimitive(pose=pose(q), size=fm.Vector3(x=d, y=d, z=d), color=color(name))
            for q in rows
        ]
        text = [
            fm.TextPrimitive(
                pose=pose(q),
                billboard=True,
                font_size=12.0,
                scale_invariant=True,
                color=color(name),
                text=label,
            )
            for q, label in zip(rows, labels, strict=True)
        ]
        return entity(name, spheres=ball, texts=text)  # fmt: skip

    finite = np.isfinite(p).all(axis=1)
    labels = [f"agent {a}" for a, keep in zip(agents, finite, strict=True) if keep]
    entities = [spheres("agents", p[finite], labels, size)]
    if len(edges):
        line = fm.LinePrimitive(
            type=fm.LinePrimitiveLineType.LineList, pose=fm.Pose(orientation=identity),
            thickness=2.0, scale_invariant=True, color=color("edges"),
            points=[fm.Point3(**_xyz(q)) for q in p[edges].reshape(-1, p.shape[1])],
        )  # fmt: skip
        entities.append(entity("edges", lines=[line]))
    for name, rows in points.items():
        if len(rows):
            labels = [f"{name.removesuffix('s')} {k + 1}" for k in range(len(rows))]
            entities.append(spheres(name, rows, labels, 1.5 * size))
    return fm.SceneUpdate(entities=entities).encode()
