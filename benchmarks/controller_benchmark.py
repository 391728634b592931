"""The cost of one step of a law in a vehicle's own loop (formationkit.deploy), in one process.

For each case, a step of the :class:`~formationkit.deploy.Controller` (or
:class:`~formationkit.deploy.AgentController`) is timed ``--steps`` times with NumPy inputs
and a Python float time, as a robot's loop calls it; the table gives the median and the
99th percentile, and splits the time into its parts, each timed alone in the same process:

* ``program``: the compiled XLA program called with arguments already converted, to its end;
* ``inputs``: checking and converting the measurements (:meth:`SampledLaw.values`);
* ``filter_jit``: the baseline, ``eqx.filter_jit(law.step)`` called the way one would without
  formationkit.deploy (what a step cost before it).

Cases: fig3.6's whole formation (:meth:`Controller.step` on measurements, and
:meth:`Controller.step_positions` on positions through the sensor), one agent of fig3.6,
fig5.4's station-keeping vehicle and fig6.4's range-only unicycle (``step_positions`` with
headings: sensor, law and the unicycle's command). Run
``python benchmarks/controller_benchmark.py [--steps 5000] [--out results-controller.md]``.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))


def timed(call, steps: int) -> np.ndarray:
    """Microseconds of each of ``steps`` calls of ``call(k)``, after 50 warm-up calls."""
    for k in range(50):
        call(k)
    out = np.empty(steps)
    for k in range(steps):
        start = time.perf_counter()
        call(k)
        out[k] = time.perf_counter() - start
    return out * 1e6


def row(name: str, times: np.ndarray) -> tuple[str, float, float]:
    return name, float(statistics.median(times)), float(np.percentile(times, 99))


def cases(steps: int) -> list[tuple[str, float, float]]:
    import equinox as eqx
    import jax

    from formationkit.deploy import AgentController, Controller

    rows = []
    dt = 0.01

    def whole_case(label, scenario, positions_call=False):
        ctl = Controller.from_scenario(scenario)
        x0 = {k: np.asarray(v) for k, v in ctl._x0.items()}
        y = ctl.measure(0.0, x0)
        rows.append(row(f"{label}: Controller.step", timed(lambda k: ctl.step(k * dt, y), steps)))
        if positions_call:
            headings = x0.get("heading")
            rows.append(
                row(
                    f"{label}: Controller.step_positions",
                    timed(
                        lambda k: ctl.step_positions(k * dt, x0["position"], headings=headings),
                        steps,
                    ),
                )
            )
        values = ctl.values(y)
        t, d = np.float64(0.0), np.float64(dt)
        z = ctl._z
        program = ctl._step  # the compiled program, called with converted arguments
        rows.append(
            row(
                f"{label}: program alone",
                timed(lambda k: jax.block_until_ready(program(t, d, values, z)), steps),
            )
        )
        rows.append(row(f"{label}: inputs alone", timed(lambda k: ctl.values(y), steps)))
        law, meas, state = ctl.law, ctl.measurements(values), ctl.state
        bare = eqx.filter_jit(lambda tt, yy, zz: law.step(tt, yy, zz, dt))
        jax.block_until_ready(bare(np.float64(0.0), meas, state))
        rows.append(
            row(
                f"{label}: baseline eqx.filter_jit(law.step)",
                timed(
                    lambda k: jax.block_until_ready(bare(np.float64(k * dt), meas, state)), steps
                ),
            )
        )
        return ctl, y

    ctl, y = whole_case("fig3.6 (5 agents)", "fig3.6", positions_call=True)
    agent = AgentController(ctl.loop, 3, period=ctl.period)
    mine = agent.local(y)
    agent.reset(mine)
    rows.append(
        row("fig3.6: AgentController(3).step", timed(lambda k: agent.step(k * dt, mine), steps))
    )
    whole_case("fig5.4 (station keeping)", "fig5.4")
    whole_case("fig6.4 (range-only unicycle)", "fig6.4", positions_call=True)
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=5000)
    parser.add_argument("--out", type=Path, default=None)
    args = parser.parse_args()
    from engine_benchmark import machine

    rows = cases(args.steps)
    lines = [
        "# A law in a vehicle's own loop: the cost of a step",
        "",
        f"Machine: {machine()}.",
        f"`python benchmarks/controller_benchmark.py --steps {args.steps}`; microseconds a step.",
        "",
        "| case | median (us) | p99 (us) |",
        "| --- | ---: | ---: |",
        *(f"| {name} | {median:.1f} | {p99:.1f} |" for name, median, p99 in rows),
        "",
    ]
    text = "\n".join(lines)
    print(text)
    if args.out is not None:
        args.out.write_text(text)


if __name__ == "__main__":
    main()
