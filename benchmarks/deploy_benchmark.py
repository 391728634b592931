"""Cost of ``formationkit deploy``'s runtime: one world process and one OS process per agent.

The toy of tests/deploy_toys.py (a leader-follower chain of single integrators, NumPy only) is
run in real time at 50 Hz for N = 6 and N = 50 agents, a few seconds each, over zenoh on
loopback. Rows per N:

- loop latency p50 / p99: from the world's first publish of a step to the last command of that
  step received, late ones included (over the steps whose commands all came);
- command arrival p50 / p99: the same for each (step, agent) command alone;
- missed deadlines: (step, agent) pairs whose command was not in by 0.9 period, and their share;
- process start: from starting the N agent processes to all of them ready (connected,
  subscribed, side built); and the median agent's own start;
- RSS per agent process (median, max) and of the world, read from ``/proc/<pid>/status``
  just before the stop; and each agent's private memory (USS: ``Private_*`` of
  ``/proc/<pid>/smaps_rollup``, near the end of the run), which is what one more agent
  costs: the RSS counts the shared libraries (numpy, zenoh) in every process.

Baselines, measured in the same run: the same steps as a plain loop in this process (no
processes, no transport), and the RSS floor of a fresh interpreter that imports only numpy,
numpy + zenoh + the runtime (what a toy agent loads), and JAX (what a compiled agent will
load on top).

    .venv/bin/python benchmarks/deploy_benchmark.py                # N = 6 and 50, 4 s each
    .venv/bin/python benchmarks/deploy_benchmark.py --seconds 2 --agents 6
    .venv/bin/python benchmarks/deploy_benchmark.py --law regulation   # compiled JAX agents
"""

from __future__ import annotations

import argparse
import os
import platform
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
TESTS = HERE.parent / "tests"
sys.path.insert(0, str(TESTS))

import deploy_toys as toys  # noqa: E402
from formationkit.deploy.runtime import run_deployment  # noqa: E402

PERIOD = 0.02  # 50 Hz
FLOORS = {
    "numpy": "import numpy",
    "numpy + zenoh + runtime": "import numpy, zenoh, formationkit.deploy.runtime",
    "JAX (jit of one op)": "import jax, jax.numpy as jnp; jax.jit(lambda x: x + 1)(jnp.ones(3))",
}
PROBE = (
    "; import re; s = open('/proc/self/smaps_rollup').read()"
    "; keys = ('Rss', 'Private_C', 'Private_D')"
    "; print(*(re.search(k + r'\\w*:\\s+(\\d+)', s)[1] for k in keys))"
)


def machine() -> str:
    """The machine the numbers hold for."""
    return (
        f"{platform.platform()}, {os.cpu_count()} CPUs ({platform.processor() or 'unknown'}), "
        f"Python {platform.python_version()}"
    )


def floor_rss(code: str) -> tuple[float, float]:
    """The RSS and USS in MiB of a fresh interpreter after ``code``."""
    out = subprocess.run([sys.executable, "-c", code + PROBE], capture_output=True, text=True)
    if out.returncode:
        return float("nan"), float("nan")
    rss, clean, dirty = (int(x) for x in out.stdout.split()[-3:])
    return rss / 1024, (clean + dirty) / 1024


def private_mib(pid: int) -> float:
    """The private memory (USS) of process ``pid`` in MiB, or NaN."""
    try:
        lines = Path(f"/proc/{pid}/smaps_rollup").read_text().splitlines()
    except OSError:
        return float("nan")
    return sum(int(ln.split()[1]) for ln in lines if ln.startswith("Private_")) / 1024


class Sampled(toys.ChainWorld):
    """The toy world that reads its agents' private memory at the step ``at``."""

    at = 0
    uss: list[float] = []

    def record(self, t, commands, lost):
        super().record(t, commands, lost)
        if len(self.commands) == self.at:
            children = Path(f"/proc/{os.getpid()}/task/{os.getpid()}/children").read_text()
            self.uss = [private_mib(int(pid)) for pid in children.split()]


def plain_step_time(n: int, steps: int) -> float:
    """Mean seconds per step of the same loop in one process."""
    start = time.perf_counter()
    toys.plain_run(toys.ChainWorld(n_agents=n, period=PERIOD), {"n_agents": n}, steps)
    return (time.perf_counter() - start) / steps


def regulation_scenario(n: int, folder: Path) -> Path:
    """fig3.6's regulation law (3.24) on a random acyclic MPF of ``n`` agents, as a file."""
    from formationkit.graphs.henneberg import henneberg_mpf
    from formationkit.scenarios import load_scenario, resolve

    mpf = henneberg_mpf(n, seed=1)
    base = load_scenario(*reversed(resolve("fig3.6")))
    mine = base.with_changes(
        {
            "name": f"mpf{n}",
            "formation": {"edges": [list(e) for e in mpf.edges], "shape": mpf.positions.tolist()},
            "law": {"gains": 4.0},
            "simulation": {"dt": PERIOD / 4},
        }
    )
    path = folder / f"mpf{n}.toml"
    path.write_text(mine.to_toml())
    return path


class SampledScenario:
    """A scenario's world that reads its agents' private memory at the step ``at``."""

    def __new__(cls, loop, state0, at: int, dt: float):
        from formationkit.deploy.scenario_sides import ScenarioWorld

        class World(ScenarioWorld):
            uss: list[float] = []

            def record(self, t, commands, lost):
                super().record(t, commands, lost)
                if len(self.times) == at:
                    children = Path(f"/proc/{os.getpid()}/task/{os.getpid()}/children")
                    self.uss = [private_mib(int(pid)) for pid in children.read_text().split()]

        return World(loop, state0, period=PERIOD, dt=dt)


