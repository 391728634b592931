"""Animations of a result: the artists' data at a frame, the written GIF and MP4, real results,
and the command line's refusals of bad input."""

from __future__ import annotations

import sys

import imageio_ffmpeg
import numpy as np
import pytest
import xarray as xr
from PIL import Image

from formationkit.errors import FormationError
from formationkit.plotting import animate as animate_module
from formationkit.plotting.animate import (
    EDGE_ALPHA,
    EDGE_DIM_RELATIVE,
    FIGSIZE,
    MAX_TRAIL_POINTS,
    AnimationScene,
    animate,
    animate_many,
    animation_formats,
)
from formationkit.plotting.video import (
    gif_indices,
    gif_palette,
    gif_sink,
    mp4_sink,
    rgba_frame,
)
from formationkit.runner import run_scenario
from formationkit.sim.trajectory import save_dataset
from tests.test_cli import assert_refused, cli


def chain(n: int, records: int = 41, dim: int = 2, duration: float = 4.0) -> xr.Dataset:
    """A chain formation (agent i+1 follows agent i) moving and wobbling; edge "2-1" has a
    distance error of half its length, edge "3-2" of 0.1 of its length, the others none."""
    t = np.linspace(0.0, duration, records)
    base = np.zeros((n, dim))
    base[:, 0] = np.arange(n)
    drift = np.zeros((records, dim))
    drift[:, 0], drift[:, 1] = 0.5 * t, 0.25 * t
    if dim == 3:
        drift[:, 2] = 0.1 * t
    wobble = 0.2 * np.sin(t[:, None, None] + np.arange(n)[None, :, None] + np.arange(dim))
    pos = base[None] + drift[:, None, :] + wobble
    length = np.linalg.norm(pos[:, 1:] - pos[:, :-1], axis=2)
    error = np.zeros((records, n - 1))
    error[:, 0] = 0.5 * length[:, 0]
    if n > 2:
        error[:, 1] = -0.1 * length[:, 1]
    return xr.Dataset(
        {
            "position": (("time", "agent", "axis"), pos),
            "distance_error": (("time", "edge"), error),
            "tracking_error": (("time", "tracked_agent"), np.zeros((records, 1))),
        },
        coords={
            "time": t,
            "agent": np.arange(1, n + 1),
            "axis": list("xyz"[:dim]),
            "edge": [f"{i + 1}-{i}" for i in range(1, n)],
            "tracked_agent": [1],
        },
        attrs={"scenario_name": "chain"},
    )


def frames_of(path) -> list[np.ndarray]:
    with Image.open(path) as im:
        out = []
        for k in range(im.n_frames):
            im.seek(k)
            out.append(np.asarray(im.convert("RGB")))
        return out


def offsets(scene: AnimationScene, role: str) -> np.ndarray:
    artist = scene.artists[role]
    if scene.dim == 3:
        return np.column_stack(artist._offsets3d)
    return np.asarray(artist.get_offsets())


def segments(scene: AnimationScene, role: str) -> list[np.ndarray]:
    artist = scene.artists[role]
    segs = artist._segments3d if scene.dim == 3 else artist.get_segments()
    return [np.asarray(s) for s in segs]


# ---------------------------------------------------------------- the files written


def test_gif_has_the_frames_and_size_requested(tmp_path):
    path = animate(chain(5), tmp_path / "a.gif", frames=12, fps=10, dpi=50)
    assert path == tmp_path / "a.gif"
    frames = frames_of(path)
    assert len(frames) == 12
    width, height = round(FIGSIZE[0] * 50), round(FIGSIZE[1] * 50)
    assert frames[0].shape == (height, width, 3)
    assert np.abs(frames[0].astype(int) - frames[-1].astype(int)).sum() > 1000
    assert [p.name for p in tmp_path.iterdir()] == ["a.gif"]  # no temporary left


def test_frames_are_capped_by_the_records_and_spread_evenly():
    scene = AnimationScene(chain(4, records=21), frames=500)
    try:
        assert scene.records.tolist() == list(range(21))
    finally:
        scene.close()
    for frames, records in ((5, [0, 5, 10, 15, 20]), (4, [0, 7, 13, 20]), (1, [20])):
        scene = AnimationScene(chain(4, records=21), frames=frames)
        try:
            assert scene.records.tolist() == records
        finally:
            scene.close()


