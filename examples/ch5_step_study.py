"""The shipped fixed step of every noise-free chapter-5 scenario against the adaptive reference.

    python examples/ch5_step_study.py [DURATION] [SCENARIO ...]

The reference is diffrax (Tsit5, rtol 1e-10, atol 1e-12) on the covariance form
(5.14)-(5.15) as printed, with the resets of (5.16) and the switches of the bound (5.15)
located as events (``formationkit.sim.adaptive``); a second reference at rtol 1e-8 shows
how far the reference itself is settled. The shipped setting, RK4 on the information form,
runs at dt = 0.002, 0.001 (shipped) and 0.0005. For each run the script prints, as
Markdown, the largest gap to the reference over the run in the plotted quantities
(``||p_A - p_A*||``, ``||p_A - p_hat_A||``, ``e_hat``, ``p_hat_N``), where it occurs, the
largest gap after t = 20 s, and the observed order ``log2(gap(2 dt) / gap(dt))`` of the
late gap. DURATION defaults to each scenario's own (200 s).
"""

from __future__ import annotations

import sys
import time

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
    """(largest gap, its time, largest gap after LATE) over every plotted quantity."""
    a, b = plotted(run), plotted(reference)
    per_time = np.max([np.abs(a[k] - b[k]).reshape(len(times), -1).max(axis=1) for k in a], axis=0)
    k = int(np.argmax(per_time))
    return float(per_time[k]), float(times[k]), float(per_time[times >= LATE].max())


def main(argv: list[str]) -> None:
    from formationkit.scenarios import load_scenario, resolve
    from formationkit.scenarios.build import build
    from formationkit.sim import Adaptive, simulate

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
        for rtol in (1e-10, 1e-8):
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
        big, at, late = gaps(refs[1e-8], reference, times)
        print(
            f"| {name} | reference rtol 1e-8 ({jumps} located jumps at 1e-10, "
            f"{reference.attrs['seconds']:.0f} s) | {big:.3g} | {at:.1f} | {late:.3g} | | "
            f"{refs[1e-8].attrs['seconds']:.0f} s |"
        )
        shipped = built()
        late_gaps = []
        for dt in STEPS:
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


if __name__ == "__main__":
    main(sys.argv[1:])
