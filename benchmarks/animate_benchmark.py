"""Seconds per frame of ``formationkit.plotting.animate``, against the number of agents and
against the path it replaced, on synthetic and on real results.

The synthetic result is a chain formation (agent i+1 follows agent i at distance 1, laid out as
a serpentine on a square grid), drifting at [0.5, 0.25] with a small wobble per agent, recorded
every 0.1 s for 20 s (201 records), with ``distance_error(time, edge)`` for its N - 1 edges
and agent 1 as the tracked leader, at N = 5, 100 and 1000. Every time is measured in this one
process, and each size's time is shown as a ratio against N = 5's, so the first table shows
how the cost grows with N on this machine. Rows:

* ``scene``: building the ``AnimationScene`` (the figure and its artists);
* ``set_frame``: updating the artists for one frame, no drawing (array operations only);
* ``render``: ``AnimationScene.render``, the artists drawn over the static parts (blitting);
* ``full redraw``: ``set_frame`` and a full ``fig.canvas.draw()`` with its RGB copy, as
  ``render`` did before;
* ``gif`` / ``mp4``: ``animate(ds, out, frames=F)`` divided by F (drawing, encoding, writing).
* ``both``: ``animate_many(ds, [gif, mp4], frames=F)`` divided by F, as ``reproduce`` writes them.

The second table sets ``both`` against the baseline, ``baseline_animate_many``: a copy, kept
here only, of the path formationkit took before blitting (each frame a full redraw, each GIF
frame quantised by Pillow on its own, ffmpeg fed RGB copies). The third times real results
(a 2D and a 3D built-in scenario, run in full by ``run_scenario``) as ``reproduce`` animates
them (``animate_many`` with its defaults: 120 frames, GIF and MP4), new against baseline, with
the files' sizes and the GIF's colour error (mean and largest absolute difference, per channel
in 0..255, between the GIF's frames and the drawn frames; the MP4s are the same bytes).

Each measurement is called once (a warm-up that is not counted), then repeated; the tables
give the minimum (median) of the repeats; the new and old paths are timed in turn, in the same
process. Run ``python benchmarks/animate_benchmark.py`` (a few minutes) or ``--quick`` (fewer
frames and repeats, no real scenario: a smoke test).
"""

from __future__ import annotations

import argparse
import functools
import os
import statistics
import sys
import tempfile
import time
import warnings
from contextlib import ExitStack, contextmanager
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
AGENTS = (5, 100, 1000)
DURATION = 20.0
SAVE_DT = 0.1
VELOCITY = (0.5, 0.25)
DPI = 80
REAL = ("fig3.6", "fig4.2")  # a 2D and a 3D built-in scenario


def chain_result(n: int):
    """The synthetic chain result of N agents (see the module docstring)."""
    import xarray as xr

    t = np.arange(round(DURATION / SAVE_DT) + 1) * SAVE_DT
    side = int(np.ceil(np.sqrt(n)))
    row, col = np.divmod(np.arange(n), side)
    col = np.where(row % 2 == 0, col, side - 1 - col)  # serpentine: neighbours at distance 1
    base = np.column_stack([col, row]).astype(float)
    drift = np.outer(t, VELOCITY)
    phase = np.arange(n)[None, :, None] + np.arange(2)[None, None, :]
    pos = base[None] + drift[:, None, :] + 0.1 * np.sin(t[:, None, None] + phase)
    length = np.linalg.norm(pos[:, 1:] - pos[:, :-1], axis=2)
    return xr.Dataset(
        {
            "position": (("time", "agent", "axis"), pos),
            "distance_error": (("time", "edge"), length - 1.0),
            "tracking_error": (("time", "tracked_agent"), np.zeros((len(t), 1))),
        },
        coords={
            "time": t,
            "agent": np.arange(1, n + 1),
            "axis": ["x", "y"],
            "edge": [f"{i + 1}-{i}" for i in range(1, n)],
            "tracked_agent": [1],
        },
        attrs={"scenario_name": "synthetic chain"},
    )


# ---------------------------------------------------------------- the baseline (old path)


def _old_render(scene, k: int) -> np.ndarray:
    """A frame as ``AnimationScene.render`` drew it before blitting: a full redraw."""
    scene.set_frame(k)
    scene.fig.canvas.draw()
    return np.asarray(scene.fig.canvas.buffer_rgba())[..., :3].copy()


@contextmanager
def _old_gif_sink(out: Path, fps: float):
    """The GIF sink before the global palette: Pillow quantises every frame on its own."""
    from PIL import Image

    from formationkit.atomic import atomic_target

    frames: list = []
    with atomic_target(out) as tmp:
        yield lambda rgb: frames.append(Image.fromarray(rgb))
        frames[0].save(tmp, format="GIF", save_all=True, append_images=frames[1:],
                       duration=round(1000 / fps), loop=0)  # fmt: skip


