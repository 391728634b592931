"""Quadrotor experiments of ``make reproduce`` (the quad extra): the thesis's laws flown by
crazyflow's Crazyflies (:mod:`formationkit.dynamics.crazyflie`), beyond the thesis, whose laws
are proved for integrators.

:func:`regulation_gains` flies fig3.6's formation, reference and regulation law (3.24) on
single integrators and on Crazyflies (both setpoints of
:mod:`formationkit.dynamics.crazyflie_setpoints`) over a grid of gains ``s k`` (k the thesis's,
one vmapped batch a plant), and tunes the Crazyflies' five gains by ``jax.jacrev`` through the
physics (:mod:`formationkit.analysis.tuning`) against the grid's best.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from formationkit.analysis.claims_base import Claim

BEYOND = "beyond the thesis (integrators only)"
THESIS_GAINS = (10.0, 6.0, 8.0, 10.0, 12.0)
"""k_1..k_5 of section 3.5.2 (fig3.6)."""
SCALES = (0.05, 0.1, 0.15, 0.2, 0.25, 0.3, 0.35, 0.4, 0.45, 0.5, 0.75, 1.0)
"""The grid of common gain scales s: gains s k."""
GRID_PLANTS = {
    "single integrator": ("fig3.6", ()),
    "crazyflie, integrated setpoint": ("ch3-crazyflies", ()),
    "crazyflie, measured setpoint": ("ch3-crazyflies", ('plant.adapter.setpoint="measured"',)),
}
"""The plants of the grid: (scenario, overrides)."""
CRASHED = 0.2
"""m: a Crazyflie whose altitude falls below this has left the formation's plane (crashed)."""
TUNE_SECONDS, TUNE_STEPS = 10.0, 5
"""The tuning's horizon T (the cost is the integral of ||zeta||^2 over [0, T]) and iterations."""


def _grid(name: str, sets, scales=SCALES) -> dict:
    """rms and largest |distance error| after the transient, and the lowest altitude, of
    scenario ``name`` at gains ``s k`` for each ``s`` of ``scales`` (one batch)."""
    import equinox as eqx
    import jax
    import jax.numpy as jnp

    from formationkit.scenarios import load_scenario, resolve
    from formationkit.scenarios.build import build
    from formationkit.sim import simulate_batch

    source, text = resolve(name)
    sc = load_scenario(text, source, list(sets))
    b = build(sc, source)
    gains = jnp.asarray([[s * k for k in THESIS_GAINS] for s in scales])
    loop = eqx.tree_at(lambda c: c.law.gains, b.loop, gains)
    none = jax.tree_util.tree_map(lambda _: None, b.loop)
    axes = eqx.tree_at(lambda c: c.law.gains, none, 0, is_leaf=lambda x: x is None)
    states = jax.tree_util.tree_map(lambda a: jnp.stack([a] * len(scales)), b.state0)
    kwargs = {k: v for k, v in b.run_kwargs.items() if k != "seed"}
    start = time.perf_counter()
    out = simulate_batch(loop, states, loop_axes=axes, **kwargs)
    seconds = time.perf_counter() - start
    t, e = out["time"], np.abs(out["distance_error"])
    after = e[:, t >= sc.outputs.transient]
    lowest = out["altitude"].min(axis=(1, 2)) if "altitude" in out else np.full(len(scales), 1.0)
    return {
        "scales": np.asarray(scales),
        "rms": np.sqrt((after**2).mean(axis=(1, 2))),
        "max": after.max(axis=(1, 2)),
        "lowest": lowest,
        "crashed": lowest < CRASHED,
        "time": t,
        "worst_edge": e.max(axis=2),
        "seconds": seconds,
    }


def _tune(grid: dict) -> dict:
    """Tune ch3-crazyflies' gains from the grid's best (least J = integral of ||zeta||^2 over
    [0, T] among the scales that do not crash), at no more effort than it; the gradient at the
    start against central differences."""
    import jax.numpy as jnp

    from formationkit.analysis.tuning import descend, make_objective, scenario_run

    loop, state0, run = scenario_run("ch3-crazyflies", TUNE_SECONDS)
    cost_effort, value_jac = make_objective(loop, state0, run)
    thetas = [jnp.log(jnp.asarray([s * k for k in THESIS_GAINS])) for s in SCALES]
    costs = [[float(v) for v in cost_effort(theta)] for theta in thetas]
    flying = [i for i in range(len(SCALES)) if not grid["crashed"][i]]
    best = min(flying, key=lambda i: costs[i][0])
    start = time.perf_counter()
    (value, jac) = value_jac(thetas[best])
    gradient_seconds = time.perf_counter() - start
    h, fd = 1e-5, np.zeros(len(THESIS_GAINS))
    for i in range(len(THESIS_GAINS)):
        step = jnp.zeros(len(THESIS_GAINS)).at[i].set(h)
        up, down = cost_effort(thetas[best] + step)[0], cost_effort(thetas[best] - step)[0]
        fd[i] = (np.log(float(up)) - np.log(float(down))) / (2 * h)
    grad = np.asarray(jac)[0]
    gains0 = np.exp(np.asarray(thetas[best]))
    history = descend(cost_effort, value_jac, gains0, TUNE_STEPS, costs[best][1])
    return {
        "grid_costs": np.asarray(costs),
        "best": best,
        "history": history,
        "gradient": grad,
        "finite_differences": fd,
        "relative_error": float(np.abs(grad - fd).max() / np.abs(fd).max()),
        "first_gradient_seconds": gradient_seconds,
        "horizon": TUNE_SECONDS,
    }


