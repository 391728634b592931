"""MCAP logs (ROS 2 profile): ``formationkit export RESULT.nc --mcap FILE.mcap`` and McapLog.

Each log is read back with the ``mcap`` reader and ``mcap_ros2``'s decoder and compared
with the NetCDF result it came from: every agent's pose, its time stamps, the heading as a
yaw quaternion, the edges and the stations and targets; the Foxglove ``/scene`` topic is
there with foxglove-sdk and absent without. A user's mistake is one line on stderr, exit 2,
and leaves no file.
"""

from __future__ import annotations

import errno
import math
import os
import shutil
import struct
import sys
import tempfile

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory

from formationkit.cli.export import export_result
from formationkit.deploy.mcap_log import McapLog, foxglove_available
from formationkit.errors import FormationError, ScenarioError
from formationkit.runner import run_scenario
from formationkit.sim import load_dataset, save_dataset
from tests.test_cli import cli


@pytest.fixture(scope="module")
def results(tmp_path_factory):
    """Short runs saved as result.nc: 2D formation, a unicycle with a station, a 3D formation.

    Euler steps: a log is compared with the result it came from, whatever the method, and
    Euler's run compiles in a third less time than RK4's.
    """
    folder = tmp_path_factory.mktemp("results")
    paths = {}
    for name, duration in (("fig3.6", 2), ("fig6.4", 1), ("fig4.2", 1)):
        sets = [f"simulation.duration={duration}", "simulation.method=euler"]
        ds = run_scenario(name, None, sets).dataset
        paths[name] = save_dataset(ds, folder / f"{name}.nc")
    return paths


def read(path):
    """``(header, summary, {topic: [(log_time, publish_time, decoded or raw bytes)]})``."""
    factory, topics = DecoderFactory(), {}
    with open(path, "rb") as f:
        reader = make_reader(f)
        header, summary = reader.get_header(), reader.get_summary()
        for schema, channel, message in reader.iter_messages(log_time_order=False):
            decode = factory.decoder_for(channel.message_encoding, schema)
            value = message.data if decode is None else decode(message.data)
            topics.setdefault(channel.topic, []).append(
                (message.log_time, message.publish_time, value)
            )
    return header, summary, topics


def stamp(msg) -> float:
    return msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9


def test_every_pose_and_time_stamp_is_the_results(results, tmp_path):
    ds = load_dataset(results["fig3.6"])
    path = export_result(results["fig3.6"], tmp_path / "fig3.6.mcap")
    header, summary, topics = read(path)
    assert header.profile == "ros2"
    for channel in summary.channels.values():
        schema = summary.schemas[channel.schema_id]
        if channel.topic != "/scene":
            assert (channel.message_encoding, schema.encoding) == ("cdr", "ros2msg")
    time = ds["time"].values
    position = ds["position"].transpose("time", "agent", "axis").values
    for k, agent in enumerate(ds["agent"].values):
        messages = topics[f"/agent_{agent}/pose"]
        assert len(messages) == len(time)
        for r, (log_time, publish_time, msg) in enumerate(messages):
            assert msg.header.frame_id == "world"
            assert abs(stamp(msg) - time[r]) <= 1e-9
            assert abs(log_time * 1e-9 - time[r]) <= 1e-9 and publish_time == log_time
            p = msg.pose.position
            np.testing.assert_allclose([p.x, p.y], position[r, k], rtol=0, atol=1e-9)
            assert p.z == 0.0
            q = msg.pose.orientation
            assert (q.x, q.y, q.z, q.w) == (0.0, 0.0, 0.0, 1.0)
    assert summary.statistics.message_start_time == 0


def test_the_edges_are_a_line_list_of_the_constraint_edges(results, tmp_path):
    ds = load_dataset(results["fig3.6"])
    _, _, topics = read(export_result(results["fig3.6"], tmp_path / "e.mcap"))
    edges = [(2, 1), (3, 1), (3, 2), (4, 2), (4, 3), (5, 3), (5, 4)]  # thesis Fig. 3.5
    position = ds["position"].transpose("time", "agent", "axis").values
    messages = topics["/formation/edges"]
    assert len(messages) == ds.sizes["time"]
    assert "/world/markers" not in topics  # a formation without stations or targets
    for r in (0, len(messages) - 1):
        (marker,) = messages[r][2].markers
        assert marker.type == 5 and marker.header.frame_id == "world"  # LINE_LIST
        ends = np.array([[pt.x, pt.y] for pt in marker.points])
        want = np.concatenate([position[r, [i - 1, j - 1]] for i, j in edges])
        np.testing.assert_allclose(ends, want, rtol=0, atol=1e-9)


