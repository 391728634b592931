"""``formationkit reproduce`` before and after, side by side in one run of this script.

    python benchmarks/reproduce_benchmark.py [--out DIR] [--load NOTE] [--results FILE]

Three runs of the whole reproduce (every built-in scenario and experiment, animations
included), one after the other on this machine:

1. **before**: every section in this process, one after the other, no compilation cache
   (``reproduce_all(workers=0)`` with ``FORMATIONKIT_COMPILATION_CACHE=off``: what
   ``make reproduce`` did until the worker pool and the cache). Timers around the run, the
   figures, the claims, the animations, each experiment and the report give the breakdown.
2. **after, cold**: ``formationkit reproduce`` as ``make reproduce`` runs it (one worker
   per core), with a new, empty compilation cache: a fresh machine's first run.
3. **after, warm**: the same command again, with the cache the cold run filled.

Every claim's verdict and measured value must be the same in the three (checked here), and
each run's wall time, with its process start-up, is measured outside it. Writes the
Markdown tables to ``benchmarks/results-reproduce.md`` (or ``--results``), with the machine.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from collections import defaultdict
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))

PARTS = ("runs", "figures", "claims", "animations", "experiments", "report")


def before(out: Path) -> tuple[float, dict]:
    """Reproduce into ``out`` in this process, no cache; (wall seconds, seconds per part)."""
    os.environ["FORMATIONKIT_COMPILATION_CACHE"] = "off"
    os.environ.pop("JAX_COMPILATION_CACHE_DIR", None)
    start = time.perf_counter()
    from formationkit import reproduce, runner
    from formationkit.analysis import experiments

    spent: dict = defaultdict(float)

    def timed(part, fn):
        def wrapper(*args, **kwargs):
            t0 = time.perf_counter()
            try:
                return fn(*args, **kwargs)
            finally:
                spent[part] += time.perf_counter() - t0

        return wrapper

    runner._simulate = timed("runs", runner._simulate)
    runner._draw_figures = timed("figures", runner._draw_figures)
    reproduce.check_claims = timed("claims", reproduce.check_claims)
    reproduce._animate = timed("animations", reproduce._animate)
    reproduce.write_report = timed("report", reproduce.write_report)
    for e in experiments.EXPERIMENTS:
        object.__setattr__(e, "run", timed("experiments", e.run))
    from formationkit import plotting

    plotting.save_figure = timed("figures", plotting.save_figure)
    reproduce.reproduce_all(out, workers=0)
    return time.perf_counter() - start, dict(spent)


def command(out: Path, cache: Path) -> float:
    """``formationkit reproduce --out out`` with the compilation cache at ``cache``; wall s."""
    env = {k: v for k, v in os.environ.items() if not k.startswith("JAX_")}
    env["FORMATIONKIT_COMPILATION_CACHE"] = str(cache)
    exe = Path(sys.executable).with_name("formationkit")
    start = time.perf_counter()
    subprocess.run([str(exe), "reproduce", "--out", str(out)], env=env, check=True,
                   stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)  # fmt: skip
    return time.perf_counter() - start


def sections(out: Path) -> dict:
    """name -> (kind, seconds, animation seconds, [(claim, holds, measured)])."""
    found = {}
    for path in sorted(out.glob("*/section.json")):
        data = json.loads(path.read_text())
        claims = [(c["claim"], c["holds"], c["measured"]) for c in data["claims"]]
        found[data["name"]] = (data["kind"], data.get("seconds") or 0.0,
                               data.get("animation_seconds") or 0.0, claims)  # fmt: skip
    return found


def main(argv=None) -> None:
    from engine_benchmark import machine

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=None, help="folder for the three runs")
    parser.add_argument("--load", default="", help="a note on the machine's load")
    parser.add_argument("--results", type=Path, default=HERE / "results-reproduce.md")
    args = parser.parse_args(argv)
    root = args.out or Path(tempfile.mkdtemp(prefix="fk-reproduce-"))
    cache = root / "cache"
    walls = {}
    walls["after, cold"] = command(root / "cold", cache)
    walls["after, warm"] = command(root / "warm", cache)
    walls["before"], parts = before(root / "before")
    runs = {key: sections(root / key.replace("after, ", "")) for key in walls}
    reference = {name: s[3] for name, s in runs["before"].items()}
    differ = [
        (key, name)
        for key, found in runs.items()
        for name, s in found.items()
        if s[3] != reference.get(name)
    ]
    n_claims = sum(len(c) for c in reference.values())
    holds = sum(h for c in reference.values() for _, h, _ in c)
    lines = [
        "# `formationkit reproduce` before and after",
        "",
        f"machine: {machine()}" + (f" ({args.load})" if args.load else ""),
        "",
        "`python benchmarks/reproduce_benchmark.py`: the three runs one after the other in",
        "one run of the script (the after runs first, so the before run cannot warm them).",
        "",
        "| run | wall | sections | scenario seconds | animation seconds | experiment seconds |",
        "|---|---|---|---|---|---|",
    ]
    for key in ("before", "after, cold", "after, warm"):
        found = runs[key]
        scen = sum(s[1] for s in found.values() if s[0] == "scenario")
        anim = sum(s[2] for s in found.values())
        expt = sum(s[1] for s in found.values() if s[0] == "experiment")
        lines.append(f"| {key} | {walls[key]:.1f} s | {len(found)} | {scen:.1f} | {anim:.1f} | "
                     f"{expt:.1f} |")  # fmt: skip
    accounted = sum(parts.get(p, 0.0) for p in PARTS)
    lines += [
        "",
        f"Speed-up of the wall time: cold {walls['before'] / walls['after, cold']:.2f} x, warm "
        f"{walls['before'] / walls['after, warm']:.2f} x. Claims: {n_claims}, {holds} hold; "
        f"sections whose claims (verdict or measured value) differ from before: "
        f"{len(differ)}" + (f" ({', '.join(f'{k}: {n}' for k, n in differ)})" if differ else ""),
        "",
        "Breakdown of the before run (timers in its one process):",
        "",
        "| part | seconds |",
        "|---|---|",
        *[f"| {p} | {parts.get(p, 0.0):.1f} |" for p in PARTS],
        f"| the rest (imports, building scenarios, writing results, sections) | "
        f"{walls['before'] - accounted:.1f} |",
        f"| wall | {walls['before']:.1f} |",
    ]
    args.results.write_text("\n".join(lines) + "\n")
    print("\n".join(lines))
    if differ:
        raise SystemExit(f"claims differ: {differ}")


if __name__ == "__main__":
    main()
