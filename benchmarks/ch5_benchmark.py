"""The chapter-5 Monte Carlo and the 3D / five-vehicle scenarios: RK4 against the exponential
method, in one process.

    python benchmarks/ch5_benchmark.py [--runs 250] [--settings NAME ...] [--old-once]
        [--skip-monte-carlo] [--skip-scenarios] [--load NOTE] [--out FILE]

* Monte Carlo: the first ``--runs`` runs of ``examples/sweeps/ch5-monte-carlo.toml`` (the
  sweep's own points: the sample mode draws them in order) through the sweep machinery
  (``make_plan``, ``make_task``, ``run_chunk``: one vmapped chunk), once with today's method
  (RK4, dt = 0.002) and once with each exponential setting; each is called once to compile,
  then timed. Agreement: the fraction of runs of layout quality >= 0.2 within 0.05 / 0.1 /
  0.2 m at t = 200 s, the 10 / 50 / 90 % settling-time quantiles, and the runs whose verdict
  at 0.05 m differs (paired), with the sampling error (1 sd) of the statistics at this many
  runs and at 10^4. The settings are :data:`SETTINGS`.
* ``ch5-3d`` and ``ch5-five-vehicles``: the shipped adaptive method against the exponential
  method (the setting :data:`CHOSEN`) over 200 s, and both against the adaptive reference
  at rtol 1e-10 over the first 20 s.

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


def exponential(dt: float, fine_until: float, medium_dt=None, medium_until: float = 0.0):
    """The overrides of the exponential method at ``dt``: RK4 sub-steps of 0.002 s until
    ``fine_until``, ETDRK4 sub-steps of ``medium_dt`` until ``medium_until``."""
    sets = ["simulation.method=exponential", f"simulation.dt={dt}", "simulation.fine_dt=0.002",
            f"simulation.fine_until={fine_until}"]  # fmt: skip
    if medium_dt is not None:
        sets += [f"simulation.medium_dt={medium_dt}", f"simulation.medium_until={medium_until}"]
    return sets


def label(sets: list[str]) -> str:
    """``exponential dt 0.25, RK4 0.002 until 2 s, ETDRK4 0.05 until 20 s``."""
    v = dict(s.split("=", 1) for s in sets)
    text = f"exponential dt {v['simulation.dt']}, RK4 {v['simulation.fine_dt']} until " + (
        f"{float(v['simulation.fine_until']):g} s"
    )
    if "simulation.medium_dt" in v:
        text += (
            f", ETDRK4 {v['simulation.medium_dt']} until {float(v['simulation.medium_until']):g} s"
        )
    return text


SETTINGS = {
    "previous": exponential(0.25, 20.0),
    "graded": exponential(0.1, 5.0, 0.01, 20.0),
    "graded-dt0.25": exponential(0.25, 5.0, 0.01, 20.0),
    "graded-coarse": exponential(0.25, 2.0, 0.05, 20.0),
}
"""The exponential settings measured (``--settings`` picks some by name)."""
CHOSEN = "graded"
"""The setting of examples/sweeps/ch5-monte-carlo.toml, run on ch5-3d and ch5-five-vehicles."""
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


def monte_carlo(runs: int, sets: list[str], warm: bool = True) -> dict:
    """The chunk's metrics and seconds: timed after a first call that compiles (``warm``), or
    on its only call, compile included."""
    from formationkit.control.radical_axis import layout_quality
    from formationkit.sweep.execute import make_task, run_chunk

    plan = _plan(runs, sets)
    task = make_task(plan, 0)
    if warm:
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
    q = quantiles(settle, good)
    return f"{fractions} | {q[0]:.1f} / {q[1]:.1f} / {q[2]:.1f}"


def quantiles(settle, good):
    finite = np.isfinite(settle) & good
    return np.percentile(settle[finite], [10, 50, 90])


def sampling_error(r: dict, n: int) -> str:
    """One standard deviation of the fractions and settling quantiles of ``n`` runs: the
    binomial sd of each fraction, the bootstrap sd of each quantile (from this sample)."""
    good, final, settle = r["good"], r["final"], r["settle"]
    share = good.mean()
    fr = [np.sqrt(p * (1 - p) / (n * share)) for p in (np.mean(final[good] < v) for v in LEVELS)]
    rng = np.random.default_rng(0)
    boot = [quantiles(settle[i], good[i]) for i in rng.integers(0, len(good), (200, len(good)))]
    qs = np.std(boot, axis=0) * np.sqrt(len(good) / n)
    return f"{' / '.join(f'{x:.3f}' for x in fr)} | {qs[0]:.1f} / {qs[1]:.1f} / {qs[2]:.1f}"


GAP_NAMES = ("position", "tracking_error", "p_hat_A", "e_hat", "p_hat_N")


def scenario_rows(name: str) -> list[str]:
    """The shipped adaptive method and the chosen exponential setting on ``name``: seconds
    over the scenario's 200 s and the largest gap to the rtol-1e-10 reference over 20 s."""
    from formationkit.scenarios import load_scenario, resolve
    from formationkit.scenarios.build import build
    from formationkit.sim import Adaptive, simulate

    def built(*overrides: str):
        source, text = resolve(name)
        return build(load_scenario(text, source, list(overrides)), source)

    sets = [*SETTINGS[CHOSEN], "simulation.save_dt=0.5"]
    shipped, new = built(), built(*sets)
    methods = {"adaptive (shipped)": shipped, label(SETTINGS[CHOSEN]): new}
    timings, gaps = {}, {}
    short = built("simulation.duration=20")
    tight = simulate(short.loop, short.state0, 20.0, 1e-4, save_dt=0.5,
                     solver=Adaptive(rtol=1e-10, atol=1e-12))  # fmt: skip
    for key, b in methods.items():
        kwargs = {**b.run_kwargs}
        kwargs.pop("seed")
        simulate(b.loop, b.state0, **kwargs)  # compile (the run's own shapes)
        start = time.perf_counter()
        simulate(b.loop, b.state0, **kwargs)
        timings[key] = time.perf_counter() - start
        run = simulate(b.loop, b.state0, **{**kwargs, "t1": 20.0, "save_dt": 0.5})
        gaps[key] = max(float(np.abs(np.asarray(run[k]) - np.asarray(tight[k])).max())
                        for k in GAP_NAMES)  # fmt: skip
    base = timings["adaptive (shipped)"]
    return [f"| {name} | {key} | {seconds:.2f} s | {base / seconds:.1f} | {gaps[key]:.2g} m |"
            for key, seconds in timings.items()]  # fmt: skip