def test_a_heading_is_the_yaw_of_the_orientation(results, tmp_path):
    ds = load_dataset(results["fig6.4"])
    _, _, topics = read(export_result(results["fig6.4"], tmp_path / "u.mcap"))
    heading = ds["heading"].sel(agent=1).values
    assert np.ptp(heading) > 0.01  # the unicycle turns
    messages = topics["/agent_1/pose"]
    assert len(messages) == len(heading)
    for (_, _, msg), theta in zip(messages, heading, strict=True):
        q = msg.pose.orientation
        assert q.x == q.y == 0.0 and abs(math.hypot(q.z, q.w) - 1) < 1e-12
        yaw = 2 * math.atan2(q.z, q.w)
        assert abs(math.remainder(yaw - theta, 2 * math.pi)) < 1e-9
    assert "/formation/edges" not in topics  # one vehicle, no formation
    for _, _, array in topics["/world/markers"][:: len(heading) - 1]:
        spheres = {m.ns: [(p.x, p.y, p.z) for p in m.points] for m in array.markers}
        assert spheres == {"stations": [(20.0, 30.0, 0.0)], "targets": [(20.0, 30.0, 0.0)]}
        assert all(m.type == 7 for m in array.markers)  # SPHERE_LIST


def test_a_3d_result_keeps_its_z(results, tmp_path):
    ds = load_dataset(results["fig4.2"])
    assert ds.sizes["axis"] == 3
    _, _, topics = read(export_result(results["fig4.2"], tmp_path / "3d.mcap"))
    position = ds["position"].transpose("time", "agent", "axis").values
    assert np.ptp(position[..., 2]) > 0  # the motion leaves the plane
    for k in range(ds.sizes["agent"]):
        got = [[m.pose.position.x, m.pose.position.y, m.pose.position.z]
               for _, _, m in topics[f"/agent_{k + 1}/pose"]]  # fmt: skip
        np.testing.assert_allclose(got, position[:, k], rtol=0, atol=1e-9)
    (marker,) = topics["/formation/edges"][-1][2].markers
    assert len(marker.points) == 2 * ds.sizes["edge"]


@pytest.mark.skipif(not foxglove_available(), reason="needs foxglove-sdk")
def test_the_scene_topic_with_foxglove(results, tmp_path):
    ds = load_dataset(results["fig3.6"])
    _, summary, topics = read(export_result(results["fig3.6"], tmp_path / "s.mcap"))
    (channel,) = [c for c in summary.channels.values() if c.topic == "/scene"]
    schema = summary.schemas[channel.schema_id]
    assert (schema.name, schema.encoding, channel.message_encoding) == (
        "foxglove.SceneUpdate", "protobuf", "protobuf")  # fmt: skip
    scene = topics["/scene"]
    assert [t for t, _, _ in scene] == [t for t, _, _ in topics["/agent_1/pose"]]
    last = scene[-1][2]
    for word in (b"agents", b"edges", b"world", b"agent 5"):
        assert word in last
    x, y = ds["position"].isel(time=-1).sel(agent=3).values  # protobuf doubles: little-endian
    assert struct.pack("<d", x) in last and struct.pack("<d", y) in last


def hide_foxglove(monkeypatch):
    for name in [m for m in sys.modules if m == "foxglove" or m.startswith("foxglove.")]:
        monkeypatch.delitem(sys.modules, name)
    monkeypatch.setitem(sys.modules, "foxglove", None)  # import foxglove raises ImportError


def test_without_foxglove_the_file_has_the_ros2_topics_only(results, tmp_path, monkeypatch, capsys):
    hide_foxglove(monkeypatch)
    assert not foxglove_available()
    _, summary, topics = read(export_result(results["fig6.4"], tmp_path / "r.mcap"))
    assert sorted(topics) == ["/agent_1/pose", "/world/markers"]
    assert {c.message_encoding for c in summary.channels.values()} == {"cdr"}
    code, _, stderr = cli(
        monkeypatch, capsys, *export_args(results, tmp_path / "x.mcap", "--scene")
    )
    assert_refused(code, stderr, ["--scene", "foxglove-sdk"], tmp_path / "x.mcap")