def test_mp4_has_the_frames_requested(tmp_path):
    path = animate(chain(5), tmp_path / "a.mp4", frames=15, fps=10, dpi=40)
    count, seconds = imageio_ffmpeg.count_frames_and_secs(str(path))
    assert count == 15
    assert seconds == pytest.approx(1.5, abs=0.11)
    assert [p.name for p in tmp_path.iterdir()] == ["a.mp4"]


def test_a_failed_write_leaves_nothing_and_keeps_the_old_file(tmp_path, monkeypatch):
    render = AnimationScene.render

    def boom(self, k):  # the second frame fails, after one was written
        if k:
            raise RuntimeError("disk on fire")
        return render(self, k)

    monkeypatch.setattr(AnimationScene, "render", boom)
    with pytest.raises(RuntimeError, match="disk on fire"):
        animate(chain(5), tmp_path / "new.gif", frames=3)
    assert list(tmp_path.iterdir()) == []
    (tmp_path / "old.gif").write_bytes(b"previous animation")
    with pytest.raises(RuntimeError):
        animate(chain(5), tmp_path / "old.gif", frames=3)
    assert (tmp_path / "old.gif").read_bytes() == b"previous animation"
    assert [p.name for p in tmp_path.iterdir()] == ["old.gif"]


# ---------------------------------------------------------------- the artists at a frame


def test_scene_artists_hold_the_positions_of_the_frame():
    ds = chain(6, records=81, duration=8.0)
    pos = ds["position"].values
    t = ds["time"].values
    scene = AnimationScene(ds, frames=10, trail=1.5)
    try:
        k = 7
        scene.set_frame(k)
        r = int(scene.records[k])
        assert r == round(7 * 80 / 9)
        np.testing.assert_allclose(offsets(scene, "agents"), pos[r])
        np.testing.assert_allclose(offsets(scene, "tracked"), pos[r, [0]])
        # edge "i-j": one segment from agent i to agent j
        edges = segments(scene, "edges")
        assert len(edges) == 5
        for e, seg in enumerate(edges):
            np.testing.assert_allclose(seg, [pos[r, e + 1], pos[r, e]])
        alpha = scene.artists["edges"].get_colors()[:, 3]
        assert alpha[0] == pytest.approx(EDGE_ALPHA[0])  # error 0.5 * length: dimmest
        low, high = EDGE_ALPHA
        level = 0.1 / EDGE_DIM_RELATIVE
        assert alpha[1] == pytest.approx(high - (high - low) * level)  # 0.1 * length
        np.testing.assert_allclose(alpha[2:], high)  # no error
        assert alpha[0] < alpha[1] < alpha[2]
        # trails: each agent's polyline spans exactly the records in [t - 1.5, t]
        window = np.flatnonzero((t >= t[r] - 1.5 - 1e-9) & (t <= t[r]))
        assert len(window) == 16
        trails = segments(scene, "trails")
        assert len(trails) == 6
        for a, seg in enumerate(trails):
            np.testing.assert_allclose(seg, pos[window, a])
        assert scene.artists["time"].get_text() == f"t = {t[r]:.1f} s"
    finally:
        scene.close()


def test_trail_defaults_to_a_quarter_of_the_run_and_clips_at_the_start():
    ds = chain(3, records=81, duration=8.0)
    scene = AnimationScene(ds, frames=81)
    try:
        assert scene.trail == pytest.approx(2.0)
        assert scene.trail_records(80).tolist() == list(range(60, 81))
        assert scene.trail_records(5).tolist() == list(range(0, 6))
        scene.set_frame(3)
        assert all(len(s) == 4 for s in segments(scene, "trails"))
    finally:
        scene.close()


def test_a_long_trail_is_subsampled_but_keeps_its_ends():
    ds = chain(3, records=1001, duration=10.0)
    pos = ds["position"].values
    scene = AnimationScene(ds, frames=2, trail=8.0)
    try:
        scene.set_frame(1)
        idx = scene.trail_records(1000)
        assert len(idx) == MAX_TRAIL_POINTS
        assert idx[0] == 200 and idx[-1] == 1000
        assert np.all(np.diff(idx) > 0)
        seg = segments(scene, "trails")[2]
        np.testing.assert_allclose(seg[[0, -1]], pos[[200, 1000], 2])
    finally:
        scene.close()


