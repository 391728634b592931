"""End-to-end cost of ``formationkit sweep``: 10^4 runs of fig3.6, against a loop of single runs.

Each sweep is the command a user types, timed from start to exit in a fresh subprocess:
start-up, planning (one scenario build per distinct gain vector), compiling, the vmapped
chunks on the local worker processes, and writing the Zarr store and summary.csv. Peak memory
is ``ru_maxrss`` of the largest process of that command (its parent or a worker).

The baseline, timed in this process: ``simulate`` of the same scenario called once per run in
a Python loop (compiled once, run-only), the way a user without sweeps would write it.

    python benchmarks/sweep_benchmark.py                 # 10^4 runs, noise-free and noisy
    python benchmarks/sweep_benchmark.py --quick         # 400 runs (a smoke test)
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from compare_benchmark import machine

HERE = Path(__file__).resolve().parent
NOISE = ["sensing.noise.relative_position=0.01", "sensing.noise.own_position=0.01"]


def sweep_text(points: int, seeds: int, noisy: bool) -> str:
    fixed = ", ".join(f'"{s}"' for s in NOISE) if noisy else ""
    return (
        f'name = "fig3.6-{"noisy" if noisy else "clean"}"\n'
        'base = "fig3.6"\n'
        f"set = [{fixed}]\n"
        f"seeds = {seeds}\n"
        "chunk_size = 256\n"
        "[vary]\n"
        f'"law.gains" = {{ uniform = [2.0, 12.0], draws = {points} }}\n'
    )


LAUNCHER = (
    "import resource, subprocess, sys\n"
    "code = subprocess.run(sys.argv[2:]).returncode\n"
    "open(sys.argv[1], 'w').write(str(resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss))\n"
    "sys.exit(code)\n"
)
"""Runs a command and writes the largest ru_maxrss of it and its descendants (KiB)."""


def run_sweep_command(folder: Path, text: str, workers: int) -> dict:
    path = folder / "sweep.toml"
    path.write_text(text)
    out = folder / f"out-{workers}"
    rss = folder / f"rss-{workers}"
    exe = Path(sys.executable).with_name("formationkit")
    command = [str(exe), "sweep", str(path), "--out", str(out), "--workers", str(workers)]
    start = time.perf_counter()
    done = subprocess.run(
        [sys.executable, "-c", LAUNCHER, str(rss), *command], capture_output=True, text=True
    )
    wall = time.perf_counter() - start
    if done.returncode != 0:
        raise SystemExit(done.stderr)
    size = sum(p.stat().st_size for p in (out / "sweep.zarr").rglob("*") if p.is_file())
    return {"wall": wall, "peak_mib": int(rss.read_text()) / 1024, "store_mib": size / 2**20}


def loop_of_single_runs(noisy: bool, runs: int) -> float:
    """Run-only seconds per run of ``simulate`` called in a loop over gain vectors."""
    import equinox as eqx
    import jax.numpy as jnp

    import formationkit  # noqa: F401
    from formationkit.scenarios import load_scenario, resolve
    from formationkit.scenarios.build import build
    from formationkit.sim import simulate

    source, text = resolve("fig3.6")
    b = build(load_scenario(text, source, NOISE if noisy else []), source)
    rng = np.random.default_rng(0)
    gains = rng.uniform(2.0, 12.0, size=(runs + 1, 5))
    loops = [eqx.tree_at(lambda lp: lp.law.gains, b.loop, jnp.asarray(g)) for g in gains]
    simulate(loops[0], b.state0, **b.run_kwargs)  # compile
    start = time.perf_counter()
    for k, loop in enumerate(loops[1:]):
        simulate(loop, b.state0, **{**b.run_kwargs, "seed": k})
    return (time.perf_counter() - start) / runs


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="400 runs instead of 10^4")
    parser.add_argument("--workers", type=int, nargs="*", default=[2, 0])
    parser.add_argument("--out", type=Path, default=HERE / "results-sweep.md")
    args = parser.parse_args()
    points, seeds = (20, 20) if args.quick else (100, 100)
    runs = points * seeds
    lines = [
        f"# formationkit sweep: {runs} runs of fig3.6 (50 s, RK4 dt = 0.005, records every 0.05 s)",
        "",
        f"Machine: {machine()}.",  # the machine line of compare_benchmark.py
        "",
        "| sweep | workers | end to end | per run | loop of simulate, per run | ratio | "
        "peak RSS (largest process) | store |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for noisy in (False, True):
        single = loop_of_single_runs(noisy, 50 if args.quick else 200)
        for workers in args.workers:
            with tempfile.TemporaryDirectory() as tmp:
                m = run_sweep_command(Path(tmp), sweep_text(points, seeds, noisy), workers)
            per_run = m["wall"] / runs
            label = "noisy (own and relative position, 0.01)" if noisy else "noise-free"
            lines.append(
                f"| {label} | {workers or 'in-process'} | {m['wall']:.1f} s | "
                f"{per_run * 1e3:.2f} ms | {single * 1e3:.2f} ms | {single / per_run:.1f}x | "
                f"{m['peak_mib']:.0f} MiB | {m['store_mib']:.1f} MiB |"
            )
            print(lines[-1], flush=True)
    lines += [
        "",
        "End to end includes starting Python and JAX in the sweep and in each worker, planning "
        f"({points} scenario builds), compiling, running and writing. The loop baseline is "
        "run-only (its one compile is left out), so the ratio favours the loop.",
        "",
    ]
    args.out.write_text("\n".join(lines))
    print("\n".join(lines))


if __name__ == "__main__":
    main()
