"""The chapter-5 Monte Carlo and the 3D / five-vehicle scenarios: RK4 against the exponential
method, in one process.

    python benchmarks/ch5_benchmark.py [--runs 250] [--skip-scenarios] [--out FILE]

* Monte Carlo: the first ``--runs`` runs of ``examples/sweeps/ch5-monte-carlo.toml`` (the
  sweep's own points: the sample mode draws them in order) through the sweep machinery
  (``make_plan``, ``make_task``, ``run_chunk``: one vmapped chunk), once with today's method
  (RK4, dt = 0.002) and once with each exponential setting; each is called once to compile,
  then timed. Agreement: the fraction of runs of layout quality >= 0.2 within 0.05 / 0.1 /
  0.2 m at t = 200 s, the 10 / 50 / 90 % settling-time quantiles, and the runs whose verdict
  at 0.05 m differs (paired).
* ``ch5-3d`` and ``ch5-five-vehicles``: the shipped adaptive method against the exponential
  method over 200 s, and both against the adaptive reference at rtol 1e-10 over the first 20 s.

Writes the Markdown table to ``benchmarks/results-ch5.md`` (or ``--out``), with the machine.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
sys.path.insert(0, str(HERE))
SWEEP = ROOT / "examples" / "sweeps" / "ch5-monte-carlo.toml"
OLD = ["simulation.method=rk4", "simulation.dt=0.002"]
SETTINGS = {
    "exponential dt 0.25, fine 0.002 until 10 s": [
        "simulation.method=exponential", "simulation.dt=0.25", "simulation.fine_dt=0.002",
        "simulation.fine_until=10.0",
    ],
    "exponential dt 0.25, fine 0.002 until 20 s": [
        "simulation.method=exponential", "simulation.dt=0.25", "simulation.fine_dt=0.002",
        "simulation.fine_until=20.0",
    ],
}  # fmt: skip
LEVELS = (0.05, 0.1, 0.2)


def _plan(runs: int, sets: list[str]):
    from formationkit.sweep import load_sweep, make_plan

    text = SWEEP.read_text()
    text = text.replace("samples = 10000", f"samples = {runs}")
    text = text.replace("chunk_size = 250", f"chunk_size = {runs}")
    head, tail = text.split("\nset = [", 1)
    tail = tail.split("]\n", 1)[1]
    quoted = ", ".join(f'"{s}"' for s in ["simulation.save_dt=0.5", *sets])
    text = f"{head}\nset = [{quoted}]\n{tail}"
    with tempfile.TemporaryDirectory() as folder:
        path = Path(folder) / "ch5-sample.toml"
        path.write_text(text)
        sweep, _, _ = load_sweep(path)
        return make_plan(sweep, str(path), folder=SWEEP.parent)


def monte_carlo(runs: int, sets: list[str]) -> dict:
    from formationkit.control.radical_axis import layout_quality
    from formationkit.sweep.execute import make_task, run_chunk

    plan = _plan(runs, sets)
    task = make_task(plan, 0)
    run_chunk(task)  # compile
    start = time.perf_counter()
    result = run_chunk(task)
    seconds = time.perf_counter() - start
    stations = np.asarray(plan.coords["world.stations"], dtype=float)
    return {
        "seconds": seconds,
        "final": result.metrics["final_tracking_error"],
        "settle": result.metrics["tracking_settling_time"],
        "good": np.array([layout_quality(s) for s in stations]) >= 0.2,
        "failed": result.failures["failed"],
    }


def statistics(r: dict) -> str:
    good, final, settle = r["good"], r["final"], r["settle"]
    fractions = " / ".join(f"{np.mean(final[good] < v):.3f}" for v in LEVELS)
    finite = np.isfinite(settle) & good
    q = np.percentile(settle[finite], [10, 50, 90])
    return f"{fractions} | {q[0]:.1f} / {q[1]:.1f} / {q[2]:.1f}"


def scenario_rows(name: str) -> list[str]:
    from formationkit.scenarios import load_scenario, resolve
    from formationkit.scenarios.build import build
    from formationkit.sim import Adaptive, Exponential, simulate

    def built(scenario: str, *overrides: str):
        source, text = resolve(scenario)
        return build(load_scenario(text, source, list(overrides)), source)

    rows = []
    shipped = built(name)
    kwargs = {**shipped.run_kwargs}
    kwargs.pop("seed")
    new = Exponential(fine_steps=125, fine_until=20.0)
    timings = {}
    methods = (("adaptive (shipped)", kwargs["solver"], kwargs["dt"]),
               ("exponential dt 0.25, fine 0.002 until 20 s", new, 0.25))  # fmt: skip
    for label, solver, dt in methods:
        args = {**kwargs, "solver": solver, "dt": dt}
        if dt == 0.25:  # records on the coarse grid
            args["save_dt"] = 0.5
        simulate(shipped.loop, shipped.state0, **{**args, "t1": 1.0})  # compile
        start = time.perf_counter()
        simulate(shipped.loop, shipped.state0, **args)
        timings[label] = time.perf_counter() - start
    short = built(name, "simulation.duration=20")
    tight = simulate(short.loop, short.state0, 20.0, 1e-4, save_dt=0.1,
                     solver=Adaptive(rtol=1e-10, atol=1e-12))  # fmt: skip
    gaps = {}
    methods = (("adaptive (shipped)", kwargs["solver"], kwargs["dt"]),
               ("exponential dt 0.25, fine 0.002 until 20 s", new, 0.25))  # fmt: skip
    for label, solver, dt in methods:
        run = simulate(short.loop, short.state0, 20.0, dt, save_dt=0.25 if dt == 0.25 else 0.1,
                       solver=solver)  # fmt: skip
        step = 1 if dt != 0.25 else None
        ref = {k: np.asarray(tight[k]) for k in ("position", "tracking_error", "p_hat_A")}
        if step is None:  # records every 0.25 s: the reference's at the same times
            idx = np.searchsorted(np.asarray(tight.time), np.asarray(run.time) - 1e-9)
            ref = {k: v[idx] for k, v in ref.items()}
        gaps[label] = max(float(np.abs(np.asarray(run[k]) - ref[k]).max()) for k in ref)
    base = timings["adaptive (shipped)"]
    for label, seconds in timings.items():
        rows.append(f"| {name} | {label} | {seconds:.2f} s | {base / seconds:.1f} | "
                    f"{gaps[label]:.2g} m |")  # fmt: skip
    return rows


def main(argv=None) -> None:
    from engine_benchmark import machine

    parser = argparse.ArgumentParser()
    parser.add_argument("--runs", type=int, default=250)
    parser.add_argument("--skip-scenarios", action="store_true")
    parser.add_argument("--out", type=Path, default=HERE / "results-ch5.md")
    args = parser.parse_args(argv)
    host = machine()
    lines = [f"# Chapter 5: RK4 against the exponential method\n\nmachine: {host}\n",
             f"## Monte Carlo, the first {args.runs} runs of {SWEEP.name} (one chunk, 200 s)\n",
             "| method | seconds | runs/s | speed-up | within 0.05 / 0.1 / 0.2 m (quality >= "
             "0.2) | settling 10 / 50 / 90 % (s) | verdict at 0.05 m differs | blew up |",
             "|---|---|---|---|---|---|---|---|"]  # fmt: skip
    old = monte_carlo(args.runs, OLD)
    results = {"RK4 dt 0.002 (today)": old}
    for label, sets in SETTINGS.items():
        results[label] = monte_carlo(args.runs, sets)
    for label, r in results.items():
        flips = int(np.sum((r["final"] < 0.05) != (old["final"] < 0.05)))
        lines.append(f"| {label} | {r['seconds']:.1f} | {args.runs / r['seconds']:.1f} | "
                     f"{old['seconds'] / r['seconds']:.1f} | {statistics(r)} | {flips} | "
                     f"{int(r['failed'].sum())} |")  # fmt: skip
        print(lines[-1], flush=True)
    if not args.skip_scenarios:
        lines += ["\n## ch5-3d and ch5-five-vehicles, 200 s (gap: the largest in position, "
                  "tracking error and p_hat_A to the rtol 1e-10 reference over 20 s)\n",
                  "| scenario | method | seconds | speed-up | gap |",
                  "|---|---|---|---|---|"]  # fmt: skip
        for name in ("ch5-3d", "ch5-five-vehicles"):
            lines += scenario_rows(name)
            print("\n".join(lines[-2:]), flush=True)
    args.out.write_text("\n".join(lines) + "\n")
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