def test_3d_result_is_drawn_in_3d():
    ds = chain(4, dim=3)
    pos = ds["position"].values
    scene = AnimationScene(ds, frames=5)
    try:
        assert scene.ax.name == "3d"
        scene.set_frame(3)
        r = int(scene.records[3])
        np.testing.assert_allclose(offsets(scene, "agents"), pos[r])
        np.testing.assert_allclose(segments(scene, "edges")[2], [pos[r, 3], pos[r, 2]])
        lo, hi = pos.reshape(-1, 3).min(0), pos.reshape(-1, 3).max(0)
        assert scene.ax.get_zlim()[0] < lo[2] and scene.ax.get_zlim()[1] > hi[2]
    finally:
        scene.close()


def test_axis_limits_cover_the_whole_run_with_equal_aspect():
    ds = chain(5)
    pos = ds["position"].values.reshape(-1, 2)
    scene = AnimationScene(ds, frames=3)
    try:
        (x0, x1), (y0, y1) = scene.ax.get_xlim(), scene.ax.get_ylim()
        assert x0 < pos[:, 0].min() and x1 > pos[:, 0].max()
        assert y0 < pos[:, 1].min() and y1 > pos[:, 1].max()
        assert x1 - x0 < 1.2 * np.ptp(pos[:, 0]) + 1.0  # tight, not autoscaled from zero
        assert scene.ax.get_aspect() == 1.0
        scene.set_frame(2)
        assert (scene.ax.get_xlim(), scene.ax.get_ylim()) == ((x0, x1), (y0, y1))
    finally:
        scene.close()


def test_artist_count_does_not_grow_with_the_agents(tmp_path):
    counts = []
    for n in (5, 1000):
        scene = AnimationScene(chain(n), frames=4)
        try:
            scene.set_frame(2)
            counts.append((len(scene.ax.get_children()), len(scene.fig.get_children())))
            assert len(offsets(scene, "agents")) == n
            assert len(segments(scene, "edges")) == n - 1
        finally:
            scene.close()
    assert counts[0] == counts[1]
    path = animate(chain(1000), tmp_path / "big.gif", frames=20, dpi=40)
    assert len(frames_of(path)) == 20


# ---------------------------------------------------------------- real results


def test_regulation_result_through_the_command_line(monkeypatch, capsys, tmp_path):
    run_scenario("fig3.6", tmp_path / "run", ["simulation.duration=2"])
    out = tmp_path / "fig36.gif"
    code, stdout, stderr = cli(
        monkeypatch, capsys, "animate", tmp_path / "run" / "result.nc", "--out", out,
        "--frames", "8", "--fps", "5", "--trail", "0.5",
    )  # fmt: skip
    assert code == 0, stderr
    assert stdout.strip() == str(out)
    assert len(frames_of(out)) == 8


def test_station_keeping_result_draws_targets_and_stations(tmp_path):
    # Euler steps: the scene draws the result it is given (a run that compiles faster than RK4)
    ds = run_scenario("fig5.4", None, ["simulation.duration=2", "simulation.method=euler"]).dataset
    scene = AnimationScene(ds, frames=6)
    try:
        k = 4
        scene.set_frame(k)
        r = int(scene.records[k])
        np.testing.assert_allclose(
            offsets(scene, "target"), ds["target"].transpose("time", "agent", "axis")[r]
        )
        stations = ds["station_position"].transpose("time", "station", "axis")[r].values
        np.testing.assert_allclose(offsets(scene, "stations"), stations)
        assert scene.artists["stations"].get_paths()[0] is not None
        lo = np.nanmin(stations, axis=0)
        assert scene.ax.get_xlim()[0] < lo[0] and scene.ax.get_ylim()[0] < lo[1]
    finally:
        scene.close()
    assert len(frames_of(animate(ds, tmp_path / "fig54.gif", frames=6, dpi=40))) == 6


def test_adaptive_3d_result_animates(tmp_path):
    ds = run_scenario("fig4.2", None, ["simulation.duration=2", "simulation.method=euler"]).dataset
    assert ds.sizes["axis"] == 3
    path = animate(ds, tmp_path / "fig42.mp4", frames=10, dpi=40)
    assert imageio_ffmpeg.count_frames_and_secs(str(path))[0] == 10
    scene = AnimationScene(ds, frames=10)
    try:
        assert scene.ax.name == "3d"
        tracked = [int(a) for a in ds["tracked_agent"].values]
        assert len(offsets(scene, "tracked")) == len(tracked)
    finally:
        scene.close()


# ---------------------------------------------------------------- bad input