def test_no_scene_and_the_humble_marker_layout(results, tmp_path):
    path = export_result(results["fig3.6"], tmp_path / "h.mcap", scene=False, ros_distro="humble")
    _, summary, topics = read(path)
    assert "/scene" not in topics
    (schema,) = [s for s in summary.schemas.values() if s.name.endswith("MarkerArray")]
    assert b"mesh_use_embedded_materials" in schema.data and b"texture" not in schema.data
    assert len(topics["/formation/edges"][0][2].markers[0].points) == 14
    jazzy = read(export_result(results["fig3.6"], tmp_path / "j.mcap", scene=False))[1]
    (schema,) = [s for s in jazzy.schemas.values() if s.name.endswith("MarkerArray")]
    assert b"sensor_msgs/CompressedImage texture" in schema.data


def test_the_log_appears_whole_or_not_at_all(tmp_path):
    path = tmp_path / "live.mcap"
    path.write_bytes(b"an earlier log")
    with pytest.raises(RuntimeError, match="vehicle lost"):
        with McapLog(path, 2, 2, [(2, 1)], stations=[[0.0, 5.0]]) as log:
            log.write(0.0, [[0, 0], [1, 0]])
            assert path.read_bytes() == b"an earlier log"  # the new log is elsewhere
            raise RuntimeError("vehicle lost")
    assert path.read_bytes() == b"an earlier log"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["live.mcap"]  # no temporary left
    with McapLog(path, [3, 7], 2, [(7, 3)]) as log:
        log.write(12.345678901, [[0, 0], [1, 0]], headings=[0.5, -2.0])
        log.write(12.345678901, [[0, 1], [1, 1]])  # a repeated time is a record too
    assert log.records == 2 and sorted(p.name for p in tmp_path.iterdir()) == ["live.mcap"]
    _, _, topics = read(path)
    first = topics["/agent_7/pose"][0][2]
    assert (first.header.stamp.sec, first.header.stamp.nanosec) == (12, 345678901)
    assert topics["/agent_3/pose"][0][0] == 12_345_678_901
    assert len(topics["/formation/edges"]) == 2


@pytest.mark.parametrize(
    ("call", "words"),
    [
        (lambda log: log.write(0.0, [[0, 0]]), ["positions", "(2, 2)"]),
        (lambda log: log.write(0.0, [[0, 0], [1, 1]], headings=[1.0]), ["headings", "(2,)"]),
        (lambda log: log.write(-1.0, [[0, 0], [1, 1]]), ["t:", "-1.0"]),
        (lambda log: log.write(float("nan"), [[0, 0], [1, 1]]), ["t:", "nan"]),
        (
            lambda log: (log.write(2.0, [[0, 0], [1, 1]]), log.write(1.0, [[0, 0], [1, 1]])),
            ["t:", "go back"],
        ),  # fmt: skip
        (lambda log: log.write(0.0, [[0, 0], [1, 1]], stations=[1, 2, 3]), ["stations"]),
    ],
)
def test_a_bad_record_is_named(tmp_path, call, words):
    with McapLog(tmp_path / "bad.mcap", 2, 2, scene=False) as log:
        with pytest.raises(FormationError) as err:
            call(log)
    message = str(err.value)
    assert "\n" not in message and all(w in message for w in words), message


@pytest.mark.parametrize(
    ("kwargs", "words"),
    [
        (dict(agents=2, dim=4), ["dim", "4"]),
        (dict(agents=0, dim=2), ["agents"]),
        (dict(agents=[1, 1], dim=2), ["agents"]),
        (dict(agents=3, dim=2, edges=[(1, 4)]), ["edges", "(1, 4)"]),
        (dict(agents=3, dim=2, ros_distro="noetic"), ["ros_distro", "noetic"]),
        (dict(agents=3, dim=2, targets=[[1, 2, 3]]), ["targets", "(M, 2)"]),
    ],
)
def test_a_bad_log_is_refused_before_any_file(tmp_path, kwargs, words):
    with pytest.raises(FormationError) as err:
        McapLog(tmp_path / "bad.mcap", **kwargs)
    assert all(w in str(err.value) for w in words), err.value
    assert not any(tmp_path.iterdir())


def export_args(results, out, *more):
    return ["export", results["fig3.6"], "--mcap", out, *more]


