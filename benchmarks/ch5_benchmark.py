"""The chapter-5 Monte Carlo and the 3D / five-vehicle scenarios: RK4 against the exponential
method, in one process.

    python benchmarks/ch5_benchmark.py [--runs 250 | --pick RUN ...] [--settings NAME ...]
        [--old-once] [--reference-dt 0.002] [--skip-monte-carlo] [--skip-scenarios]
        [--before REV] [--repeats 3] [--rounds 2] [--load NOTE] [--out FILE]

* Monte Carlo: the first ``--runs`` runs of ``examples/sweeps/ch5-monte-carlo.toml`` (the
  sweep's own points: the sample mode draws them in order), or the runs ``--pick`` names
  (say the ones a setting blew up), through the sweep machinery (``make_plan``,
  ``make_task``, ``run_chunk``: vmapped chunks of the sweep's 250 runs), once with the
  reference (RK4 at ``--reference-dt``, default 0.002, the sweep's earlier method) and once
  with each exponential setting; each is called once to
  compile, then timed. Agreement: the fraction of runs of layout quality >= 0.2 within 0.05
  / 0.1 / 0.2 m at t = 200 s, the 10 / 50 / 90 % settling-time quantiles, and, paired with
  RK4 run by run, the runs whose verdict at 0.05 m differs, the largest gap in the final
  error and the runs more than 0.01 m apart, with the sampling error (1 sd) of the statistics
  at this many runs and at 10^4. The settings are :data:`SETTINGS`.
* ``ch5-3d`` and ``ch5-five-vehicles``: the shipped adaptive method against the exponential
  method (the setting :data:`CHOSEN`) over 200 s, on the first call (compile included) and
  the fastest of ``--repeats`` calls after it, and both against the adaptive reference at
  rtol 1e-10 over the first 20 s; with ``--before REV``, first the shipped method at git
  revision ``REV`` too (a child process on a worktree of it), the speed-ups relative to it,
  the two alternated ``--rounds`` times (this machine's speed changes from one process to
  the next).

Writes the Markdown table to ``benchmarks/results-ch5.md`` (or ``--out``), with the machine.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
import tomllib
from pathlib import Path

import numpy as np

import formationkit  # noqa: F401  (its XLA options are set before machine() starts jax's backend)

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
sys.path.insert(0, str(HERE))
SWEEP = ROOT / "examples" / "sweeps" / "ch5-monte-carlo.toml"


def exponential(
    dt: float, fine_until: float, medium_dt=None, medium_until: float = 0.0, tolerance=None
):
    """The overrides of the exponential method at ``dt``: RK4 sub-steps of 0.002 s until
    ``fine_until``, ETDRK4 sub-steps of ``medium_dt`` until ``medium_until``, and with a
    ``tolerance`` the error control of its ETDRK4 steps at ``rtol = atol = tolerance``."""
    sets = ["simulation.method=exponential", f"simulation.dt={dt}", "simulation.fine_dt=0.002",
            f"simulation.fine_until={fine_until}"]  # fmt: skip
    if medium_dt is not None:
        sets += [f"simulation.medium_dt={medium_dt}", f"simulation.medium_until={medium_until}"]
    if tolerance is not None:
        sets += [f"simulation.rtol={tolerance}", f"simulation.atol={tolerance}"]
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
    if "simulation.rtol" in v:
        text += f", error control {v['simulation.rtol']}"
    return text


SETTINGS = {
    "previous": exponential(0.25, 20.0),
    "graded": exponential(0.1, 5.0, 0.01, 20.0),
    "graded-dt0.25": exponential(0.25, 5.0, 0.01, 20.0),
    "graded-coarse": exponential(0.25, 2.0, 0.05, 20.0),
    "controlled": exponential(0.1, 5.0, 0.01, 20.0, tolerance=1e-5),
    "controlled-1e-4": exponential(0.1, 5.0, 0.01, 20.0, tolerance=1e-4),
    "controlled-dt0.25": exponential(0.25, 5.0, 0.01, 20.0, tolerance=1e-5),
    "sweep": [s for s in tomllib.loads(SWEEP.read_text())["set"] if "save_dt" not in s],
}
for _until in ("0.5", "1"):  # the sweep's setting with a shorter RK4 start
    SETTINGS[f"sweep-fine-{_until}s"] = [
        f"simulation.fine_until={_until}" if s.startswith("simulation.fine_until=") else s
        for s in SETTINGS["sweep"]
    ]
"""The exponential settings measured (``--settings`` picks some by name); ``sweep`` is the
setting of examples/sweeps/ch5-monte-carlo.toml."""
CHOSEN = "sweep"
"""The setting run on ch5-3d and ch5-five-vehicles too."""
LEVELS = (0.05, 0.1, 0.2)
CHUNK = 250
"""Runs in a chunk, as the sweep file's ``chunk_size``: the error control's cost grows with
the rejected runs of a chunk."""


def _sweep_file(folder: str, sets: list[str], samples: int, chunk: int) -> Path:
    """The sweep file with its ``set`` replaced by ``sets`` (and ``save_dt = 0.5``)."""
    text = SWEEP.read_text()
    text = text.replace("samples = 10000", f"samples = {samples}")
    text = text.replace("chunk_size = 250", f"chunk_size = {chunk}")
    head, tail = text.split("\nset = [", 1)
    tail = tail.split("]\n", 1)[1]
    quoted = ", ".join(f'"{s}"' for s in ["simulation.save_dt=0.5", *sets])
    path = Path(folder) / "ch5-sample.toml"
    path.write_text(f"{head}\nset = [{quoted}]\n{tail}")
    return path


def _plan(runs: int, sets: list[str]):
    from formationkit.sweep import load_sweep, make_plan

    with tempfile.TemporaryDirectory() as folder:
        path = _sweep_file(folder, sets, runs, min(CHUNK, runs))
        sweep, _, _ = load_sweep(path)
        return make_plan(sweep, str(path), folder=SWEEP.parent)


def _picked_tasks(picked: list[int], sets: list[str]):
    """``(tasks, stations)`` of the sweep's runs ``picked``: their points drawn as the plan
    draws them (one point a run: the sweep has one seed), built as the plan builds them
    (:func:`formationkit.sweep.builds.build_points`, the start included) for those runs only
    (not all 10^4), in chunks of :data:`CHUNK`."""
    from formationkit.scenarios import resolve
    from formationkit.scenarios.build import build
    from formationkit.scenarios.schema import apply_overrides, parse_toml, validate
    from formationkit.sweep import load_sweep
    from formationkit.sweep.builds import build_points
    from formationkit.sweep.execute import ChunkTask
    from formationkit.sweep.points import base_value, points

    with tempfile.TemporaryDirectory() as folder:
        path = _sweep_file(folder, sets, max(picked) + 1, CHUNK)
        sweep, _, _ = load_sweep(path)
    source, text = resolve(sweep.base)
    data = apply_overrides(parse_toml(text, source), sweep.set, source)
    scenario = validate(data, source)
    base = build(scenario, source)
    bases = {key: base_value(key, data, scenario, base) for key in sweep.vary}
    drawn = points(sweep, bases, str(path))
    builds = build_points([drawn[r] for r in picked], list(sweep.vary), data, source, str(path))
    tasks = []
    for first in range(0, len(picked), CHUNK):
        part = builds[first : first + CHUNK]
        tasks.append(ChunkTask(
            chunk=len(tasks), first=first, count=len(part), size=len(part),
            loops=[b.loop for b in part], loop_of=np.arange(len(part)), batched_loop=True,
            states0=[b.state0 for b in part], x0=None, seeds=np.zeros(len(part), np.int64),
            run_kwargs=part[0].run_kwargs, transient=0.0, tolerance=sweep.tolerance,
            record_variables=(), record_stride=1,
        ))  # fmt: skip
    stations = np.stack([np.asarray(drawn[r]["world.stations"], dtype=float) for r in picked])
    return tasks, stations


def monte_carlo(runs, sets: list[str], warm: bool = True) -> dict:
    """The metrics of the first ``runs`` runs (an int) or of the runs listed, and the seconds
    of all their chunks: timed after a first call that compiles (``warm``), or on their
    only calls, compile included."""
    from formationkit.control.radical_axis import layout_quality
    from formationkit.sweep.execute import make_task, run_chunk

    if isinstance(runs, int):
        plan = _plan(runs, sets)
        tasks = [make_task(plan, c) for c in range(len(plan.chunks))]
        stations = np.asarray(plan.coords["world.stations"], dtype=float)
    else:
        tasks, stations = _picked_tasks(list(runs), sets)
    if warm:
        run_chunk(tasks[0])  # compile (every chunk of a plan is padded to one size)
    start = time.perf_counter()
    results = [run_chunk(task) for task in tasks]
    seconds = time.perf_counter() - start
    return {
        "seconds": seconds,
        "final": np.concatenate([r.metrics["final_tracking_error"] for r in results]),
        "settle": np.concatenate([r.metrics["tracking_settling_time"] for r in results]),
        "good": np.array([layout_quality(s) for s in stations]) >= 0.2,
        "failed": np.concatenate([r.failures["failed"] for r in results]),
    }


def statistics(r: dict) -> str:
    good, final, settle = r["good"], r["final"], r["settle"]
    fractions = " / ".join(f"{np.mean(final[good] < v):.3f}" for v in LEVELS)
    q = quantiles(settle, good)
    return f"{fractions} | {q[0]:.1f} / {q[1]:.1f} / {q[2]:.1f}"


def quantiles(settle, good):
    finite = np.isfinite(settle) & good
    if not finite.any():  # a few picked runs, none settled
        return np.full(3, np.nan)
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


def _built(name: str, *overrides: str):
    from formationkit.scenarios import load_scenario, resolve
    from formationkit.scenarios.build import build

    source, text = resolve(name)
    return build(load_scenario(text, source, list(overrides)), source)


def timed_method(name: str, *overrides: str, repeats: int = 1) -> tuple[float, float, dict]:
    """``(first, fastest, traces)`` of scenario ``name`` (with ``overrides``) over its 200 s:
    the seconds of its first call in this process (its compile included) and the fastest of
    ``repeats`` calls after it, and its :data:`GAP_NAMES` over the first 20 s, every 0.5 s."""
    from formationkit.sim import simulate

    b = _built(name, *overrides)
    kwargs = {**b.run_kwargs}
    kwargs.pop("seed")
    seconds = []
    for _ in range(1 + repeats):
        start = time.perf_counter()
        simulate(b.loop, b.state0, **kwargs)
        seconds.append(time.perf_counter() - start)
    run = simulate(b.loop, b.state0, **{**kwargs, "t1": 20.0, "save_dt": 0.5})
    return seconds[0], min(seconds[1:]), {k: np.asarray(run[k]) for k in GAP_NAMES}


def timed_before(name: str, revision: str, repeats: int = 1) -> tuple[float, float, dict]:
    """:func:`timed_method` of the shipped method at git ``revision``: this script in a child
    process on a worktree of that revision (its ``src`` first on the path), removed after."""
    import json
    import os
    import subprocess

    with tempfile.TemporaryDirectory() as folder:
        tree = Path(folder) / "tree"
        subprocess.run(["git", "-C", str(ROOT), "worktree", "add", "--detach", "-q", str(tree),
                        revision], check=True)  # fmt: skip
        try:
            from formationkit import SMALL_LOOP_FLAG

            env = {**os.environ, "PYTHONPATH": str(tree / "src")}
            # the XLA option this process's formationkit added: the revision's import decides
            env["XLA_FLAGS"] = env.get("XLA_FLAGS", "").replace(SMALL_LOOP_FLAG, "").strip()
            out = Path(folder) / "traces.npz"
            child = subprocess.run(
                [sys.executable, __file__, "--time-shipped", name, str(out),
                 "--repeats", str(repeats)],
                env=env, check=True, capture_output=True, text=True,
            )  # fmt: skip
            first, second = json.loads(child.stdout.strip().splitlines()[-1])
            with np.load(out) as saved:
                return first, second, dict(saved)
        finally:
            subprocess.run(["git", "-C", str(ROOT), "worktree", "remove", "--force", str(tree)],
                           check=True)  # fmt: skip


def scenario_rows(name: str, before: str | None = None, repeats: int = 1, rounds: int = 1):
    """The shipped adaptive method (and, with ``before``, the shipped method at that git
    revision, run first, in a child process) and the chosen exponential setting on
    ``name``: seconds over the scenario's 200 s, on the first call (compile included) and
    the fastest of ``repeats`` calls after it, the before and the shipped method alternated
    ``rounds`` times (the fastest over the rounds; the first call of the first round), and
    the largest gap to the rtol-1e-10 reference over 20 s (computed after the timings, by
    this tree's adaptive method)."""
    from formationkit.sim import Adaptive, simulate

    methods = {}
    for _ in range(rounds):
        timed = {}
        if before:
            timed[f"adaptive at {before} (before)"] = timed_before(name, before, repeats)
        timed["adaptive (shipped)"] = timed_method(name, repeats=repeats)
        for key, (first, fastest, traces) in timed.items():
            earlier = methods.get(key, (first, fastest, traces))
            methods[key] = (earlier[0], min(earlier[1], fastest), traces)
    chosen = [*SETTINGS[CHOSEN], "simulation.save_dt=0.5"]
    methods[label(SETTINGS[CHOSEN])] = timed_method(name, *chosen, repeats=repeats)
    short = _built(name, "simulation.duration=20")
    tight = simulate(short.loop, short.state0, 20.0, 1e-4, save_dt=0.5,
                     solver=Adaptive(rtol=1e-10, atol=1e-12))  # fmt: skip
    base = next(iter(methods.values()))[1]
    rows = []
    for key, (first, seconds, traces) in methods.items():
        gap = max(float(np.abs(traces[k] - np.asarray(tight[k])).max()) for k in GAP_NAMES)
        rows.append(f"| {name} | {key} | {first:.2f} s | {seconds:.2f} s | "
                    f"{base / seconds:.1f} | {gap:.2g} m |")  # fmt: skip
    return rows


def main(argv=None) -> None:
    from engine_benchmark import machine

    parser = argparse.ArgumentParser()
    parser.add_argument("--runs", type=int, default=250)
    parser.add_argument(
        "--pick", type=int, nargs="*", help="these runs of the sweep instead of the first --runs"
    )
    parser.add_argument("--settings", nargs="*", default=list(SETTINGS), choices=list(SETTINGS))
    parser.add_argument("--skip-scenarios", action="store_true")
    parser.add_argument("--skip-monte-carlo", action="store_true")
    parser.add_argument(
        "--before", metavar="REV", help="also time the shipped method at this git revision"
    )
    parser.add_argument("--time-shipped", nargs=2, metavar=("NAME", "NPZ"), help=argparse.SUPPRESS)
    parser.add_argument(
        "--repeats", type=int, default=3, help="scenarios: the fastest of this many calls"
    )
    parser.add_argument(
        "--rounds", type=int, default=2, help="scenarios: before and shipped alternated"
    )
    parser.add_argument(
        "--old-once",
        action="store_true",
        help="time RK4 on its only call, compile included (large --runs)",
    )
    parser.add_argument(
        "--reference-dt", default="0.002", help="RK4's step for the Monte Carlo's reference"
    )
    parser.add_argument("--load", default="", help="a note on the machine's load")
    parser.add_argument("--out", type=Path, default=HERE / "results-ch5.md")
    args = parser.parse_args(argv)
    if args.time_shipped:  # the child of timed_before: this tree's formationkit is the old one
        import json

        name, npz = args.time_shipped
        first, second, traces = timed_method(name, repeats=args.repeats)
        np.savez(npz, **traces)
        print(json.dumps([first, second]))
        return
    lines = [f"# Chapter 5: RK4 against the exponential method\n\nmachine: {machine()}"
             f"{' (' + args.load + ')' if args.load else ''}\n"]  # fmt: skip
    if not args.skip_monte_carlo:
        runs = args.pick or args.runs
        n = len(runs) if args.pick else runs
        which = (f"runs {', '.join(map(str, runs))}" if args.pick
                 else f"the first {n} runs")  # fmt: skip
        lines += [f"## Monte Carlo, {which} of {SWEEP.name} (chunks of {CHUNK}, 200 s)\n",
                  "| method | seconds | runs/s | 10^4 runs (projected) | speed-up | within 0.05 / "
                  "0.1 / 0.2 m (quality >= 0.2) | settling 10 / 50 / 90 % (s) | verdict at "
                  "0.05 m differs | largest gap in the final error (m) | runs > 0.01 m apart "
                  "| blew up |",
                  "|---|---|---|---|---|---|---|---|---|---|---|"]  # fmt: skip
        reference = ["simulation.method=rk4", f"simulation.dt={args.reference_dt}"]
        old = monte_carlo(runs, reference, warm=not args.old_once)
        once = " (one call, compile included)" if args.old_once else ""
        results = {f"RK4 dt {args.reference_dt} (reference){once}": old}
        for name in args.settings:
            results[label(SETTINGS[name])] = monte_carlo(runs, SETTINGS[name])
        for key, r in results.items():
            flips = int(np.sum((r["final"] < 0.05) != (old["final"] < 0.05)))
            gap = np.abs(r["final"] - old["final"])
            apart = int(np.sum(~(gap <= 0.01)))  # NaN (blew up) counts as apart
            lines.append(f"| {key} | {r['seconds']:.1f} | {n / r['seconds']:.1f} | "
                         f"{1e4 * r['seconds'] / n:.0f} s | {old['seconds'] / r['seconds']:.1f} | "
                         f"{statistics(r)} | {flips} | {np.nanmax(gap):.3g} | {apart} | "
                         f"{int(r['failed'].sum())} |")  # fmt: skip
            print(lines[-1], flush=True)
        lines += ["\nSampling error (1 sd) of the fractions and quantiles, from the RK4 sample: "
                  f"at {n} runs {sampling_error(old, n)}; at 10^4 runs "
                  f"{sampling_error(old, 10_000)}."]  # fmt: skip
        print(lines[-1], flush=True)
    if not args.skip_scenarios:
        lines += ["\n## ch5-3d and ch5-five-vehicles, 200 s (gap: the largest in "
                  f"{', '.join(GAP_NAMES)} to the rtol 1e-10 reference over 20 s, every 0.5 s)\n",
                  "| scenario | method | first call (compile included) | seconds | speed-up "
                  "| gap |",
                  "|---|---|---|---|---|---|"]  # fmt: skip
        for name in ("ch5-3d", "ch5-five-vehicles"):
            rows = scenario_rows(name, args.before, args.repeats, args.rounds)
            lines += rows
            print("\n".join(rows), flush=True)
    args.out.write_text("\n".join(lines) + "\n")
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