@pytest.mark.parametrize(
    "out, kwargs, words",
    [
        ("a.png", {}, ["--out", "a.png", ".gif or .mp4"]),
        ("a.gif", {"frames": 0}, ["--frames", "0"]),
        ("a.gif", {"fps": 0}, ["--fps", "0"]),
        ("a.gif", {"fps": -2.5}, ["--fps", "-2.5"]),
        ("a.gif", {"trail": -1.0}, ["--trail", "-1.0"]),
        ("a.gif", {"trail": float("nan")}, ["--trail", "nan"]),
    ],
)
def test_bad_options_are_refused(tmp_path, out, kwargs, words):
    with pytest.raises(FormationError) as err:
        animate(chain(3), tmp_path / out, **kwargs)
    message = str(err.value)
    assert "\n" not in message
    for word in words:
        assert word in message
    assert list(tmp_path.iterdir()) == []


def test_a_dataset_without_positions_is_refused(tmp_path):
    ds = chain(3).drop_vars("position")
    with pytest.raises(FormationError, match="position"):
        animate(ds, tmp_path / "a.gif")
    assert list(tmp_path.iterdir()) == []


def test_mp4_without_imageio_ffmpeg_says_how_to_install_it(tmp_path, monkeypatch):
    assert animation_formats() == ("gif", "mp4")
    monkeypatch.setitem(sys.modules, "imageio_ffmpeg", None)  # import fails
    assert animation_formats() == ("gif",)
    with pytest.raises(FormationError, match="pip install imageio-ffmpeg"):
        animate_module.animate(chain(3), tmp_path / "a.mp4")
    assert list(tmp_path.iterdir()) == []
    assert animate(chain(3), tmp_path / "a.gif", frames=2).exists()  # GIF still works


@pytest.fixture
def result_file(tmp_path):
    return save_dataset(chain(3, records=11), tmp_path / "result.nc")


@pytest.mark.parametrize(
    "case, words",
    [
        ("unknown-suffix", ["--out", ".gif or .mp4"]),
        ("missing-file", ["missing.nc", "no such file"]),
        ("not-netcdf", ["notes.nc", "not a NetCDF"]),
        ("not-a-result", ["other.nc", "position"]),
        ("bad-frames", ["--frames", "0"]),
        ("bad-trail", ["--trail", "-3"]),
    ],
)
def test_command_line_refuses_bad_input(monkeypatch, capsys, tmp_path, result_file, case, words):
    out = tmp_path / "anim.gif"
    args = [result_file, "--out", out]
    if case == "unknown-suffix":
        out = tmp_path / "anim.avi"
        args = [result_file, "--out", out]
    elif case == "missing-file":
        args[0] = tmp_path / "missing.nc"
    elif case == "not-netcdf":
        args[0] = tmp_path / "notes.nc"
        args[0].write_text("not a netcdf file\n")
    elif case == "not-a-result":
        args[0] = tmp_path / "other.nc"
        xr.Dataset({"foo": ("x", np.arange(3.0))}).to_netcdf(args[0], engine="h5netcdf")
    elif case == "bad-frames":
        args += ["--frames", "0"]
    elif case == "bad-trail":
        args += ["--trail", "-3"]
    before = sorted(tmp_path.iterdir())
    code, _, stderr = cli(monkeypatch, capsys, "animate", *args)
    assert_refused(code, stderr, words, out)
    assert sorted(tmp_path.iterdir()) == before


def test_animate_many_draws_once_for_a_gif_and_an_mp4(tmp_path, monkeypatch):
    drawn = []
    render = AnimationScene.render
    monkeypatch.setattr(
        AnimationScene, "render", lambda self, k: drawn.append(k) or render(self, k)
    )
    gif, mp4 = animate_many(chain(5), [tmp_path / "a.gif", tmp_path / "a.mp4"], frames=9, fps=10)
    assert drawn == list(range(9))  # each frame drawn once for both files
    assert len(frames_of(gif)) == 9
    assert imageio_ffmpeg.count_frames_and_secs(str(mp4))[0] == 9
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.gif", "a.mp4"]


def test_a_failure_midway_leaves_neither_file(tmp_path, monkeypatch):
    render = AnimationScene.render
    monkeypatch.setattr(
        AnimationScene, "render", lambda self, k: render(self, k) if k < 2 else 1 / 0
    )
    with pytest.raises(ZeroDivisionError):
        animate_many(chain(5), [tmp_path / "a.gif", tmp_path / "a.mp4"], frames=5)
    assert list(tmp_path.iterdir()) == []