def main(argv=None) -> None:
    from engine_benchmark import machine

    parser = argparse.ArgumentParser()
    parser.add_argument("--runs", type=int, default=250)
    parser.add_argument("--settings", nargs="*", default=list(SETTINGS), choices=list(SETTINGS))
    parser.add_argument("--skip-scenarios", action="store_true")
    parser.add_argument("--skip-monte-carlo", action="store_true")
    parser.add_argument(
        "--old-once",
        action="store_true",
        help="time RK4 on its only call, compile included (large --runs)",
    )
    parser.add_argument("--load", default="", help="a note on the machine's load")
    parser.add_argument("--out", type=Path, default=HERE / "results-ch5.md")
    args = parser.parse_args(argv)
    lines = [f"# Chapter 5: RK4 against the exponential method\n\nmachine: {machine()}"
             f"{' (' + args.load + ')' if args.load else ''}\n"]  # fmt: skip
    if not args.skip_monte_carlo:
        n = args.runs
        lines += [f"## Monte Carlo, the first {n} runs of {SWEEP.name} (one chunk, 200 s)\n",
                  "| method | seconds | runs/s | 10^4 runs (projected) | speed-up | within 0.05 / "
                  "0.1 / 0.2 m (quality >= 0.2) | settling 10 / 50 / 90 % (s) | verdict at "
                  "0.05 m differs | blew up |",
                  "|---|---|---|---|---|---|---|---|---|"]  # fmt: skip
        old = monte_carlo(n, OLD, warm=not args.old_once)
        once = " (one call, compile included)" if args.old_once else ""
        results = {f"RK4 dt 0.002 (today){once}": old}
        for name in args.settings:
            results[label(SETTINGS[name])] = monte_carlo(n, SETTINGS[name])
        for key, r in results.items():
            flips = int(np.sum((r["final"] < 0.05) != (old["final"] < 0.05)))
            lines.append(f"| {key} | {r['seconds']:.1f} | {n / r['seconds']:.1f} | "
                         f"{1e4 * r['seconds'] / n:.0f} s | {old['seconds'] / r['seconds']:.1f} | "
                         f"{statistics(r)} | {flips} | {int(r['failed'].sum())} |")  # fmt: skip
            print(lines[-1], flush=True)
        lines += ["\nSampling error (1 sd) of the fractions and quantiles, from the RK4 sample: "
                  f"at {n} runs {sampling_error(old, n)}; at 10^4 runs "
                  f"{sampling_error(old, 10_000)}."]  # fmt: skip
        print(lines[-1], flush=True)
    if not args.skip_scenarios:
        lines += ["\n## ch5-3d and ch5-five-vehicles, 200 s (gap: the largest in "
                  f"{', '.join(GAP_NAMES)} to the rtol 1e-10 reference over 20 s, every 0.5 s)\n",
                  "| scenario | method | seconds | speed-up | gap |",
                  "|---|---|---|---|---|"]  # fmt: skip
        for name in ("ch5-3d", "ch5-five-vehicles"):
            lines += scenario_rows(name)
            print("\n".join(lines[-2:]), flush=True)
    args.out.write_text("\n".join(lines) + "\n")
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
