"""The whole chapter-5 Monte Carlo as a user runs it, at another commit and here, in one run.

``formationkit sweep examples/sweeps/ch5-monte-carlo.toml`` (10^4 runs, 2 workers), timed
from start to exit:

* before: the command at git ``--before`` (default 6a0d205: the plan built one scenario at a
  time in the parent), in a worktree of that commit (its ``src`` first on the path, for the
  command and its workers), on an empty compilation cache;
* after, cold: this tree's command on an empty compilation cache (a new machine);
* after, warm: the same command again on that cache.

Each store is then read for the statistics the issue holds fixed: among the layouts of
triangle quality >= 0.2, the fractions within 0.05 / 0.1 / 0.2 / 0.5 m of p_A* at 200 s and
the 10 / 50 / 90 % quantiles of the settling time (below 0.05 m, of the runs that settle);
the runs that blew up; and, run by run against the before store, how many verdicts (within
0.05 m) differ and the largest difference in final error.

    python benchmarks/ch5_sweep_benchmark.py       # writes benchmarks/results-ch5-sweep.md
    python benchmarks/ch5_sweep_benchmark.py --before HEAD~1
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from compare_benchmark import machine

ROOT = Path(__file__).resolve().parents[1]
SWEEP = Path("examples/sweeps/ch5-monte-carlo.toml")
LEVELS = (0.05, 0.1, 0.2, 0.5)
MIN_QUALITY = 0.2


def timed_sweep(tree: Path, out: Path, cache: Path, src_first: bool) -> float:
    """Seconds of ``formationkit sweep`` of ``tree``'s sweep file into ``out``."""
    from formationkit import SMALL_LOOP_FLAG

    env = {**os.environ, "FORMATIONKIT_COMPILATION_CACHE": str(cache)}
    env.pop("JAX_COMPILATION_CACHE_DIR", None)
    # the XLA option this process's formationkit added: each commit's own import decides it
    env["XLA_FLAGS"] = env.get("XLA_FLAGS", "").replace(SMALL_LOOP_FLAG, "").strip()
    if src_first:
        env["PYTHONPATH"] = str(tree / "src")
    exe = Path(sys.executable).with_name("formationkit")
    start = time.perf_counter()
    subprocess.run([str(exe), "sweep", str(tree / SWEEP), "--out", str(out), "--workers", "2"],
                   env=env, check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                   cwd=tree)  # fmt: skip
    return time.perf_counter() - start


def statistics(out: Path) -> dict:
    """What the issue holds fixed, from the store in ``out``."""
    from formationkit.control.radical_axis import layout_quality
    from formationkit.sweep import open_sweep

    ds = open_sweep(out)
    stations = np.asarray(ds["world.stations"].values, dtype=float)
    good = np.array([layout_quality(s) for s in stations]) >= MIN_QUALITY
    final = np.asarray(ds["final_tracking_error"].values, dtype=float)
    settle = np.asarray(ds["tracking_settling_time"].values, dtype=float)
    failed = np.asarray(ds["failed"].values, dtype=bool)
    ok = good & ~failed
    settled = np.isfinite(settle)  # as examples/ch5_monte_carlo_report.py: the runs that settle
    return {
        "final": final,
        "good": int(good.sum()),
        "within": [float((final[ok] < level).mean()) for level in LEVELS],
        "settling": [float(v) for v in np.percentile(settle[ok & settled], (10, 50, 90))],
        "blew_up": int(failed.sum()),
    }


def row(label: str, seconds: float, stats: dict, before: dict | None) -> str:
    within = " / ".join(f"{v:.3f}" for v in stats["within"])
    settling = " / ".join(f"{v:.1f}" for v in stats["settling"])
    if before is None:
        paired = "-"
    else:
        a, b = before["final"], stats["final"]
        differ = int(np.sum((a < LEVELS[0]) != (b < LEVELS[0])))
        paired = f"{differ} / {float(np.nanmax(np.abs(a - b))):.2g} m"
    speed = "" if before is None else f" ({before['seconds'] / seconds:.2f}x)"
    return (
        f"| {label} | {seconds:.1f} s{speed} | {within} | {settling} | {stats['blew_up']} "
        f"| {paired} |"
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--before", default="6a0d205", help="git revision of the before run")
    parser.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results-ch5-sweep.md")
    args = parser.parse_args()
    rows = []
    with tempfile.TemporaryDirectory() as folder:
        folder = Path(folder)
        tree = folder / "tree"
        subprocess.run(["git", "-C", str(ROOT), "worktree", "add", "--detach", "-q", str(tree),
                        args.before], check=True)  # fmt: skip
        try:
            seconds = timed_sweep(tree, folder / "before", folder / "cache-before", True)
        finally:
            subprocess.run(["git", "-C", str(ROOT), "worktree", "remove", "--force", str(tree)],
                           check=True)  # fmt: skip
        before = {**statistics(folder / "before"), "seconds": seconds}
        print(f"before {seconds:.1f} s", flush=True)
        rows.append(row(f"before: {args.before}, empty cache", seconds, before, None))
        after = (("after: this tree, empty cache", "cold"), ("after, warm cache", "warm"))
        for label, out in after:
            seconds = timed_sweep(ROOT, folder / out, folder / "cache-after", False)
            print(f"{out} {seconds:.1f} s", flush=True)
            rows.append(row(label, seconds, statistics(folder / out), before))
    head = (
        "| run | wall (speed-up) | within 0.05 / 0.1 / 0.2 / 0.5 m (quality >= 0.2, "
        f"{before['good']} runs) | settling 10 / 50 / 90 % (s) | blew up "
        "| verdicts that differ / largest final-error gap to before |\n|---|---|---|---|---|---|"
    )
    text = (
        f"# `formationkit sweep {SWEEP}`: 10^4 runs, 2 workers, before and after in one run\n\n"
        f"Machine: {machine()}.\n\n{head}\n" + "\n".join(rows) + "\n\n"
        "Wall: the command from start to exit (start-up, plan, compile, runs, store). "
        "Written by `python benchmarks/ch5_sweep_benchmark.py`.\n"
    )
    args.out.write_text(text)
    print(text)


if __name__ == "__main__":
    main()