# ---------------------------------------------------------------- fast drawing and encoding


def full_redraw(scene: AnimationScene, k: int) -> np.ndarray:
    """Frame ``k`` as a full ``fig.canvas.draw()`` paints it (the reference of blitting)."""
    scene.set_frame(k)
    scene.fig.canvas.draw()
    return np.asarray(scene.fig.canvas.buffer_rgba())[..., :3].astype(int)


def assert_renders_as_full_redraws(scene: AnimationScene, ks) -> None:
    """``render(k)`` for each k of ``ks`` (in that order, repeats allowed) has the pixels of a
    full redraw of frame k, up to 2 levels; consecutive frames differ (no stale frame)."""
    last = None
    for k in ks:
        blitted = scene.render(k).astype(int)
        reference = full_redraw(scene, k)
        assert blitted.shape == reference.shape
        worst = np.abs(blitted - reference).max()
        assert worst <= 2, f"frame {k}: a pixel differs by {worst} from the full redraw"
        if last is not None and last[0] != k:
            assert np.abs(blitted - last[1]).sum() > 1000, f"frame {k} looks like frame {last[0]}"
        last = (k, blitted)


@pytest.mark.parametrize("dim", [2, 3])
def test_render_has_the_pixels_of_a_full_redraw(dim):
    scene = AnimationScene(chain(6, dim=dim, records=61), frames=20, trail=1.0, dpi=60)
    try:
        assert_renders_as_full_redraws(scene, [0, 7, 19, 7, 3, 3, 12])
    finally:
        scene.close()


def test_render_keeps_the_spines_over_the_lines_that_cross_them():
    scene = AnimationScene(chain(6), frames=10, trail=2.0, dpi=60)
    try:
        scene.ax.set_xlim(1.0, 3.0)  # before the first render: trails and edges cross spines
        scene.ax.set_ylim(0.2, 1.2)
        assert_renders_as_full_redraws(scene, [9, 4])
    finally:
        scene.close()


def test_render_of_many_agents_has_the_pixels_of_a_full_redraw():
    scene = AnimationScene(chain(300), frames=6, dpi=50)
    try:
        assert_renders_as_full_redraws(scene, [5, 0, 2])
    finally:
        scene.close()


def test_render_draws_the_static_parts_once(monkeypatch):
    scene = AnimationScene(chain(5), frames=8, dpi=40)
    try:
        canvas = scene.fig.canvas
        draws = []
        full = canvas.draw
        monkeypatch.setattr(canvas, "draw", lambda: draws.append(1) or full())
        frames = [scene.render(k) for k in range(8)]
        assert len(draws) == 1  # the background; every frame after it is blitted
        assert all(f.shape == (192, 256, 3) and f.dtype == np.uint8 for f in frames)
        assert not np.shares_memory(frames[0], frames[1])  # each frame its own pixels
        scene.ax.set_title("changed")
        scene.blitter.forget()  # a changed figure: the background is drawn again
        assert_renders_as_full_redraws(scene, [4])
        assert len(draws) == 3  # the new background, and the reference's full redraw
    finally:
        scene.close()


def test_station_keeping_frames_are_full_redraws():
    """Targets (stars) and stations (triangles) on top: blitted in a full draw's order."""
    ds = run_scenario("fig5.4", None, ["simulation.duration=2", "simulation.method=euler"]).dataset
    scene = AnimationScene(ds, frames=5, dpi=50)
    try:
        assert {"target", "stations"} <= set(scene.artists)
        assert_renders_as_full_redraws(scene, [4, 1])
    finally:
        scene.close()


def test_gif_frames_are_the_drawn_frames_in_one_palette(tmp_path):
    ds = chain(5)
    path = animate(ds, tmp_path / "a.gif", frames=12, dpi=50)
    scene = AnimationScene(ds, frames=12, dpi=50)
    try:
        drawn = [scene.render(k).astype(int) for k in range(12)]
    finally:
        scene.close()
    gif = [f.astype(int) for f in frames_of(path)]
    assert len(gif) == len(drawn)
    for k, (g, d) in enumerate(zip(gif, drawn, strict=True)):
        assert np.abs(g - d).mean() < 0.2, k  # antialiased shades merged into 256 colours
        assert (g == d).all(axis=-1).mean() > 0.98, k  # nearly every pixel exact
    colours = np.unique(np.concatenate([g.reshape(-1, 3) for g in gif]), axis=0)
    assert len(colours) <= 256  # one palette for every frame (each its own: about 1000)


