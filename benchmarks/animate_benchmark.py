"""Seconds per frame of ``formationkit.plotting.animate`` at N = 5, 100 and 1000 agents.

The result is synthetic: a chain formation (agent i+1 follows agent i at distance 1, laid out as
a serpentine on a square grid), drifting at [0.5, 0.25] with a small wobble per agent, recorded
every 0.1 s for 20 s (201 records), with ``distance_error(time, edge)`` for its N - 1 edges
and agent 1 as the tracked leader. Every time is measured in this one process, and each size's
time is shown as a ratio against N = 5's, so the table shows how the cost grows with N on this
machine. Rows:

* ``scene``: building the ``AnimationScene`` (the figure and its artists);
* ``set_frame``: updating the artists for one frame, no drawing (array operations only);
* ``gif`` / ``mp4``: ``animate(ds, out, frames=F)`` divided by F (drawing, encoding, writing).
* ``both``: ``animate_many(ds, [gif, mp4], frames=F)`` divided by F, as ``reproduce`` writes them.

Each measurement is called once (a warm-up that is not counted), then repeated; the table
gives the minimum (median) of the repeats. Run ``python benchmarks/animate_benchmark.py``
(about a minute) or ``--quick`` (fewer frames and repeats: a smoke test).
"""

from __future__ import annotations

import argparse
import functools
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
AGENTS = (5, 100, 1000)
DURATION = 20.0
SAVE_DT = 0.1
VELOCITY = (0.5, 0.25)
DPI = 80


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


def timed(fn, repeats: int) -> tuple[float, float]:
    """(minimum, median) seconds of ``repeats`` calls of ``fn`` after one uncounted call."""
    fn()
    runs = []
    for _ in range(repeats):
        tic = time.perf_counter()
        fn()
        runs.append(time.perf_counter() - tic)
    return min(runs), statistics.median(runs)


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


def _all_frames(scene) -> None:
    for k in range(len(scene.records)):
        scene.set_frame(k)


def measure(agents, frames: int, repeats: int, formats) -> dict:
    """Seconds (min, median) per row and N; per frame for ``set_frame``, ``gif`` and ``mp4``."""
    from formationkit.plotting.animate import AnimationScene, animate, animate_many

    results: dict[str, dict[int, tuple[float, float]]] = {}
    with tempfile.TemporaryDirectory() as tmp:
        for n in agents:
            print(f"N = {n} ...", file=sys.stderr, flush=True)
            ds = chain_result(n)
            build = functools.partial(_build_scene, ds, frames)
            results.setdefault("scene", {})[n] = timed(build, repeats)
            scene = AnimationScene(ds, frames=frames, dpi=DPI)
            best, median = timed(functools.partial(_all_frames, scene), repeats)
            results.setdefault("set_frame", {})[n] = (best / frames, median / frames)
            scene.close()
            for fmt in formats:
                out = Path(tmp) / f"chain{n}.{fmt}"
                write = functools.partial(animate, ds, out, frames=frames, dpi=DPI)
                best, median = timed(write, repeats)
                results.setdefault(fmt, {})[n] = (best / frames, median / frames)
            if len(formats) > 1:  # what reproduce writes: every format from one drawing
                outs = [Path(tmp) / f"both{n}.{fmt}" for fmt in formats]
                both = functools.partial(animate_many, ds, outs, frames=frames, dpi=DPI)
                best, median = timed(both, repeats)
                results.setdefault("both", {})[n] = (best / frames, median / frames)
    return results


def table(results: dict, agents) -> str:
    head = "| measurement | " + " | ".join(f"N = {n} [s] min (median)" for n in agents)
    head += " | " + " | ".join(f"ratio N = {n} / N = {agents[0]}" for n in agents[1:]) + " |"
    lines = [head, "|---|" + "---:|" * (2 * len(agents) - 1)]
    names = {"scene": "scene (build, once)", "set_frame": "set_frame, per frame",
             "gif": "GIF, per frame", "mp4": "MP4, per frame",
             "both": "GIF + MP4 from one drawing (animate_many), per frame"}  # fmt: skip
    for row, by_n in results.items():
        cells = [f"{by_n[n][0]:.3g} ({by_n[n][1]:.3g})" for n in agents]
        cells += [f"{by_n[n][0] / by_n[agents[0]][0]:.3g}x" for n in agents[1:]]
        lines.append(f"| {names[row]} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--quick", action="store_true", help="10 frames, 1 repeat: a smoke test")
    parser.add_argument("--agents", type=int, nargs="+", default=list(AGENTS))
    parser.add_argument("--frames", type=int, default=None, help="frames per animation (60)")
    parser.add_argument("--out", type=Path, default=HERE / "results-animate.md")
    args = parser.parse_args(argv)

    from formationkit.atomic import write_text
    from formationkit.plotting.animate import FIGSIZE, animation_formats

    frames = args.frames or (10 if args.quick else 60)
    repeats = 1 if args.quick else 3
    agents = tuple(args.agents)
    host = machine()
    print(f"machine: {host}", file=sys.stderr)
    load = os.getloadavg()[0]
    tic = time.perf_counter()
    results = measure(agents, frames, repeats, animation_formats())
    total = time.perf_counter() - tic
    command = "python benchmarks/animate_benchmark.py" + (" --quick" if args.quick else "")
    command += f" --agents {' '.join(map(str, agents))}" if tuple(agents) != AGENTS else ""
    command += f" --frames {args.frames}" if args.frames else ""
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
    print(text)
    write_text(args.out, text)
    print(f"written to {args.out}", file=sys.stderr)


if __name__ == "__main__":
    main()
