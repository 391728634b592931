"""Wall time and peak memory of ``formationkit compare`` against a naive scipy/numpy reference.

The formation is the CLI's ``--agents N --seed 1`` (a Henneberg MPF, median d* scaled to 1;
:func:`formationkit.cli._comparison_formation`), the leader moves at [0.5, 0.25] for 50 s,
RK4 dt = 0.01, records every 0.1 s (the :func:`~formationkit.analysis.compare.compare_laws`
defaults). Measured, each in a fresh subprocess so its peak RSS is its own:

* ``compare``: ``compare_laws`` over every applicable law (JIT compile included);
* ``fk_regulation``: the regulation law (3.24) alone through ``simulate``, a first run
  (compile + run) and a second run of the same shape (run only);
* ``naive_rk4``: the same law as a Python loop over agents, integrated by a numpy RK4 at
  dt = 0.01 (same steps, same stages: the fair baseline; its final positions are checked
  against formationkit's);
* ``naive_rk45``: the same right-hand side through ``scipy.integrate.solve_ivp`` (RK45, rtol 1e-6);
* ``import_numpy`` / ``import_formationkit``: interpreter + imports only, the floor of each RSS.

The naive children import numpy and scipy only (the problem is handed to them in an .npz), so
their RSS carries no JAX. Run ``python benchmarks/compare_benchmark.py`` (``--quick``: N = 100,
10 s); one measurement: ``python benchmarks/compare_benchmark.py --one KIND N``.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
VELOCITY = [0.5, 0.25]
SEED = 1
GAIN = 2.0
PERTURBATION = 0.05
DT = 0.01
SAVE_DT = 0.1
KINDS = (
    "import_numpy",
    "import_formationkit",
    "compare",
    "fk_regulation",
    "naive_rk45",
    "naive_rk4",
)


# ------------------------------------------------------------ the problem, built as the CLI does


def build_problem(n: int) -> dict[str, np.ndarray]:
    """The arrays of the naive reference, from the spec of ``compare --agents n --seed 1``."""
    from formationkit.analysis.compare import perturbed_start
    from formationkit.cli import _comparison_formation
    from formationkit.control.regulation import regulation_chain

    spec, _ = _comparison_formation("", n, SEED)
    leader = spec.roles().leader
    chain = np.full(spec.n, -1, dtype=np.int64)  # 0-based chain leader, -1 for the leader
    rstar = np.zeros((spec.n, spec.dim))
    for follower, j in regulation_chain(spec.edges, dim=spec.dim).items():
        chain[follower - 1] = j - 1
        rstar[follower - 1] = spec.relative(j, follower)  # r_ji* = p_j* - p_i*
    start = spec.shape[leader - 1]
    return {
        "chain": chain,
        "rstar": rstar,
        "gains": np.full(spec.n, GAIN),
        "p0": perturbed_start(spec, start, PERTURBATION, SEED),  # as compare_laws(seed=1)
        "start": np.asarray(start, dtype=float),
        "velocity": np.asarray(VELOCITY, dtype=float),
    }


# ------------------------------------------------------------ the naive reference (numpy, scipy)


def naive_rhs(problem):
    """The regulation law (3.24) on single integrators, one agent at a time in a Python loop."""
    chain = [int(j) for j in problem["chain"]]
    rstar, gains = problem["rstar"], problem["gains"]
    start, velocity = problem["start"], problem["velocity"]
    n, dim = rstar.shape

    def rhs(t, y):
        p = y.reshape(n, dim)
        v = np.empty_like(p)
        for i in range(n):
            j = chain[i]
            if j < 0:
                v[i] = -gains[i] * (p[i] - (start + velocity * t))  # v_1 = -k_1 (p_1 - p_1*(t))
            else:
                v[i] = gains[i] * ((p[j] - p[i]) - rstar[i])  # v_i = k_i (r_ji - r_ji*)
        return v.reshape(-1)

    return rhs


def naive_rk4(problem, duration: float) -> tuple[np.ndarray, float]:
    """Classical RK4 at dt = 0.01 in numpy, recording every 0.1 s; (final positions, wall time)."""
    rhs = naive_rhs(problem)
    y = problem["p0"].reshape(-1).copy()
    steps, per_save = round(duration / DT), round(SAVE_DT / DT)
    saved = [y.copy()]
    tic = time.perf_counter()
    for k in range(steps):
        t = k * DT
        k1 = rhs(t, y)
        k2 = rhs(t + DT / 2, y + DT / 2 * k1)
        k3 = rhs(t + DT / 2, y + DT / 2 * k2)
        k4 = rhs(t + DT, y + DT * k3)
        y = y + DT * ((k1 + 2 * k2 + 2 * k3 + k4) / 6)
        if (k + 1) % per_save == 0:
            saved.append(y.copy())
    wall = time.perf_counter() - tic
    return np.asarray(saved)[-1].reshape(problem["p0"].shape), wall


def naive_rk45(problem, duration: float) -> tuple[np.ndarray, float, int]:
    """solve_ivp RK45, rtol 1e-6 (atol default 1e-6), output every 0.1 s; (final, wall, nfev)."""
    from scipy.integrate import solve_ivp

    rhs = naive_rhs(problem)
    t_eval = np.linspace(0.0, duration, round(duration / SAVE_DT) + 1)
    tic = time.perf_counter()
    sol = solve_ivp(
        rhs, (0.0, duration), problem["p0"].reshape(-1), method="RK45", rtol=1e-6, t_eval=t_eval
    )
    wall = time.perf_counter() - tic
    if not sol.success:
        raise RuntimeError(f"solve_ivp failed: {sol.message}")
    return sol.y[:, -1].reshape(problem["p0"].shape), wall, int(sol.nfev)


# ---------------------------------------------------------------- formationkit


def fk_regulation(n: int, duration: float, check_time: float) -> dict:
    """The regulation law through ``simulate`` exactly as ``compare_laws`` builds it, run twice."""
    from formationkit.analysis.compare import perturbed_start
    from formationkit.cli import _comparison_formation
    from formationkit.control import FormationProblem, InitialState, LeaderMotion
    from formationkit.control.regulation import RegulationLaw
    from formationkit.references import Reference
    from formationkit.scenarios.build import compose
    from formationkit.sim import simulate

    spec, _ = _comparison_formation("", n, SEED)
    start = spec.shape[spec.roles().leader - 1]
    reference = Reference.from_strings(
        [f"{float(start[k])!r} + {float(VELOCITY[k])!r}*t" for k in range(spec.dim)],
        field="velocity",
    )
    motion = LeaderMotion(reference, np.asarray(reference(duration)))
    params = RegulationLaw.compare_params(spec.n, float(np.linalg.norm(VELOCITY)))
    p0 = perturbed_start(spec, start, PERTURBATION, SEED)
    loop, state0 = compose(RegulationLaw, FormationProblem(spec, motion, InitialState(p0)), params)
    walls = []
    for _ in range(2):
        tic = time.perf_counter()
        ds = simulate(loop, state0, duration, DT, save_dt=SAVE_DT, seed=SEED).to_dataset()
        walls.append(time.perf_counter() - tic)
    position = ds["position"].sel(time=check_time, method="nearest")
    return {"first": walls[0], "second": walls[1], "final": position.values.tolist()}


def fk_compare(n: int, duration: float) -> dict:
    """``compare_laws`` on the CLI's spec: total wall time and each law's."""
    from formationkit.analysis.compare import compare_laws
    from formationkit.cli import _comparison_formation

    spec, _ = _comparison_formation("", n, SEED)
    tic = time.perf_counter()
    rows = compare_laws(spec, VELOCITY, duration=duration, dt=DT, save_dt=SAVE_DT, seed=SEED).rows
    wall = time.perf_counter() - tic
    return {
        "wall": wall,
        "laws": {r.law: r.wall_time for r in rows if not np.isnan(r.wall_time)},
        "left_out": {r.law: r.note for r in rows if np.isnan(r.wall_time)},
    }


# ---------------------------------------------------------------- one measurement in this process


def run_one(kind: str, n: int, duration: float, naive_duration: float, problem_path) -> dict:
    out: dict = {"kind": kind, "n": n}
    if kind == "import_numpy":
        import scipy.integrate  # noqa: F401
    elif kind == "import_formationkit":
        import jax.numpy as jnp

        import formationkit.analysis.compare  # noqa: F401
        import formationkit.sim  # noqa: F401

        (jnp.zeros(1) + 1).block_until_ready()  # start the XLA CPU client
    elif kind == "compare":
        out |= fk_compare(n, duration)
    elif kind == "fk_regulation":
        out |= fk_regulation(n, duration, naive_duration)
    elif kind in ("naive_rk4", "naive_rk45"):
        if problem_path:
            with np.load(problem_path) as data:
                problem = {k: data[k] for k in data.files}
        else:  # standalone: build it here (imports formationkit, so JAX adds to the RSS)
            problem = build_problem(n)
            out["note"] = "problem built in-process (JAX imported)"
        if kind == "naive_rk4":
            final, wall = naive_rk4(problem, naive_duration)
        else:
            final, wall, out["nfev"] = naive_rk45(problem, naive_duration)
        out |= {"wall": wall, "final": final.tolist(), "horizon": naive_duration}
    else:
        raise SystemExit(f"--one: KIND must be one of {KINDS}, got {kind!r}")
    out["maxrss_kib"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss  # KiB on Linux
    out["vmhwm_kib"] = _vm_hwm_kib()  # cross-check
    return out


_LAUNCHER = "import subprocess, sys; sys.exit(subprocess.call(sys.argv[1:]))"


def _vm_hwm_kib() -> int:
    """VmHWM of /proc/self/status (this process's own peak RSS, reset by execve), or -1."""
    try:
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith("VmHWM:"):
                return int(line.split()[1])
    except OSError:
        pass
    return -1


def child(kind: str, n: int, duration: float, naive_duration: float, problem_path) -> dict:
    # ru_maxrss survives execve: a child exec'd straight from this (JAX-sized) process would start
    # at our RSS high-water mark. A small launcher process forks the measurement instead, so the
    # child's ru_maxrss starts from the launcher's ~10 MiB, not from ours.
    cmd = [sys.executable, "-c", _LAUNCHER]
    cmd += [sys.executable, str(Path(__file__).resolve()), "--one", kind, str(n)]
    cmd += ["--duration", repr(duration), "--naive-duration", repr(naive_duration)]
    if problem_path:
        cmd += ["--problem", str(problem_path)]
    print(f"  running {kind} N = {n} ...", file=sys.stderr, flush=True)
    proc = subprocess.run(cmd, capture_output=True, text=True, check=False)
    if proc.returncode != 0:
        raise SystemExit(f"{kind} N = {n} failed:\n{proc.stderr}")
    lines = [line for line in proc.stdout.splitlines() if line.startswith("{")]
    return json.loads(lines[-1])


# ---------------------------------------------------------------- machine and report


def machine() -> str:
    cpu = "unknown CPU"
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
        mem_kib = next(
            int(line.split()[1])
            for line in Path("/proc/meminfo").read_text().splitlines()
            if line.startswith("MemTotal")
        )
        mem = f"{mem_kib / 2**20:.1f} GiB RAM"
    except (OSError, StopIteration):
        mem = "RAM unknown"
    import jax
    import scipy

    nproc = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    coretype = os.environ.get("OPENBLAS_CORETYPE")
    return (
        f"{platform.platform()}; {cpu}; nproc {nproc}; {mem}; Python {platform.python_version()}; "
        f"jax {jax.__version__} ({jax.default_backend()}); numpy {np.__version__}; "
        f"scipy {scipy.__version__}; OPENBLAS_CORETYPE "
        + (f"= {coretype}" if coretype else "not set")
    )


def _mib(r: dict) -> float:
    return r["maxrss_kib"] / 1024


def _ratio(naive: dict, fk: dict, scale: float) -> str:
    wall = naive["wall"] * scale
    return (
        f"time {wall / fk['second']:.3g}x vs run only, {wall / fk['first']:.3g}x vs compile + run; "
        f"RSS {_mib(naive) / _mib(fk):.2f}x"
    )


def report(results: dict, imports: tuple[dict, dict], duration: float, naive_duration: float):
    scale = duration / naive_duration
    scaled = f" (measured over {naive_duration:g} s, scaled x{scale:g})" if scale != 1 else ""
    rows = [
        ("interpreter + numpy, scipy imports only", "-", float("nan"), _mib(imports[0]), "-"),
        ("interpreter + formationkit, JAX imports only", "-", float("nan"), _mib(imports[1]), "-"),
    ]
    notes = []
    for n, r in results.items():
        comp, fk, rk4, rk45 = r["compare"], r["fk_regulation"], r["naive_rk4"], r["naive_rk45"]
        rows += [
            (f"formationkit compare_laws, {len(comp['laws'])} laws (incl. JIT compile)", n,
             comp["wall"], _mib(comp), "-"),
            ("formationkit regulation, 1st run (compile + run)", n, fk["first"], _mib(fk), "-"),
            ("formationkit regulation, 2nd run (run only)", n, fk["second"], _mib(fk), "-"),
            (f"naive RK4 dt 0.01, Python loop (fair baseline){scaled}", n,
             rk4["wall"] * scale, _mib(rk4), _ratio(rk4, fk, scale)),
            (f"naive solve_ivp RK45 rtol 1e-6, Python loop{scaled}", n,
             rk45["wall"] * scale, _mib(rk45), _ratio(rk45, fk, scale)),
        ]  # fmt: skip
        fk_final = np.asarray(fk["final"])
        d4 = np.abs(np.asarray(rk4["final"]) - fk_final).max()
        d45 = np.abs(np.asarray(rk45["final"]) - fk_final).max()
        per_law = ", ".join(f"{k} {v:.3g} s" for k, v in comp["laws"].items())
        left = "; ".join(f"{k}: {v}" for k, v in comp["left_out"].items())
        notes += [
            f"- N = {n}: max |p_naive - p_formationkit| at t = {naive_duration:g} s: "
            f"RK4 {d4:.2e}, RK45 {d45:.2e} (RK45: {rk45['nfev']} RHS evaluations vs RK4's "
            f"{4 * round(naive_duration / DT)}).",
            f"- N = {n}: compare_laws per law (simulate + to_dataset): {per_law}"
            + (f"; left out: {left}" if left else "") + ".",
        ]  # fmt: skip
    every = list(imports) + [m for r in results.values() for m in r.values()]
    gap = max(abs(m["maxrss_kib"] - m["vmhwm_kib"]) for m in every) / 1024
    notes.append(
        f"- Peak RSS is each subprocess's ru_maxrss (it includes the interpreter and imports: see "
        f"the two import-only rows); /proc/self/status VmHWM agrees within {gap:.1f} MiB."
    )
    head = ["measurement", "N", "wall time [s]", "peak RSS [MiB]", "ratio naive/formationkit"]
    lines = ["| " + " | ".join(head) + " |", "|---|---:|---:|---:|---|"]
    for name, n, wall, rss, ratio in rows:
        wall_s = "-" if np.isnan(wall) else f"{wall:.3g}"
        lines.append(f"| {name} | {n} | {wall_s} | {rss:.0f} | {ratio} |")
    return "\n".join(lines) + "\n", notes


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--agents", type=int, nargs="+", default=[100, 1000])
    parser.add_argument("--quick", action="store_true", help="N = 100 only, 10 s of motion")
    parser.add_argument("--duration", type=float, default=None, help="seconds of motion (50)")
    parser.add_argument(
        "--naive-duration",
        type=float,
        default=None,
        help="shorter horizon for the naive runs, their wall time scaled linearly",
    )
    parser.add_argument("--out", type=Path, default=HERE / "results-compare.md")
    parser.add_argument("--one", nargs=2, metavar=("KIND", "N"), help=argparse.SUPPRESS)
    parser.add_argument("--problem", type=Path, default=None, help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    duration = args.duration or (10.0 if args.quick else 50.0)
    naive_duration = args.naive_duration or duration
    if args.one:
        kind, n = args.one[0], int(args.one[1])
        print(json.dumps(run_one(kind, n, duration, naive_duration, args.problem)), flush=True)
        return

    from formationkit.atomic import write_text

    agents = [100] if args.quick else args.agents
    host = machine()
    print(f"machine: {host}", file=sys.stderr)
    imports = (child("import_numpy", 0, duration, naive_duration, None),
               child("import_formationkit", 0, duration, naive_duration, None))  # fmt: skip
    results = {}
    with tempfile.TemporaryDirectory() as tmp:
        for n in agents:
            problem = Path(tmp) / f"problem-{n}.npz"
            np.savez(problem, **build_problem(n))
            results[n] = {
                kind: child(kind, n, duration, naive_duration, problem)
                for kind in ("compare", "fk_regulation", "naive_rk4", "naive_rk45")
            }
    table, notes = report(results, imports, duration, naive_duration)
    title = (
        f"# formationkit compare: speed and memory{' (quick)' if args.quick else ''}\n\n"
        f"Henneberg MPF (`--agents N --seed 1`), leader velocity {VELOCITY}, {duration:g} s, "
        f"RK4 dt = {DT}, records every {SAVE_DT} s. Each measurement in a fresh subprocess; "
        f"peak RSS = its ru_maxrss. Ratio > 1: formationkit is faster / lighter.\n\n"
        f"Machine: {host}\n\n"
        f"Run: `.venv/bin/python benchmarks/compare_benchmark.py"
        f"{' --quick' if args.quick else ''}` on {time.strftime('%Y-%m-%d %H:%M')}\n\n"
    )
    text = title + table + "\n" + "\n".join(notes) + "\n"
    print(text)
    write_text(args.out, text)
    print(f"written to {args.out}", file=sys.stderr)


if __name__ == "__main__":
    main()