@contextmanager
def _old_mp4_sink(out: Path, fps: float):
    """The MP4 sink before RGBA frames: a padded RGB copy of every frame to ffmpeg."""
    import imageio_ffmpeg

    from formationkit.atomic import atomic_target

    state: dict = {}

    def send(rgb: np.ndarray) -> None:
        h, w = rgb.shape[:2]
        rgb = np.pad(rgb, ((0, h % 2), (0, w % 2), (0, 0)), constant_values=255)
        if "writer" not in state:
            state["writer"] = imageio_ffmpeg.write_frames(
                str(state["tmp"]), (rgb.shape[1], rgb.shape[0]), fps=fps, codec="libx264",
                pix_fmt_out="yuv420p", macro_block_size=2, ffmpeg_log_level="error",
                output_params=["-f", "mp4"],
            )  # fmt: skip
            with warnings.catch_warnings():
                warnings.filterwarnings("ignore", message="os.fork", category=RuntimeWarning)
                state["writer"].send(None)
        state["writer"].send(np.ascontiguousarray(rgb))

    with atomic_target(out) as tmp:
        state["tmp"] = tmp
        try:
            yield send
        finally:
            if "writer" in state:
                state["writer"].close()


def baseline_animate_many(ds, outs, *, frames: int = 120, fps: float = 15, dpi: float = DPI):
    """``animate_many`` as it was before blitting (same scene, same files, old drawing)."""
    from formationkit.plotting.animate import AnimationScene

    sinks = {".gif": _old_gif_sink, ".mp4": _old_mp4_sink}
    scene = AnimationScene(ds, frames=frames, dpi=dpi)
    try:
        with ExitStack() as stack:
            writers = [stack.enter_context(sinks[Path(o).suffix](Path(o), fps)) for o in outs]
            for k in range(len(scene.records)):
                rgb = _old_render(scene, k)
                for write in writers:
                    write(rgb)
    finally:
        scene.close()


def timed(fn, repeats: int) -> tuple[float, float]:
    """(minimum, median) seconds of ``repeats`` calls of ``fn`` after one uncounted call."""
    return timed_in_turn([fn], repeats)[0]


def timed_in_turn(fns, repeats: int) -> list[tuple[float, float]]:
    """(minimum, median) seconds of each of ``fns``, called in turn ``repeats`` times after one
    uncounted call each (so that a change of the machine's load falls on all of them)."""
    for fn in fns:
        fn()
    runs: list[list[float]] = [[] for _ in fns]
    for _ in range(repeats):
        for fn, times in zip(fns, runs, strict=True):
            tic = time.perf_counter()
            fn()
            times.append(time.perf_counter() - tic)
    return [(min(times), statistics.median(times)) for times in runs]


def machine() -> str:
    """CPU, cores, memory, OS, and the versions of Python, matplotlib, Pillow and ffmpeg."""
    from formationkit.report.environment import machine_line

    line = machine_line(("matplotlib", "pillow", "imageio-ffmpeg", "numpy"))
    try:
        import imageio_ffmpeg

        return f"{line}; ffmpeg {imageio_ffmpeg.get_ffmpeg_version()}"
    except ImportError:
        return line


def _build_scene(ds, frames: int) -> None:
    from formationkit.plotting.animate import AnimationScene

    AnimationScene(ds, frames=frames, dpi=DPI).close()


def _all_frames(scene, draw=None) -> None:
    for k in range(len(scene.records)):
        scene.set_frame(k) if draw is None else draw(scene, k)