def test_gif_pixels_take_the_nearest_palette_colour():
    rng = np.random.default_rng(7)
    frames = [rgba_frame(rng.integers(0, 256, (20, 30, 3), dtype=np.uint8)) for _ in range(3)]
    frames.append(frames[-1].copy())
    frames[-1][5:9, 2:20, :3] = [255, 0, 0]  # a change from the previous frame
    palette = gif_palette(frames)
    assert palette.shape[1] == 3 and 2 <= len(palette) <= 256
    p = palette.astype(int)
    for rgba, index in zip(frames, gif_indices(frames, palette), strict=True):
        rgb = rgba[..., :3].astype(int)
        distance = ((rgb[:, :, None, :] - p[None, None]) ** 2).sum(-1)
        best = distance.min(-1)
        assert index.shape == rgb.shape[:2] and index.dtype == np.uint8
        np.testing.assert_array_equal(
            np.take_along_axis(distance, index[..., None], -1)[..., 0], best
        )


def test_gif_of_few_colours_is_exact_through_its_transparent_deltas(tmp_path):
    frames = np.full((4, 12, 16, 3), 255, dtype=np.uint8)
    frames[:, 2:5, 3:9] = (30, 120, 200)
    frames[1, 6:8, 1:4] = (250, 10, 10)  # a change
    frames[2, 6:8, 1:4] = (30, 120, 200)  # another
    frames[3] = frames[0]  # back to the first: every changed pixel changes again
    frames[3, 0, 0] = 0
    with gif_sink(tmp_path / "a.gif", 10) as send:
        for rgb in frames:
            send(rgb)
    decoded = frames_of(tmp_path / "a.gif")
    assert len(decoded) == 4
    for k, (got, want) in enumerate(zip(decoded, frames, strict=True)):
        np.testing.assert_array_equal(got, want, err_msg=f"frame {k}")
    with Image.open(tmp_path / "a.gif") as im:
        assert im.info["loop"] == 0 and im.info["duration"] == 100


def test_rgba_frame_reads_a_view_without_a_copy_and_pads_alpha():
    rgba = np.empty((4, 5, 4), dtype=np.uint8)
    rgba[...] = np.arange(rgba.size).reshape(rgba.shape)
    rgba[..., 3] = 255
    for rgb in (rgba[..., :3], rgba[1:3, :, :3]):  # RGB views of RGBA: no copy
        out = rgba_frame(rgb)
        assert out.shape == (*rgb.shape[:2], 4) and np.shares_memory(out, rgba)
        np.testing.assert_array_equal(out[..., :3], rgb)
    wide = np.full((4, 6, 4), 255, dtype=np.uint8)
    for rgb in (rgba[..., :3].copy(), rgba[1:, 1:, :3], rgba[..., 1:], wide[:2, :, 1:]):
        out = rgba_frame(rgb)
        assert out.shape == (*rgb.shape[:2], 4) and out.flags.c_contiguous
        assert not np.shares_memory(out, rgb)  # a copy, alpha 255
        np.testing.assert_array_equal(out[..., :3], rgb)
        assert (out[..., 3] == 255).all()
    rgba[2, 3, 3] = 0  # not opaque: its colours are copied, alpha 255
    out = rgba_frame(rgba[..., :3])
    assert not np.shares_memory(out, rgba) and (out[..., 3] == 255).all()


@pytest.mark.filterwarnings("ignore:os.fork:RuntimeWarning")  # read_frames starts ffmpeg
@pytest.mark.parametrize("view", [True, False])
def test_mp4_keeps_the_colours_of_rgb_and_rgba_frames(tmp_path, view):
    rgba = np.full((31, 45, 4), 255, dtype=np.uint8)  # odd sides: padded for yuv420p
    rgba[..., :3] = (200, 40, 90)
    frame = rgba[..., :3] if view else rgba[..., :3].copy()
    with mp4_sink(tmp_path / "a.mp4", 5) as send:
        for _ in range(3):
            send(frame)
    reader = imageio_ffmpeg.read_frames(str(tmp_path / "a.mp4"))
    meta = next(reader)
    assert meta["size"] == (46, 32)
    first = np.frombuffer(next(reader), np.uint8).reshape(32, 46, 3)
    np.testing.assert_allclose(first[8:24, 8:36].reshape(-1, 3).mean(0), (200, 40, 90), atol=6)