def assert_refused(code, stderr, words, out, before=None):
    """exit 2, one line naming ``words``, no traceback; ``out`` as it was (``before``: its
    bytes, ``None``: no file), no temporary file beside it."""
    assert code == 2, (code, stderr)
    assert len(stderr.strip().splitlines()) == 1 and "Traceback" not in stderr, stderr
    assert all(w in stderr for w in words), (words, stderr)
    assert (out.read_bytes() if out.is_file() else None) == before
    assert not [p for p in out.parent.iterdir() if p.name.endswith(".tmp")]


def test_the_cli_writes_and_replaces_with_force(results, tmp_path, monkeypatch, capsys):
    out = tmp_path / "run.mcap"
    code, stdout, stderr = cli(monkeypatch, capsys, *export_args(results, out))
    assert (code, stderr, stdout.strip()) == (0, "", str(out))
    written = out.read_bytes()
    code, _, stderr = cli(monkeypatch, capsys, *export_args(results, out))
    assert_refused(code, stderr, ["--mcap", "exists", "--force"], out, written)
    out.write_bytes(b"mine")
    assert cli(monkeypatch, capsys, *export_args(results, out, "--force", "--no-scene"))[0] == 0
    assert out.read_bytes().startswith(b"\x89MCAP")


def test_the_cli_refuses_mistakes_in_one_line(results, tmp_path, monkeypatch, capsys):
    blocker = tmp_path / "a-file"
    blocker.write_text("not a folder")
    (tmp_path / "notes.txt").write_text("no NetCDF")
    ok = tmp_path / "ok.mcap"
    cases = [
        (["export", tmp_path / "none.nc", "--mcap", ok], ["none.nc", "no such result file"]),
        (["export", tmp_path / "notes.txt", "--mcap", ok], ["notes.txt", "not a NetCDF"]),
        (export_args(results, blocker / "x.mcap"), ["--mcap", "which is a file"]),
        (export_args(results, tmp_path), ["--mcap", "is a folder"]),
        (export_args(results, tmp_path / "x.bag"), ["--mcap", ".mcap", "x.bag"]),
        (export_args(results, ok, "--ros-distro", "noetic"), ["--ros-distro", "noetic"]),
    ]
    for args, words in cases:
        code, _, stderr = cli(monkeypatch, capsys, *args)
        assert_refused(code, stderr, words, ok)
    mine = tmp_path / "mine.mcap"
    mine.write_bytes(b"mine")
    code, _, stderr = cli(monkeypatch, capsys, *export_args(results, mine))
    assert_refused(code, stderr, ["--mcap", "exists"], mine, b"mine")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a-file", "mine.mcap", "notes.txt"]


def test_a_result_is_never_overwritten_by_its_log(results, tmp_path):
    result = tmp_path / "result.mcap"
    shutil.copy(results["fig3.6"], result)
    with pytest.raises(FormationError, match="is the result being exported"):
        export_result(result, result, force=True)


def test_an_unwritable_place_is_named(results, tmp_path, monkeypatch, capsys):
    def read_only(*args, **kwargs):
        raise OSError(errno.EROFS, os.strerror(errno.EROFS))

    monkeypatch.setattr(tempfile, "mkstemp", read_only)
    out = tmp_path / "ro.mcap"
    code, _, stderr = cli(monkeypatch, capsys, *export_args(results, out))
    assert_refused(code, stderr, ["--mcap", "cannot write", "Read-only file system"], out)


def test_a_netcdf_that_is_not_a_result_is_named(tmp_path):
    import xarray as xr

    path = tmp_path / "other.nc"
    xr.Dataset({"speed": ("time", [1.0, 2.0])}).to_netcdf(path, engine="h5netcdf")
    with pytest.raises(ScenarioError, match="not a formationkit result"):
        export_result(path, tmp_path / "o.mcap")
    bad = xr.Dataset(
        {"position": (("time", "agent", "axis"), np.zeros((2, 1, 2)))},
        coords={"time": [1.0, 0.5], "agent": [1], "axis": ["x", "y"]},
    )
    bad.to_netcdf(tmp_path / "back.nc", engine="h5netcdf")
    with pytest.raises(ScenarioError) as err:
        export_result(tmp_path / "back.nc", tmp_path / "o.mcap")
    assert all(w in str(err.value) for w in ("back.nc", "time", "go back")), err.value
    assert sorted(p.name for p in tmp_path.iterdir()) == ["back.nc", "other.nc"]
