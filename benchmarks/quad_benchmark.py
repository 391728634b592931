"""The regulation law (3.24) flying Crazyflies in the engine, against crazyflow stepping alone.

For N = 6, 100 and 1000 Crazyflies (cf21B_500, physics 500 Hz, firmware position loop 100 Hz)
on the chain MPF of ``engine_benchmark.py`` (planar at 1 m, the integrated velocity
setpoint of :mod:`formationkit.dynamics.crazyflie_setpoints`), one process, run only:

* ``crazyflow``: crazyflow's own ``Sim.step`` of the same drones under a held ``Control.state``
  setpoint, 5 physics steps a 10 ms control period, no law (the physics' own cost);
* ``bare physics``: a bare ``jax.lax.scan`` of :meth:`Crazyflie.advance` under a held
  setpoint, no law (the plant as formationkit steps it, no engine around it);
* ``bare law and physics``: a bare ``jax.lax.scan`` of the law in the loop (measure, command,
  the setpoint adapter's advance), the engine's baseline;
* ``engine``: ``formationkit.sim.simulate`` with the law in the loop (records every 50 ms).

Times are per 10 ms control period; the ratios are against crazyflow and against the bare
physics, measured in this process. Also: compile times (first call minus a run), and a batch
of 100 runs of 6 drones by ``simulate_batch``, per run. Run
``python benchmarks/quad_benchmark.py`` (a few minutes) or ``--quick`` (N = 6 only).
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))

import formationkit  # noqa: E402, F401  (x64 and SciPy's array API before anything imports SciPy)

SECONDS = 10.0  # of motion per timed run
PERIOD = 0.01  # the law's and the firmware position loop's period
REPEATS = 5


def timed(fn, repeats=REPEATS):
    """(first call's seconds, min and median of ``repeats`` more)."""
    start = time.perf_counter()
    fn()
    first = time.perf_counter() - start
    runs = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        runs.append(time.perf_counter() - start)
    return first, min(runs), statistics.median(runs)


def crazyflie_chain(n: int):
    """(loop, state0) of the chain regulation law on n crazyflies at 1 m."""
    from engine_benchmark import GAIN, PERTURBATION, SEED, VELOCITY, chain_spec

    from formationkit.control import FormationProblem, InitialState, LeaderMotion
    from formationkit.control.regulation import RegulationLaw
    from formationkit.dynamics.crazyflie import Crazyflie
    from formationkit.dynamics.crazyflie_setpoints import VelocitySetpoint
    from formationkit.references import Reference
    from formationkit.scenarios.build import compose

    spec = chain_spec(n)
    p0 = spec.shape + PERTURBATION * np.random.default_rng(SEED).standard_normal(spec.shape.shape)
    motion = LeaderMotion(Reference.from_strings([f"{VELOCITY[0]}*t", f"{VELOCITY[1]}*t"]))
    params = RegulationLaw.Params(gains=[GAIN] * n)
    plant = VelocitySetpoint(Crazyflie(n, 2))
    return compose(RegulationLaw, FormationProblem(spec, motion, InitialState(p0)), params, plant)


def crazyflow_alone(n: int, periods: int):
    """crazyflow's Sim of n drones, 5 physics steps a period: the unjitted run."""
    import jax.numpy as jnp
    from crazyflow.sim import Sim

    sim = Sim(n_worlds=1, n_drones=n, control="state")
    cmd = np.zeros((1, n, 16))
    cmd[..., 2], cmd[..., 12] = 1.0, 1.0
    sim.state_control(jnp.asarray(cmd))

    def run():
        sim.reset()
        sim.state_control(jnp.asarray(cmd))
        sim.step(5 * periods)
        sim.data.states.pos.block_until_ready()

    return run


def bare_physics(loop, state0, periods: int):
    """A bare lax.scan of the crazyflie's advance under a held setpoint, carried in the
    scan's state as crazyflow's ``Sim`` carries it in its data (a setpoint closed over as a
    constant lets XLA fold the position loop's work on it, which no law in the loop allows)."""
    import jax
    import jax.numpy as jnp

    adapter = loop.plant
    x0 = state0[0]
    setpoint = adapter.wrapped_command(x0, jnp.zeros_like(x0["position"]))

    @jax.jit
    def run(x, setpoint):
        def step(carry, k):
            x, sp = carry
            return (adapter.plant.advance(k * PERIOD, x, sp, PERIOD), sp), None

        return jax.lax.scan(step, (x, setpoint), jnp.arange(periods))[0]

    return lambda: jax.block_until_ready(run(x0, setpoint))


def bare_law(loop, state0, periods: int):
    """A bare lax.scan of the law in the loop: measure, command, the adapter's advance (no
    solver, no records, no checks): the engine's baseline."""
    import jax
    import jax.numpy as jnp

    x0, z0 = state0

    @jax.jit
    def run(x):
        def step(x, k):
            t = k * PERIOD
            u = loop.law.command(t, loop.observe(t, x, {}), z0)
            return loop.plant.advance(t, x, u, PERIOD), None

        return jax.lax.scan(step, x, jnp.arange(periods))[0]

    return lambda: jax.block_until_ready(run(x0))


def engine(loop, state0):
    from formationkit.sim import Euler, simulate

    return lambda: simulate(loop, state0, SECONDS, PERIOD, solver=Euler(), save_dt=0.05)


def batch(loop, state0, runs: int):
    import jax
    import jax.numpy as jnp
    from engine_benchmark import SEED

    from formationkit.sim import Euler, simulate_batch

    rng = np.random.default_rng(SEED)
    x0, z0 = state0
    shift = 0.05 * rng.standard_normal((runs, *x0["position"].shape))
    xs = {k: jnp.stack([v] * runs) for k, v in x0.items()}
    xs["position"] = xs["position"] + shift
    xs["setpoint_position"] = xs["setpoint_position"] + shift
    states = (xs, jax.tree_util.tree_map(lambda a: jnp.stack([a] * runs), z0))
    return lambda: simulate_batch(loop, states, SECONDS, PERIOD, solver=Euler(), save_dt=0.05)


def main(argv=None) -> None:
    from engine_benchmark import machine

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true")
    parser.add_argument("--out", default=str(HERE / "results-quad.md"))
    args = parser.parse_args(argv)
    sizes = (6,) if args.quick else (6, 100, 1000)
    periods = round(SECONDS / PERIOD)
    os.chdir(tempfile.mkdtemp())  # MuJoCo (under crazyflow's Sim) writes MUJOCO_LOG.TXT here
    rows = []
    for n in sizes:
        loop, state0 = crazyflie_chain(n)
        alone = timed(crazyflow_alone(n, periods))
        bare = timed(bare_physics(loop, state0, periods))
        law = timed(bare_law(loop, state0, periods))
        ours = timed(engine(loop, state0))
        rows.append((n, alone, bare, law, ours))
        print(n, alone, bare, law, ours, flush=True)
    loop, state0 = crazyflie_chain(6)
    many = timed(batch(loop, state0, 100), repeats=3)
    per = 1e3 / periods  # seconds a run -> ms a period
    lines = [
        "# Crazyflies in the engine (benchmarks/quad_benchmark.py)",
        "",
        f"Machine: {machine()}.",
        "",
        f"{SECONDS:g} s of motion, {periods} control periods of {PERIOD * 1e3:g} ms (5 physics "
        "steps each); run only, min (median) of "
        f"{REPEATS} repeats, ms per control period; ratios of the minima.",
        "",
        "| drones | crazyflow Sim.step, no law | bare scan of the physics, no law | bare scan "
        "of the law and physics | engine, law in the loop | engine / crazyflow | law and "
        "physics / physics | engine / bare law and physics | compile: engine | "
        "compile: crazyflow |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for n, alone, bare, law, ours in rows:
        cells = [f"{r[1] * per:.3f} ({r[2] * per:.3f})" for r in (alone, bare, law, ours)]
        lines.append(
            f"| {n} | {' | '.join(cells)} | {ours[1] / alone[1]:.2f} | {law[1] / bare[1]:.2f} "
            f"| {ours[1] / law[1]:.2f} | {ours[0] - ours[1]:.1f} s | {alone[0] - alone[1]:.1f} s |"
        )
    lines += [
        "",
        f"A batch of 100 runs of 6 drones (simulate_batch, {SECONDS:g} s each): "
        f"{many[1]:.2f} s ({many[1] / 100 * 1e3:.1f} ms a run, "
        f"{many[1] / 100 * per:.4f} ms a run-period); first call {many[0]:.1f} s.",
    ]
    Path(args.out).write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
