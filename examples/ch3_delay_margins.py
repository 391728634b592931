"""The delay margin and the largest sampling period of the regulation law (3.24) on fig3.6,
measured by bisection on the simulator's ``[deployment]`` delay and period, beside the exact
margins of the linear closed loop (3.27) (:mod:`formationkit.analysis.margins`).

A run is judged by the growth rate of the difference of two runs from different starts: the
loop is affine in the positions, so the difference is the unforced response, free of the
bounded error that the leader's cos t reference leaves. Steps of dt = 1 ms, so each margin is
bracketed to 1 ms. Run ``python examples/ch3_delay_margins.py`` (about 20 s).
"""

from __future__ import annotations

import numpy as np

from formationkit.analysis.margins import (
    bisect_margin,
    delay_margin,
    growth_rate,
    regulation_closed_loop,
    sampling_margin,
)
from formationkit.errors import SimulationError
from formationkit.scenarios import load_scenario, resolve
from formationkit.scenarios.build import build
from formationkit.sim import simulate

DT = 0.001
RUN = [f"simulation.dt={DT}", "simulation.save_dt=0.05", "simulation.duration=30"]
MOVED = "initial.positions=[[2.2, 2.0], [1.0, 3.2], [1.0, 2.0], [0.0, 3.0], [0.2, 2.0]]"


def unforced_growth(sets: list[str]) -> float:
    """Growth rate (1/s) of the largest position difference of two runs from two starts."""
    source, text = resolve("fig3.6")
    positions = []
    for start in ([], [MOVED]):
        scenario = load_scenario(text, source, RUN + sets + start)
        b = build(scenario, source)
        try:
            result = simulate(b.loop, b.state0, **b.run_kwargs)
        except SimulationError:  # blew up: unstable
            return np.inf
        positions.append(np.asarray(result["position"]))
    gap = np.abs(positions[1] - positions[0]).reshape(len(positions[0]), -1).max(axis=1)
    return growth_rate(np.asarray(result.time), gap)


def measured(field: str, lo_steps: int, hi_steps: int) -> tuple[float, float]:
    """The largest stable and smallest unstable value of ``deployment.<field>``, in seconds."""

    def stable(steps: float) -> bool:
        return unforced_growth([f"deployment.{field}={round(steps) * DT}"]) < 0

    lo, hi = bisect_margin(stable, lo_steps, hi_steps, 1)
    return round(lo) * DT, round(hi) * DT


def main() -> None:
    a = regulation_closed_loop([10, 6, 8, 10, 12])  # fig3.6's gains
    n = a.shape[0]
    print(f"delay margin: exact {delay_margin(a):.4f} s, measured in {measured('delay', 100, 140)}")
    exact = sampling_margin(np.zeros((n, n)), np.eye(n), a)
    print(f"sampling margin: exact {exact:.4f} s, measured in {measured('period', 150, 180)}")


if __name__ == "__main__":
    main()
