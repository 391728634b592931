"""Tune the regulation gains of fig3.6 by gradient descent under a bound on control effort.

The method (cost, effort bound, projection, reduced gradient) is
:mod:`formationkit.analysis.tuning`'s; this script runs it on the built-in ``fig3.6`` and
checks the tuned numbers with the adaptive engine.

Run ``python examples/tune_regulation_gains.py`` for a table of the iterations.
"""

from __future__ import annotations

import argparse

import equinox as eqx
import jax.numpy as jnp

from formationkit.analysis.tuning import scenario_run, trapezoid, tune


def fig36(duration: float):
    """The built-in fig3.6 shortened to ``duration`` seconds: (loop, state0, run arguments)."""
    return scenario_run("fig3.6", duration)


def engine_check(gains, duration: float = 20.0, transient: float = 0.0) -> tuple[float, float]:
    """(J, E) of ``gains`` re-run by :func:`formationkit.sim.simulate` with the adaptive method.

    An independent check of the tuned numbers: diffrax's Tsit5 at rtol 1e-10 instead of the
    fixed RK4 steps the tuner differentiates, so gains that only exploit the discretisation
    would show here.
    """
    from formationkit.sim import Adaptive, simulate

    loop, state0, run = fig36(duration)
    loop = eqx.tree_at(lambda c: c.law.gains, loop, jnp.asarray(gains, dtype=float))
    tr = simulate(
        loop,
        state0,
        run["t1"],
        run["dt"],
        solver=Adaptive(rtol=1e-10, atol=1e-12),
        save_dt=run["save_dt"],
    )
    t = jnp.asarray(tr.time)
    zeta = jnp.where((t >= transient)[:, None, None], jnp.asarray(tr["zeta"]), 0.0)
    cost = trapezoid(jnp.sum(zeta**2, axis=(1, 2)), t)
    effort = trapezoid(jnp.sum(jnp.asarray(tr["control"]) ** 2, axis=(1, 2)), t)
    return float(cost), float(effort)


def _table(history: list[dict]):
    from rich.table import Table

    n = len(history[0]["gains"])
    table = Table(title="fig3.6: gradient descent on log-gains, effort <= bound")
    for name in ("iter", "cost J", "effort E", "E / bound", "step"):
        table.add_column(name, justify="right")
    for i in range(n):
        table.add_column(f"k{i + 1}", justify="right")
    for h in history:
        table.add_row(
            str(h["iteration"]),
            f"{h['cost']:.6f}",
            f"{h['effort']:.4f}",
            f"{h['effort'] / h['bound']:.6f}",
            f"{h['step']:.3g}",
            *(f"{k:.3f}" for k in h["gains"]),
        )
    return table


def main(argv=None) -> list[dict]:
    from rich.console import Console

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=20)
    parser.add_argument("--duration", type=float, default=20.0)
    parser.add_argument("--effort-bound", type=float, default=None)
    args = parser.parse_args(argv)
    history = tune(args.steps, args.effort_bound, duration=args.duration)
    console = Console(width=120)
    console.print(_table(history))
    first, last = history[0], history[-1]
    console.print(
        f"cost {first['cost']:.6f} -> {last['cost']:.6f} "
        f"({100 * (1 - last['cost'] / first['cost']):.1f}% lower), "
        f"effort {last['effort']:.4f} <= bound {last['bound']:.4f}"
    )
    for label, h in (("start", first), ("tuned", last)):
        cost, effort = engine_check(h["gains"], args.duration)
        console.print(
            f"{label} gains re-run by simulate(solver=Adaptive()): cost {cost:.6f}, "
            f"effort {effort:.4f}"
        )
    return history


if __name__ == "__main__":
    main()