def measure(agents, frames: int, repeats: int, formats) -> tuple[dict, dict]:
    """Seconds (min, median) per row and N, per frame but for ``scene``; and per N, the new
    and the baseline ``animate_many`` of every format, per frame."""
    from formationkit.plotting.animate import AnimationScene, animate, animate_many

    results: dict[str, dict[int, tuple[float, float]]] = {}
    versus: dict[int, list[tuple[float, float]]] = {}
    per_frame = lambda t: (t[0] / frames, t[1] / frames)  # noqa: E731
    with tempfile.TemporaryDirectory() as tmp:
        for n in agents:
            print(f"N = {n} ...", file=sys.stderr, flush=True)
            ds = chain_result(n)
            build = functools.partial(_build_scene, ds, frames)
            results.setdefault("scene", {})[n] = timed(build, repeats)
            scene = AnimationScene(ds, frames=frames, dpi=DPI)
            rows = {
                "set_frame": functools.partial(_all_frames, scene),
                "render": functools.partial(_all_frames, scene, AnimationScene.render),
                "full": functools.partial(_all_frames, scene, _old_render),
            }
            for row, seconds in zip(rows, timed_in_turn(list(rows.values()), repeats), strict=True):
                results.setdefault(row, {})[n] = per_frame(seconds)
            scene.close()
            for fmt in formats:
                out = Path(tmp) / f"chain{n}.{fmt}"
                write = functools.partial(animate, ds, out, frames=frames, dpi=DPI)
                results.setdefault(fmt, {})[n] = per_frame(timed(write, repeats))
            outs = [Path(tmp) / f"both{n}.{fmt}" for fmt in formats]
            old = [Path(tmp) / f"old{n}.{fmt}" for fmt in formats]
            new_and_old = timed_in_turn(
                [
                    functools.partial(animate_many, ds, outs, frames=frames, dpi=DPI),
                    functools.partial(baseline_animate_many, ds, old, frames=frames),
                ],
                repeats,
            )
            versus[n] = [per_frame(t) for t in new_and_old]
            if len(formats) > 1:  # what reproduce writes: every format from one drawing
                results.setdefault("both", {})[n] = versus[n][0]
    return results, versus