def measure(n: int, seconds: float, law: str = "toy") -> dict:
    """One real-time deployment of ``n`` agents for ``seconds`` (the toy, or ``regulation``:
    compiled AgentControllers of the regulation law on an MPF of ``n`` agents)."""
    steps = int(round(seconds / PERIOD))
    if law == "toy":
        spec = {"factory": "deploy_toys:make_agent", "args": {"n_agents": n}}
        world = Sampled(n_agents=n, period=PERIOD)
        world.at = steps - 5
    else:
        import tempfile

        from formationkit.deploy.scenario_sides import deployable

        path = regulation_scenario(n, Path(tempfile.mkdtemp()))
        scenario, loop, state0, _ = deployable(str(path), None, PERIOD)
        world = SampledScenario(loop, state0, steps - 5, scenario.simulation.dt)
        args = {"scenario": str(path), "period": PERIOD}
        spec = {"factory": "formationkit.deploy.scenario_sides:scenario_agent", "args": args}
    start = time.perf_counter()
    result = run_deployment(world, spec, steps, mode="realtime", pythonpath=[TESTS])
    total = time.perf_counter() - start
    rss = np.array([r for r in result.agent_rss if r]) / 2**20
    return {
        "n": n,
        "steps": steps,
        "p50": result.latency_percentile(50),
        "p99": result.latency_percentile(99),
        "max": float(np.nanmax(result.latency)),
        "a50": float(np.nanpercentile(result.arrival, 50)),
        "a99": float(np.nanpercentile(result.arrival, 99)),
        "missed": result.missed_deadlines,
        "share": result.missed_deadlines / (steps * n),
        "failures": len(result.failures),
        "start": result.start_time,
        "agent_start": float(np.median(result.ready_times)),
        "rss_median": float(np.median(rss)),
        "rss_max": float(rss.max()),
        "world_rss": (result.world_rss or 0) / 2**20,
        "uss_median": float(np.median(world.uss)),
        "plain": plain_step_time(n, steps) if law == "toy" else float("nan"),
        "total": total,
        "wall": result.wall_time,
    }


def table(rows: list[dict], floors: dict[str, float], seconds: float, law: str = "toy") -> str:
    """The Markdown table of the results."""
    ms = 1e3
    lines = [
        f"## formationkit deploy runtime: real time at {1 / PERIOD:.0f} Hz, {seconds:g} s per N"
        f" ({law})",
        "",
        f"Machine: {machine()}.",
        "",
        "| measurement | " + " | ".join(f"N = {r['n']}" for r in rows) + " |",
        "|---|" + "---|" * len(rows),
    ]

    def row(name, fmt):
        lines.append(f"| {name} | " + " | ".join(fmt(r) for r in rows) + " |")

    row("steps (wall s of the loop)", lambda r: f"{r['steps']} ({r['wall']:.2f} s)")
    row("loop latency p50", lambda r: f"{r['p50'] * ms:.2f} ms")
    row("loop latency p99 (max)", lambda r: f"{r['p99'] * ms:.2f} ms ({r['max'] * ms:.1f} ms)")
    row("p99 / period", lambda r: f"{r['p99'] / PERIOD:.0%}")
    row("command arrival p50 / p99", lambda r: f"{r['a50'] * ms:.2f} / {r['a99'] * ms:.2f} ms")
    row("missed deadlines", lambda r: f"{r['missed']} of {r['steps'] * r['n']} ({r['share']:.2%})")
    row("failed agents", lambda r: f"{r['failures']}")
    row("process start: all N ready", lambda r: f"{r['start']:.2f} s")
    row("process start: median agent", lambda r: f"{r['agent_start']:.2f} s")
    row("RSS per agent: median (max)", lambda r: f"{r['rss_median']:.1f} ({r['rss_max']:.1f}) MiB")
    row("USS (private) per agent: median", lambda r: f"{r['uss_median']:.1f} MiB")
    row(
        "RSS of all agents (shared pages counted N times)",
        lambda r: f"{r['rss_median'] * r['n']:.0f} MiB",
    )
    row("RSS of the world", lambda r: f"{r['world_rss']:.1f} MiB")
    row("baseline: plain loop, one process", lambda r: f"{r['plain'] * ms:.3f} ms/step")
    row("p50 latency / plain step", lambda r: f"{r['p50'] / r['plain']:.0f}x")
    lines += ["", "Floor of a fresh interpreter (one per agent process), RSS / USS:", ""]
    lines += [f"- {name}: {rss:.1f} / {uss:.1f} MiB" for name, (rss, uss) in floors.items()]
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--agents", type=int, nargs="+", default=[6, 50])
    parser.add_argument("--seconds", type=float, default=4.0)
    parser.add_argument(
        "--law",
        choices=["toy", "regulation"],
        default="toy",
        help="toy: NumPy agents; regulation: compiled AgentControllers of (3.24) on an MPF",
    )
    args = parser.parse_args()
    rows = [measure(n, args.seconds, args.law) for n in args.agents]
    floors = {name: floor_rss(code) for name, code in FLOORS.items()}
    print(table(rows, floors, args.seconds, args.law))


if __name__ == "__main__":
    main()
