"""The shipped fixed step of every noise-free chapter-5 scenario, and the exponential method,
against the adaptive reference.

    python examples/ch5_step_study.py [--exponential-only] [DURATION] [SCENARIO ...]

The reference is diffrax (Tsit5, rtol 1e-10, atol 1e-12) on the covariance form
(5.14)-(5.15) as printed, with the resets of (5.16) and the switches of the bound (5.15)
located as events (``formationkit.sim.adaptive``); a second reference at rtol 1e-8 shows
how far the reference itself is settled. The shipped setting, RK4 on the information form,
runs at dt = 0.002, 0.001 (shipped) and 0.0005. For each run the script prints, as
Markdown, the largest gap to the reference over the run in the plotted quantities
(``||p_A - p_A*||``, ``||p_A - p_hat_A||``, ``e_hat``, ``p_hat_N``), where it occurs, the
largest gap after t = 20 s, and the observed order ``log2(gap(2 dt) / gap(dt))`` of the
late gap. The exponential method (ETDRK4 on the generator (5.33)-(5.34),
``formationkit.sim.solvers.Exponential``) runs at the setting of the chapter-5 Monte Carlo
(:data:`EXPONENTIAL`, read from its sweep file), recorded every 0.5 s (as the sweep) and
compared with the reference at those times;
``--exponential-only`` skips the RK4 rows and the second reference. DURATION defaults to
each scenario's own (200 s). The noisy Cases 5-6 (``fig5.12``, ``fig5.14``,
``ch5-case5-sd``, ``ch5-case6-sd``) have no event-located reference (the adaptive method
takes no noise); their noise-free loops are ``fig5.4`` and ``ch5-case6-clean``.
"""

from __future__ import annotations

import sys
import time
import tomllib
from pathlib import Path

import numpy as np

SCENARIOS = (
    "fig5.4",
    "fig5.6",
    "fig5.8",
    "fig5.10",
    "ch5-case6-clean",
    "ch5-3d",
    "ch5-five-vehicles",
)
STEPS = (2e-3, 1e-3, 5e-4)
LATE = 20.0
SWEEP = Path(__file__).resolve().parent / "sweeps" / "ch5-monte-carlo.toml"
EXPONENTIAL = tuple(tomllib.loads(SWEEP.read_text())["set"])
"""The setting of the chapter-5 Monte Carlo (examples/sweeps/ch5-monte-carlo.toml, measured in
benchmarks/results-ch5.md): the exponential method on its graded schedule, recorded every
0.5 s."""


def plotted(run) -> dict:
    """The quantities the chapter-5 figures plot, as arrays with time first."""
    return {
        "||p_A - p_A*||": np.asarray(run["tracking_error"]),
        "||p_A - p_hat_A||": np.linalg.norm(
            np.asarray(run["position"]) - np.asarray(run["p_hat_A"]), axis=-1
        ),
        "e_hat": np.asarray(run["e_hat"]),
        "p_hat_N": np.asarray(run["p_hat_N"]),
    }


def gaps(run, reference, times) -> tuple[float, float, float]:
    """(largest gap, its time, largest gap after LATE) over every plotted quantity, at the
    run's record times (a subset of the reference's)."""
    same = np.searchsorted(times, np.asarray(run.time) - 1e-9)
    at_times = times[same]
    np.testing.assert_allclose(at_times, np.asarray(run.time), atol=1e-9)
    a, b = plotted(run), {k: v[same] for k, v in plotted(reference).items()}
    per_time = np.max(
        [np.abs(a[k] - b[k]).reshape(len(at_times), -1).max(axis=1) for k in a], axis=0
    )
    k = int(np.argmax(per_time))
    return float(per_time[k]), float(at_times[k]), float(per_time[at_times >= LATE].max())


def main(argv: list[str]) -> None:
    from formationkit.scenarios import load_scenario, resolve
    from formationkit.scenarios.build import build
    from formationkit.sim import Adaptive, simulate

    only_exponential = "--exponential-only" in argv
    argv = [a for a in argv if a != "--exponential-only"]
    duration = float(argv[0]) if argv else None
    names = argv[1:] or SCENARIOS
    print("| scenario | run | largest gap | at t | gap after 20 s | order (late) | time |")
    print("|---|---|---|---|---|---|---|")
    for name in names:
        source, text = resolve(name)
        extra = [] if duration is None else [f"simulation.duration={duration}"]

        def built(*overrides, text=text, source=source, extra=extra):
            return build(load_scenario(text, source, [*extra, *overrides]), source)

        cov = built("law.form=covariance")
        T = float(cov.run_kwargs["t1"])
        refs = {}
        for rtol in (1e-10,) if only_exponential else (1e-10, 1e-8):
            start = time.perf_counter()
            refs[rtol] = simulate(
                cov.loop,
                cov.state0,
                T,
                1e-4,
                save_dt=0.1,
                solver=Adaptive(rtol=rtol, atol=rtol * 1e-2),
            )
            refs[rtol].attrs["seconds"] = time.perf_counter() - start
        reference = refs[1e-10]
        times = np.asarray(reference.time)
        jumps = reference.attrs["located_jumps"]
        if not only_exponential:
            big, at, late = gaps(refs[1e-8], reference, times)
            print(
                f"| {name} | reference rtol 1e-8 ({jumps} located jumps at 1e-10, "
                f"{reference.attrs['seconds']:.0f} s) | {big:.3g} | {at:.1f} | {late:.3g} | | "
                f"{refs[1e-8].attrs['seconds']:.0f} s |"
            )
        shipped = built()
        late_gaps = []
        for dt in () if only_exponential else STEPS:
            start = time.perf_counter()
            run = simulate(shipped.loop, shipped.state0, T, dt, save_dt=0.1)
            seconds = time.perf_counter() - start
            big, at, late = gaps(run, reference, times)
            order = f"{np.log2(late_gaps[-1] / late):.2f}" if late_gaps else ""
            late_gaps.append(late)
            mark = " (shipped)" if dt == shipped.run_kwargs["dt"] else ""
            print(
                f"| {name} | RK4 dt = {dt:g}{mark} | {big:.3g} | {at:.1f} | {late:.3g} | "
                f"{order} | {seconds:.1f} s |",
                flush=True,
            )
        fast = built(*EXPONENTIAL)
        kwargs = {k: v for k, v in fast.run_kwargs.items() if k != "seed"}
        simulate(fast.loop, fast.state0, **kwargs)  # compile
        start = time.perf_counter()
        run = simulate(fast.loop, fast.state0, **kwargs)
        seconds = time.perf_counter() - start
        big, at, late = gaps(run, reference, times)
        print(
            f"| {name} | exponential (the Monte Carlo's) | {big:.3g} | {at:.1f} | {late:.3g} | | "
            f"{seconds:.1f} s |",
            flush=True,
        )


if __name__ == "__main__":
    main(sys.argv[1:])