def table(results: dict, agents) -> str:
    head = "| measurement | " + " | ".join(f"N = {n} [s] min (median)" for n in agents)
    head += " | " + " | ".join(f"ratio N = {n} / N = {agents[0]}" for n in agents[1:]) + " |"
    lines = [head, "|---|" + "---:|" * (2 * len(agents) - 1)]
    names = {"scene": "scene (build, once)", "set_frame": "set_frame, per frame",
             "render": "render (blitted), per frame",
             "full": "full redraw (the old render), per frame",
             "gif": "GIF, per frame", "mp4": "MP4, per frame",
             "both": "GIF + MP4 from one drawing (animate_many), per frame"}  # fmt: skip
    for row, by_n in results.items():
        cells = [f"{by_n[n][0]:.3g} ({by_n[n][1]:.3g})" for n in agents]
        cells += [f"{by_n[n][0] / by_n[agents[0]][0]:.3g}x" for n in agents[1:]]
        lines.append(f"| {names[row]} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def versus_table(versus: dict, formats, frames: int) -> str:
    what = " + ".join(f.upper() for f in formats)
    lines = [
        f"| N | new {what}, per frame [s] | baseline, per frame [s] | new, per animation of "
        f"{frames} frames [s] | baseline, per animation [s] | speed-up |",
        "|---:|---:|---:|---:|---:|---:|",
    ]
    for n, ((new, new_med), (old, old_med)) in versus.items():
        lines.append(
            f"| {n} | {new:.3g} ({new_med:.3g}) | {old:.3g} ({old_med:.3g}) | "
            f"{new * frames:.3g} | {old * frames:.3g} | {old / new:.3g}x |"
        )
    return "\n".join(lines) + "\n"


def _gif_error(path: Path, drawn: list) -> tuple[float, int]:
    """Mean and largest absolute difference per channel of a GIF's frames from ``drawn``."""
    from PIL import Image

    with Image.open(path) as im:
        diffs = []
        for k in range(im.n_frames):
            im.seek(k)
            diffs.append(np.abs(np.asarray(im.convert("RGB"), dtype=int) - drawn[k]))
    return float(np.mean([d.mean() for d in diffs])), int(max(d.max() for d in diffs))


def measure_real(names, repeats: int) -> list[dict]:
    """Per built-in scenario: ``animate_many`` with reproduce's defaults, new and baseline."""
    from formationkit.plotting.animate import AnimationScene, animate_many, animation_formats
    from formationkit.runner import run_scenario

    formats = animation_formats()
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for name in names:
            print(f"{name}: running the scenario ...", file=sys.stderr, flush=True)
            ds = run_scenario(name, None, []).dataset
            new = [Path(tmp) / f"{name}-new.{fmt}" for fmt in formats]
            old = [Path(tmp) / f"{name}-old.{fmt}" for fmt in formats]
            print(f"{name}: animating ...", file=sys.stderr, flush=True)
            new_and_old = [
                functools.partial(animate_many, ds, new),
                functools.partial(baseline_animate_many, ds, old),
            ]
            times = timed_in_turn(new_and_old, repeats)
            scene = AnimationScene(ds)
            try:
                drawn = [
                    np.asarray(_old_render(scene, k), dtype=int) for k in range(len(scene.records))
                ]
            finally:
                scene.close()
            rows.append(
                dict(
                    name=name,
                    dim=ds.sizes["axis"],
                    agents=ds.sizes["agent"],
                    frames=len(drawn),
                    times=times,
                    sizes={
                        p.suffix: (p.stat().st_size, q.stat().st_size)
                        for p, q in zip(new, old, strict=True)
                    },
                    gif_error=(_gif_error(new[0], drawn), _gif_error(old[0], drawn)),
                )
            )  # fmt: skip
    return rows


def real_table(rows: list[dict]) -> str:
    lines = [
        "| scenario | frames | new, per animation [s] | baseline, per animation [s] | "
        "new, per frame [s] | baseline, per frame [s] | speed-up | sizes new / baseline | "
        "GIF colour error new / baseline, mean (max) |",
        "|---|---:|---:|---:|---:|---:|---:|---|---|",
    ]
    for r in rows:
        (new, new_med), (old, old_med) = r["times"]
        f = r["frames"]
        sizes = ", ".join(
            f"{s[1:]} {a / 1e6:.2f} / {b / 1e6:.2f} MB" for s, (a, b) in r["sizes"].items()
        )
        (e_new, m_new), (e_old, m_old) = r["gif_error"]
        lines.append(
            f"| {r['name']} ({r['dim']}D, N = {r['agents']}) | {f} | {new:.3g} ({new_med:.3g}) | "
            f"{old:.3g} ({old_med:.3g}) | {new / f:.3g} | {old / f:.3g} | {old / new:.3g}x | "
            f"{sizes} | {e_new:.3f} ({m_new}) / {e_old:.3f} ({m_old}) |"
        )  # fmt: skip
    return "\n".join(lines) + "\n"


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--quick", action="store_true", help="10 frames, 1 repeat: a smoke test")
    parser.add_argument("--agents", type=int, nargs="+", default=list(AGENTS))
    parser.add_argument("--frames", type=int, default=None, help="frames per animation (60)")
    parser.add_argument("--real", nargs="*", default=None, help=f"built-in scenarios {REAL}")
    parser.add_argument("--out", type=Path, default=HERE / "results-animate.md")
    args = parser.parse_args(argv)

    from formationkit.atomic import write_text
    from formationkit.plotting.animate import FIGSIZE, animation_formats

    frames = args.frames or (10 if args.quick else 60)
    repeats = 1 if args.quick else 3
    agents = tuple(args.agents)
    real = tuple(args.real) if args.real is not None else (() if args.quick else REAL)
    formats = animation_formats()
    host = machine()
    print(f"machine: {host}", file=sys.stderr)
    load = os.getloadavg()[0]
    tic = time.perf_counter()
    results, versus = measure(agents, frames, repeats, formats)
    real_rows = measure_real(real, repeats)
    total = time.perf_counter() - tic
    command = "python benchmarks/animate_benchmark.py" + (" --quick" if args.quick else "")
    command += f" --agents {' '.join(map(str, agents))}" if tuple(agents) != AGENTS else ""
    command += f" --frames {args.frames}" if args.frames else ""
    command += f" --real {' '.join(real)}" if args.real is not None else ""
    text = (
        f"# formationkit animate: seconds per frame against the number of agents"
        f"{' (quick)' if args.quick else ''}\n\n"
        f"Synthetic chain formation, {DURATION:g} s recorded every {SAVE_DT} s, "
        f"{frames} frames of {FIGSIZE[0] * DPI:.0f} x {FIGSIZE[1] * DPI:.0f} pixels (dpi {DPI}), "
        f"default trail (a quarter of the run). Minimum (median) of {repeats} repeats after a "
        f"warm-up call; ratios are of the minima, all measured in this one process.\n\n"
        f"Machine: {host}\n\n"
        f"Run: `{command}` on {time.strftime('%Y-%m-%d %H:%M')} ({total:.0f} s; 1-minute load "
        f"average {load:.2f} at the start, {os.getloadavg()[0]:.2f} at the end)\n\n"
    )
    text += table(results, agents)
    text += (
        f"\n## Against the baseline (the path before blitting)\n\n"
        f"`animate_many(ds, [{', '.join(formats)}])` of the synthetic chain, {frames} frames, "
        f"and `baseline_animate_many` (this script's copy of the old path), timed in turn.\n\n"
    )
    text += versus_table(versus, formats, frames)
    if real_rows:
        text += (
            "\n## Real results, as `reproduce` animates them\n\n"
            "The built-in scenario run in full (`run_scenario(name, None, [])`), then "
            f"`animate_many(ds, [{', '.join(formats)}])` with its defaults (120 frames, 15 fps, "
            "dpi 80), new and baseline timed in turn. Sizes are the files written; the colour "
            "error compares each GIF's frames with the drawn frames.\n\n"
        )
        text += real_table(real_rows)
    print(text)
    write_text(args.out, text)
    print(f"written to {args.out}", file=sys.stderr)


if __name__ == "__main__":
    main()
