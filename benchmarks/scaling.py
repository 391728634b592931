"""What a run costs as the formation and the number of runs grow: the curves of docs/performance.md.

Measured in one process, each against a baseline of the same run:

* one run: ``simulate`` run-only of the regulation law (3.24) on a chain MPF (edges (i, i-1)
  and (i, i-2), gains 2, RK4 dt = 0.01 for 50 s, records every 0.1 s) for N from 5 to 5000,
  beside a bare ``jax.lax.scan`` RK4 of the same law written by hand;
* many runs: the cost per run of ``simulate_batch`` of fig3.6 (50 s, its own dt) against the
  batch size B from 1 to 1024, beside a loop of single ``simulate`` calls.

    python benchmarks/scaling.py              # writes docs/performance-scaling.png and a table
    python benchmarks/scaling.py --quick      # fewer points
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
DOCS = HERE.parent / "docs"


def best(f, reps: int = 5) -> float:
    f()
    times = []
    for _ in range(reps):
        start = time.perf_counter()
        f()
        times.append(time.perf_counter() - start)
    return min(times)


def chain(n: int):
    from formationkit.control import FormationProblem, FormationSpec, InitialState, LeaderMotion
    from formationkit.control.regulation import RegulationLaw
    from formationkit.references import Reference
    from formationkit.scenarios.build import compose

    edges = [(2, 1)] + [e for i in range(3, n + 1) for e in ((i, i - 1), (i, i - 2))]
    shape = np.array([[-float(i), float(i % 2)] for i in range(n)])
    spec = FormationSpec(tuple(edges), shape)
    start = shape + 0.05 * np.random.default_rng(0).normal(size=shape.shape)
    motion = LeaderMotion(Reference.from_strings(["0.5*t", "0.25*t"]))
    problem = FormationProblem(spec, motion, InitialState(start))
    return compose(RegulationLaw, problem, {"gains": [2.0] * n})


def bare_chain(loop, n: int):
    """The chain law written by hand: v_1 = -k (p_1 - p_1*), v_i = k ((p_{i-1} - p_i) - r_i*)."""
    import jax
    import jax.numpy as jnp

    k = 2.0
    rstar = jnp.asarray(loop.law.desired_relative)
    chain_of = jnp.arange(n - 1)

    def f(t, p):
        lead = -k * (p[0] - jnp.array([0.5, 0.25]) * t)
        return jnp.concatenate([lead[None], k * ((p[chain_of] - p[1:]) - rstar[1:])])

    @jax.jit
    def run(p0):
        dt = 0.01

        def step(p, i):
            t = i * dt
            k1 = f(t, p)
            k2 = f(t + dt / 2, p + dt / 2 * k1)
            k3 = f(t + dt / 2, p + dt / 2 * k2)
            k4 = f(t + dt, p + dt * k3)
            return p + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4), None

        def save(p, s):
            p, _ = jax.lax.scan(step, p, s * 10 + jnp.arange(10))
            return p, p

        return jax.lax.scan(save, p0, jnp.arange(500))[1]

    return run


def one_run_curve(sizes) -> list[dict]:
    from formationkit.sim import simulate

    rows = []
    for n in sizes:
        loop, state0 = chain(n)
        t_sim = best(lambda lp=loop, s=state0: simulate(lp, s, 50.0, 0.01, save_dt=0.1))
        run = bare_chain(loop, n)
        p0 = state0[0]["position"]
        t_bare = best(lambda r=run, p=p0: r(p).block_until_ready())
        rows.append({"N": n, "simulate": t_sim, "bare": t_bare})
        print(f"N = {n}: simulate {t_sim * 1e3:.2f} ms, bare {t_bare * 1e3:.2f} ms", flush=True)
    return rows


def many_runs_curve(batches) -> list[dict]:
    import jax.numpy as jnp

    from formationkit.scenarios import load_scenario, resolve
    from formationkit.scenarios.build import build
    from formationkit.sim import simulate, simulate_batch

    source, text = resolve("fig3.6")
    b = build(load_scenario(text, source), source)
    kw = {k: b.run_kwargs[k] for k in ("t1", "dt", "save_dt")}
    p0 = np.asarray(b.state0[0]["position"])
    t_single = best(lambda: simulate(b.loop, b.state0, **kw))
    rows = []
    rng = np.random.default_rng(0)
    for size in batches:
        starts = jnp.asarray(p0[None] + 0.05 * rng.normal(size=(size, *p0.shape)))
        states = ({"position": starts}, {})
        t = best(lambda s=states: simulate_batch(b.loop, s, **kw), reps=3)
        rows.append({"B": size, "per_run": t / size, "single": t_single})
        print(
            f"B = {size}: {t / size * 1e3:.3f} ms a run (single {t_single * 1e3:.3f})", flush=True
        )
    return rows


def plot(one, many, path: Path, title: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (a, b) = plt.subplots(1, 2, figsize=(11, 4.2))
    n = [r["N"] for r in one]
    a.loglog(n, [r["simulate"] for r in one], "o-", label="simulate (run only)")
    a.loglog(n, [r["bare"] for r in one], "s--", label="bare lax.scan, same law")
    a.set_xlabel("agents N")
    a.set_ylabel("seconds per 50 s run (5000 RK4 steps)")
    a.set_title("one run, chain MPF, regulation law (3.24)")
    a.grid(True, which="both", alpha=0.3)
    a.legend()
    bs = [r["B"] for r in many]
    b.loglog(bs, [r["per_run"] * 1e3 for r in many], "o-", label="simulate_batch, per run")
    b.axhline(many[0]["single"] * 1e3, color="grey", ls="--", label="one simulate call")
    b.set_xlabel("runs in the batch B")
    b.set_ylabel("milliseconds per run")
    b.set_title("many runs, fig3.6 (N = 5, 10000 RK4 steps)")
    b.grid(True, which="both", alpha=0.3)
    b.legend()
    fig.suptitle(title, fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=110)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true")
    parser.add_argument("--out", type=Path, default=DOCS / "performance-scaling.png")
    args = parser.parse_args()
    import formationkit  # noqa: F401

    sizes = [5, 50, 500] if args.quick else [5, 20, 50, 100, 200, 500, 1000, 2000, 5000]
    batches = [1, 16, 256] if args.quick else [1, 4, 16, 64, 256, 1024]
    from compare_benchmark import machine

    title = machine()
    one = one_run_curve(sizes)
    many = many_runs_curve(batches)
    plot(one, many, args.out, title)
    print(f"\nMachine: {title}\n")
    print("| N | simulate [ms] | bare [ms] | ratio | per agent-step [ns] |")
    print("|---|---|---|---|---|")
    for r in one:
        per = r["simulate"] / (5000 * r["N"]) * 1e9
        print(
            f"| {r['N']} | {r['simulate'] * 1e3:.2f} | {r['bare'] * 1e3:.2f} | "
            f"{r['simulate'] / r['bare']:.2f} | {per:.1f} |"
        )
    print("\n| B | per run [ms] | one simulate call [ms] | speed-up |")
    print("|---|---|---|---|")
    for r in many:
        print(
            f"| {r['B']} | {r['per_run'] * 1e3:.3f} | {r['single'] * 1e3:.3f} | "
            f"{r['single'] / r['per_run']:.1f}x |"
        )
    print(f"\nwrote {args.out}")


if __name__ == "__main__":
    main()