def _rerun(gains) -> dict:
    """ch3-crazyflies over its 50 s at ``gains``: (rms, max) distance error after 10 s."""
    import equinox as eqx
    import jax.numpy as jnp

    from formationkit.analysis.tuning import scenario_run
    from formationkit.sim import simulate

    loop, state0, run = scenario_run("ch3-crazyflies", 50.0)
    loop = eqx.tree_at(lambda c: c.law.gains, loop, jnp.asarray(gains, dtype=float))
    tr = simulate(loop, state0, run["t1"], run["dt"], solver=run["solver"], save_dt=run["save_dt"])
    e = np.abs(np.asarray(tr["distance_error"]))[np.asarray(tr.time) >= 10.0]
    return {"rms": float(np.sqrt((e**2).mean())), "max": float(e.max())}


def regulation_gains(out: Path) -> list[Claim]:
    """ch3-quadrotor-gains: fig3.6's regulation law on single integrators and on Crazyflies
    over the gain grid :data:`SCALES`, and the Crazyflies' gains tuned by gradient through the
    physics. Writes ``gains.csv``, ``tuning.csv``, ``quadrotor-gains.md`` and the figure."""
    from formationkit.plotting.quadrotors import plot_gain_grid, write_gain_tables

    folder = Path(out) / "ch3-quadrotor-gains"
    folder.mkdir(parents=True, exist_ok=True)
    grids = {label: _grid(name, sets) for label, (name, sets) in GRID_PLANTS.items()}
    tuned = _tune(grids["crazyflie, integrated setpoint"])
    last = tuned["history"][-1]
    tuned["rerun"] = _rerun(last["gains"])
    tuned["rerun_start"] = _rerun(tuned["history"][0]["gains"])
    write_gain_tables(folder, grids, tuned)
    plot_gain_grid(grids, tuned).savefig(folder / "quadrotor-gains.png", dpi=110)
    return _claims(grids, tuned)


def _claims(grids: dict, tuned: dict) -> list[Claim]:
    single = grids["single integrator"]
    quad = grids["crazyflie, integrated setpoint"]
    measured = grids["crazyflie, measured setpoint"]
    thesis = SCALES.index(1.0)
    where = "ch3-quadrotor-gains (fig3.6 on ch3-crazyflies)"
    flying = ~quad["crashed"]
    largest = max(s for s, ok in zip(SCALES, flying, strict=True) if ok)
    ratio = quad["rms"][flying] / single["rms"][flying]
    history = tuned["history"]
    start, end = history[0], history[-1]
    claims = [
        Claim(
            scenario="ch3-quadrotor-gains",
            where=where,
            claim="fig3.6's gains k = (10, 6, 8, 10, 12) hold the formation on Crazyflies",
            thesis_value="(integrators only) rms 0.12 m",
            measured=f"single integrators rms {single['rms'][thesis]:.3g} m; Crazyflies: lowest "
            f"altitude {quad['lowest'][thesis]:.3g} m (crashed), rms {quad['rms'][thesis]:.3g} m",
            holds=bool(
                not quad["crashed"][thesis] and quad["rms"][thesis] < 2 * single["rms"][thesis]
            ),
        ),
        Claim(
            scenario="ch3-quadrotor-gains",
            where=where,
            claim="below their instability, Crazyflies keep the formation as single integrators "
            "at the same gains do (rms within 1.5x)",
            thesis_value=BEYOND,
            measured=f"largest flying scale {largest:g} (integrated setpoint), "
            f"{max(s for s, c in zip(SCALES, measured['crashed'], strict=True) if not c):g} "
            f"(measured); rms ratio {ratio.min():.2f}-{ratio.max():.2f}",
            holds=bool(ratio.max() <= 1.5),
        ),
        Claim(
            scenario="ch3-quadrotor-gains",
            where=where,
            claim="jax.jacrev through the Crazyflie physics equals central differences",
            thesis_value=BEYOND,
            measured=f"max relative difference {tuned['relative_error']:.1e} (h = 1e-5 on log k)",
            holds=bool(tuned["relative_error"] < 1e-6),
        ),
        Claim(
            scenario="ch3-quadrotor-gains",
            where=where,
            claim="gains tuned by gradient beat the grid's best at no more effort",
            thesis_value=BEYOND,
            measured=f"J {start['cost']:.4g} -> {end['cost']:.4g} in {len(history) - 1} steps, "
            f"effort {end['effort']:.4g} <= {end['bound']:.4g}; 50 s rms "
            f"{tuned['rerun_start']['rms']:.3g} -> {tuned['rerun']['rms']:.3g} m",
            holds=bool(end["cost"] < start["cost"] and end["effort"] <= end["bound"] * (1 + 1e-9)),
        ),
    ]
    return claims
