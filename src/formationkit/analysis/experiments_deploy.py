"""Deployment experiments of ``make reproduce`` (beyond the thesis, whose laws are proved for
ideal feedback: Theorem 3.5.1 for (3.24)), each writing ``out/NAME/`` and returning claims:
:func:`margins`, :func:`loss`, :func:`faults`, :func:`failure` (:mod:`formationkit.sim.deployment`).

Cost: a delay or a period is loop structure (a buffer's depth, a hold's steps), so each value
tried costs a compile (0.5-2.5 s here) against 0.03-0.4 s of running, and a sweep a compile per
group of runs of one structure: runs are short, steps as coarse as the resolution allows (Euler
for single and RK4 for double integrators are exact under a held command), sweeps small.
"""

from __future__ import annotations

import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from functools import cache
from pathlib import Path

import numpy as np

from formationkit.analysis.claims_base import Claim

THREADS = 2
"""Runs of different structures at once (XLA compiles release the GIL): this machine's cores."""
BEYOND = "beyond the thesis (ideal feedback only)"


def _threads(fn, jobs: list) -> list:
    """``[fn(*job) for job in jobs]``, :data:`THREADS` at a time."""
    with ThreadPoolExecutor(THREADS) as pool:
        return list(pool.map(lambda job: fn(*job), jobs))


def _build(name: str, sets: list[str]):  # the built-in scenario with the overrides, built
    from formationkit.scenarios import load_scenario, resolve
    from formationkit.scenarios.build import build

    source, text = resolve(name)
    return build(load_scenario(text, source, sets), source)


def _listing(xs, cells) -> str:
    """``"x1: c1, x2: c2, ..."``: numbers as ``g``, cells as 3 digits (or text)."""
    cells = [c if isinstance(c, str) else f"{c:.3g}" for c in cells]
    xs = [x if isinstance(x, str) else f"{x:g}" for x in xs]
    return ", ".join(f"{x}: {c}" for x, c in zip(xs, cells, strict=True))


@dataclass(frozen=True)
class MarginLaw:
    """How one law's margins are measured: its scenario, test (a key of :data:`JUDGES`),
    overrides, and per field (``delay``, ``period``) ``(step [s], lo, hi)``: a value is a whole
    number of steps (the run's dt; a delay runs with period = dt), searched from [lo, hi]."""

    name: str
    judge: str
    sets: tuple[str, ...]
    grids: dict
    moved: tuple = ()  # the second start's displacement of every agent (judge "gap")


SHIFT = ((0.2, 0.0), (0.0, 0.2), (0.1, 0.0), (0.0, -0.1), (0.2, 0.0))
CFSFC_START = "initial.positions=[[0, 0], [-0.8560254037844386, 0.5], [-0.8660254037844386, -0.49]]"
MARGIN_LAWS = (
    MarginLaw("fig3.6", "gap", ("simulation.method=euler", "simulation.duration=15",
              "simulation.save_dt=0.05"), {"delay": (0.001, 130, 131), "period": (0.001, 166, 167)},
              SHIFT),
    MarginLaw("ch3-virtual-leader", "gap", ("simulation.method=euler", "simulation.duration=60",
              "simulation.save_dt=0.15"), {"delay": (0.015, 104, 105), "period": (0.015, 133, 134)},
              SHIFT),
    MarginLaw("ch3-cfsfc", "error", ("simulation.duration=40", "simulation.save_dt=0.05",
              CFSFC_START, "initial.velocities=[[1.0, 0.5], [1.0, 0.5], [1.0, 0.5]]"),
              {"delay": (0.002, 66, 67), "period": (0.005, 62, 63)}),
    MarginLaw("ch3-hierarchical", "rest", ("simulation.method=euler", "simulation.duration=20",
              "simulation.save_dt=0.02"), {"delay": (0.002, 49, 50), "period": (0.002, 71, 72)}),
)  # fmt: skip
"""Each search starts from the one-step bracket a full bisection found from 4-40 steps (about
the exact margins of fig3.6 and the virtual leader; CFSFC and hierarchical: from a coarse scan),
so make reproduce checks both ends, 2 runs a margin; an end that fails its check widens the
bracket and the search bisects (:func:`_bisect`)."""
JUDGES = {
    "gap": "the position gap of two runs from two starts decays",
    "error": "the distance error decays, from 0.01 m off the shape",
    "rest": "the formation comes to rest (distance errors constant to 1e-9 m)",
}


def _judge(law: MarginLaw, field: str, steps: int) -> bool:
    """Whether ``law`` is stable with ``deployment.<field>`` = ``steps`` whole steps."""
    import jax

    from formationkit.analysis.margins import growth_rate
    from formationkit.errors import SimulationError
    from formationkit.sim import simulate_batch

    step = law.grids[field][0]
    sets = [*law.sets, f"simulation.dt={step}", f"deployment.{field}={round(steps * step, 9)}"]
    b = _build(law.name, sets)
    (x0, rest), states = b.state0, [b.state0]
    if law.judge == "gap":  # a second start, same history: any is a homogeneous response
        states.append(({**x0, "position": x0["position"] + np.asarray(law.moved)}, rest))
    states = jax.tree_util.tree_map(lambda *s: np.stack([np.asarray(a) for a in s]), *states)
    kwargs = {k: v for k, v in b.run_kwargs.items() if k != "seed"}
    try:
        out = simulate_batch(b.loop, states, **kwargs)
    except SimulationError:  # it blew up
        return False
    t = out["time"]
    if law.judge == "gap":
        gap = np.abs(out["position"][1] - out["position"][0]).reshape(len(t), -1).max(axis=1)
        return growth_rate(t, gap) < 0 or gap[-1] < 1e-9 * gap[0]
    e = np.abs(out["distance_error"][0]).reshape(len(t), -1)
    if law.judge == "error":
        worst = e.max(axis=1)
        return growth_rate(t, worst) < 0 and worst[t >= 0.9 * t[-1]].max() < worst[0]
    tail = e[t >= 0.75 * t[-1]]
    return float((tail.max(axis=0) - tail.min(axis=0)).max()) < 1e-9


def _bisect(stable, lo: int, hi: int) -> tuple[int, int]:
    """(largest stable, smallest unstable) whole steps from [lo, hi]; a failed end moves out."""
    while not stable(lo):
        if lo <= 1:
            return 0, 1
        lo, hi = max(1, lo - 2 * (hi - lo)), lo
    while stable(hi):
        lo, hi = hi, hi + 2 * (hi - lo)
    while hi - lo > 1:
        mid = (lo + hi) // 2
        lo, hi = (mid, hi) if stable(mid) else (lo, mid)
    return lo, hi


def measure_margin(law: MarginLaw, field: str) -> dict:
    """``law``'s margin in ``deployment.<field>``: the bracket (s), its runs and seconds."""
    start, stable = time.perf_counter(), cache(lambda steps: _judge(law, field, steps))
    step, lo, hi = law.grids[field]
    below, above = _bisect(stable, lo, hi)
    return {"law": law.name, "field": field, "stable": round(below * step, 9),
            "unstable": round(above * step, 9), "resolution": step,
            "runs": stable.cache_info().currsize,
            "seconds": time.perf_counter() - start, "judge": law.judge}  # fmt: skip


def linear_margins(name: str) -> tuple[float, float] | None:
    """Exact (delay, sampling) margins of the linear loop: BK of (3.27) for fig3.6, the position
    Jacobian -k I of the virtual leader (3.2); None for the nonlinear laws."""
    from formationkit.analysis import margins as m
    from formationkit.analysis.claims_base import law_params
    from formationkit.scenarios import load_scenario, resolve

    if name == "fig3.6":  # k_1..k_5 of section 3.5.2
        a = m.regulation_closed_loop(law_params(load_scenario(*reversed(resolve(name)))).gains)
    elif name == "ch3-virtual-leader":
        a = m.scenario_jacobian(name)
    else:
        return None
    n = a.shape[0]
    return m.delay_margin(a), m.sampling_margin(np.zeros((n, n)), np.eye(n), a)


def margins(out: Path, laws=MARGIN_LAWS) -> list[Claim]:
    """ch3-margins: the delay margin and the largest sampling period of the regulation law
    (3.24) on fig3.6 and of the virtual-leader (3.2), CFSFC (3.5) and hierarchical (3.6)-(3.7)
    laws, on ``deployment.delay`` and ``deployment.period`` (:data:`MARGIN_LAWS`).

    Stable (:data:`JUDGES`): the linear loops (fig3.6, the virtual leader) if the growth rate
    (:func:`~formationkit.analysis.margins.growth_rate`, last half of the run) of the gap of two
    runs from two starts is negative: the homogeneous response, free of the error the moving
    reference leaves; CFSFC if that of its distance error from 0.01 m off the shape is, and it
    ends below its start (rotations are neutral: two runs need not meet; past the margin it
    grows to a bounded oscillation); the hierarchical law if at rest over the last quarter (its
    dead zone stops the agents in finite time; past the margin one chatters in a limit cycle).
    A run that blows up is unstable. Resolution, one step dt: 1 ms for fig3.6 (15 s runs; 0.8 %
    and 0.6 % of its margins), 15 ms for the virtual leader (60 s, its time constant is 1 s;
    1 %, 0.8 %), 2 and 5 ms for CFSFC (40 s; 1.5 %, 1.6 %), 2 ms for the hierarchical law (20 s;
    2 %, 1.4 %). A delay runs with the law sampled every step, whose hold adds about dt / 2: a
    linear loop's measures about tau* - dt / 2. A claim with an exact margin
    (:func:`linear_margins`) holds if it is within one step of the bracket. Writes the table
    (``margins.csv``, ``.md``, ``delay-and-sampling-margins.png``).
    """
    from formationkit.plotting.deployment import write_margin_table

    folder = Path(out) / "ch3-margins"
    folder.mkdir(parents=True, exist_ok=True)
    jobs = sorted(((law, f) for law in laws for f in ("delay", "period")), key=lambda j: j[1])
    rows = _threads(measure_margin, jobs)  # the dearer delay compiles first
    exact = {law.name: linear_margins(law.name) for law in laws}
    for row in rows:
        theory = exact[row["law"]]
        row["exact"] = None if theory is None else theory[row["field"] == "period"]
    write_margin_table(folder, rows, JUDGES)
    return [_margin_claim(row) for row in rows]


def _margin_claim(row: dict) -> Claim:
    what = "delay margin" if row["field"] == "delay" else "largest sampling period"
    s, u, r, exact = row["stable"], row["unstable"], row["resolution"], row["exact"]
    measured = (
        f"stable at {s:.4g} s, unstable at {u:.4g} s (resolution {r * 1e3:g} ms = "
        f"{100 * r / u:.1f} %; {row['runs']} runs; stable if "
        f"{JUDGES[row['judge']]})" + ("" if exact is None else f"; exact {exact:.4f} s")
    )
    formula = {"fig3.6": ", (3.27)", "ch3-virtual-leader": ", -k I of (3.2)"}.get(row["law"], "")
    return Claim(scenario="ch3-margins", where=row["law"] + formula,
                 claim=f"a finite {what}, resolved to {r * 1e3:g} ms (no linear theory)"
                 if exact is None else f"the measured {what} agrees with the linear theory "
                 "within the resolution", thesis_value=BEYOND, measured=measured,
                 holds=bool(s > 0 and np.isclose(u - s, r)) if exact is None
                 else bool(s - r - 1e-12 <= exact <= u + r + 1e-12))  # fmt: skip


LOSS_LAWS = ("fig3.6", "virtual-leader", "cfsfc", "hierarchical")
"""Sweeps ``ch3-loss-NAME`` and ``ch3-burst-NAME``: the regulation, virtual-leader, CFSFC and
hierarchical laws (the sliding-mode and speed-profile laws would cost another 12-13 s)."""
DEAD_ZONE = {"hierarchical": 0.05}
"""eps_f of (3.7) of the go-to law: it stops within it, wherever it enters it."""
STATIONARY, PERIOD = 0.3, 0.01  # the burst sweeps' main diagonal; the message period (s)


def _rises(means) -> bool:
    """Non-decreasing, up to 2 % of each value (the seeds' scatter) and 1e-9 m."""
    return bool(np.all(np.diff(means) >= -0.02 * np.asarray(means)[:-1] - 1e-9))


def loss(out: Path, laws=LOSS_LAWS) -> list[Claim]:
    """ch3-loss: the rms distance error after the transient of the chapter-3 laws, sampled every
    10 ms (dt 10 ms), against message loss (the law holds the newest message that arrived): the
    sweeps ``ch3-loss-NAME`` (independent loss 0 to 0.9, 4 seeds) and ``ch3-burst-NAME``
    (Gilbert-Elliott at a stationary loss of 0.3, mean bursts of 1.43 (independent), 4.3 and
    12.9 messages, 3 seeds; their files say more). The continuous laws' error is claimed to rise
    with the loss and the burst length (:func:`_rises`); the go-to law (3.6)-(3.7) stops
    anywhere in its dead zone eps_f, so its error is claimed below 2 eps_f instead. Writes the
    stores and ``error-against-message-loss.png``."""
    from formationkit.plotting import save_figure
    from formationkit.plotting.deployment import loss_curves, plot_loss
    from formationkit.sweep import run_builtin_sweep

    folder = Path(out) / "ch3-loss"
    names = [f"ch3-{kind}-{law}" for law in laws for kind in ("loss", "burst")]
    stores = {n: run_builtin_sweep(n, folder / n) for n in names}  # on _threads: no faster
    curves, claims = {}, []
    for law in laws:
        pair = (stores[f"ch3-{kind}-{law}"] for kind in ("loss", "burst"))
        c = curves[law] = loss_curves(*pair, STATIONARY)
        m_loss, m_burst = ([np.mean(r) for r in c[k][1]] for k in ("loss", "burst"))
        every = np.concatenate([*c["loss"][1], *c["grid"]])  # the grid holds the burst curve
        blew = int(np.sum(~np.isfinite(every)))
        measured = (
            f"rms after the transient, seed means: loss {_listing(c['loss'][0], m_loss)} m; bursts "
            f"at a stationary loss of {STATIONARY:g}, mean length [ms] "
            f"{_listing(1e3 * PERIOD * np.asarray(c['burst'][0]), m_burst)} m; {blew} of "
            f"{every.size} runs blew up"
        )
        if law in DEAD_ZONE:
            claim = f"the error stays within 2 eps_f = {2 * DEAD_ZONE[law]:g} m at every loss"
            holds = blew == 0 and float(np.max(every)) <= 2 * DEAD_ZONE[law]
        else:
            claim = "the error rises with the loss probability and with the burst length"
            holds = blew == 0 and _rises(m_loss) and _rises(m_burst)
        claims.append(Claim(scenario="ch3-loss", where=f"ch3-loss-{law}, ch3-burst-{law}",
                            claim=claim, thesis_value=BEYOND, measured=measured,
                            holds=bool(holds)))  # fmt: skip
    save_figure(plot_loss(curves, STATIONARY, PERIOD), folder / "error-against-message-loss.png")
    return claims


def faults(out: Path) -> list[Claim]:
    """ch5-ch6-faults: station keeping (fig5.4, (5.33)-(5.35)) and target capture (fig6.4,
    (6.15)-(6.16)) with their ranges (``station_range``) lost or off by outliers: the sweeps
    ``ch5-faults-*`` (30 s at a 2-ms period: at 10 ms the Euler step of the estimator's state
    diverges under loss; 2 seeds) scored by the rms of norm(p_A - p_A*) over 15-30 s, where it
    has settled (its final value is one sample of a vehicle dithering about p_A*), and
    ``ch6-faults-*`` (60 s at 10 ms, 3 seeds) scored by the capture time (the settling time of
    norm(p_A - p_T) below eps_d = 0.2; inf: none). Writes the stores and
    ``station-keeping-and-capture-against-range-faults.png``."""
    from formationkit.plotting import save_figure
    from formationkit.plotting.deployment import fault_curves, plot_faults
    from formationkit.sweep import run_builtin_sweep

    folder = Path(out) / "ch5-ch6-faults"
    names = [f"ch{c}-faults-{k}" for c in (5, 6) for k in ("loss", "outliers")]
    stores = {n: run_builtin_sweep(n, folder / n) for n in names}
    metrics = {"ch5-faults": "rms_tracking_error", "ch6-faults": "tracking_settling_time"}
    station, capture = (fault_curves(stores[f"{c}-loss"], stores[f"{c}-outliers"], m)
                        for c, m in metrics.items())  # fmt: skip
    fig = plot_faults(station, capture, 60.0)
    save_figure(fig, folder / "station-keeping-and-capture-against-range-faults.png")

    def caught(r) -> str:  # captured / runs, by the latest capture
        hit = r[np.isfinite(r)]
        return f"{hit.size}/{r.size}" + (f" by {hit.max():.3g} s" if hit.size else "")

    def text(data, cell, per: str) -> str:
        rows = [("", data["loss"])] if per == "loss" else data["outliers"].items()
        return "; ".join(f"{f'size {s:g} m: ' if s else ''}{_listing(x, map(cell, r))}"
                         for s, (x, r) in rows)  # fmt: skip

    s_loss, lost = np.concatenate(station["loss"][1]), dict(zip(*station["loss"], strict=True))
    s_out = {s: [np.mean(r) for r in c[1]] for s, c in station["outliers"].items()}
    big = np.mean(dict(zip(*station["outliers"][2.0], strict=True))[0.01])  # 1 % of 2 m
    base = float(np.mean(capture["loss"][1][0]))  # loss 0
    shares = [[np.isfinite(r).mean() for r in c[1]] for c in capture["outliers"].values()]
    checks = [
        ("fig5.4, ch5-faults-loss", "range dropouts leave station keeping bounded: rms error "
         "below 0.25 m up to a loss of 0.9", "rms norm(p_A - p_A*) over 15-30 s, seed means, "
         f"per loss: {text(station, np.mean, 'loss')} m (max {s_loss.max():.3g})",
         bool(np.all(s_loss < 0.25))),
        ("fig5.4, ch5-faults-outliers", "outliers cost more than dropouts: 1 % of 2-m outliers "
         "cost more than 30 % of the ranges lost, and the error rises with the fraction",
         f"rms over 15-30 s, seed means, per outlier fraction, {text(station, np.mean, 'outliers')}"
         " m", bool(big > np.mean(lost[0.3]) and all(map(_rises, s_out.values())))),
        ("fig6.4, ch6-faults-loss", "capture survives range dropouts up to 0.9, within 1.5 s of "
         "the loss-free capture time", "captured / runs (by the latest capture) per loss: "
         f"{text(capture, caught, 'loss')}",
         bool(all(np.all(np.abs(r - base) <= 1.5) for r in capture["loss"][1]))),
        ("fig6.4, ch6-faults-outliers", "outliers delay or prevent capture: the share captured "
         "in 60 s falls with the outlier fraction", "captured / runs in 60 s (by the latest "
         f"capture) per outlier fraction, {text(capture, caught, 'outliers')}",
         bool(all(np.all(np.diff(f) <= 1e-12) for f in shares))),
    ]  # fmt: skip
    return [Claim(scenario="ch5-ch6-faults", where=w, claim=c, thesis_value=BEYOND, measured=m,
                  holds=h) for w, c, m, h in checks]  # fmt: skip


FAIL_MODES = ("stop", "freeze", "vanish")


def _failure_run(mode: str, agent: int, at: float, duration: float) -> dict:
    from formationkit.sim import simulate

    sets = ["simulation.dt=0.01", "simulation.method=euler", "simulation.save_dt=0.05",
            f"simulation.duration={duration:g}", "deployment.period=0.01"]  # fmt: skip
    if mode != "none":
        sets.append(f"deployment.failures=[{{agent={agent}, time={at:g}, mode='{mode}'}}]")
    b = _build("fig3.6", sets)
    r = simulate(b.loop, b.state0, **b.run_kwargs)
    return {"time": r.time, "distance_error": r["distance_error"], "position": r["position"],
            "edges": [tuple(e) for e in b.loop.constraint_edges]}  # fmt: skip


def failure(out: Path, agent: int = 3, at: float = 10.0, duration: float = 30.0) -> list[Claim]:
    """ch3-failure: agent ``agent`` of fig3.6 failing at ``at`` in each mode (stop: it halts;
    freeze: it keeps its last command; vanish: it halts and its followers' rows of it are lost,
    so they hold the last they received) beside a run without failure; (3.24) sampled every
    10 ms, Euler steps of 10 ms, 30 s. Under (3.24) agent i steers by zeta_i (3.17), its offset
    from agent i - 1 only, so the agents behind the failed one (its followers, whose constraint
    edges lead to it, and theirs) go with it; Remark 3.5.1's switch to agent i - 2 is not
    modelled. Each claim states in numbers and checks the errors on the edges among the agents
    behind (after ``at`` + 1 s) and to those ahead (at the end), and the speeds. Writes
    ``agent-A-failing-at-T-s.png``."""
    from formationkit.plotting import save_figure
    from formationkit.plotting.deployment import edge_groups, plot_failure

    folder = Path(out) / "ch3-failure"  # save_figure makes it
    modes = ("none", *FAIL_MODES)
    runs = dict(zip(modes, _threads(_failure_run, [(m, agent, at, duration) for m in modes]),
                    strict=True))  # fmt: skip
    edges = runs["none"]["edges"]
    fig = plot_failure(runs, edges, agent, at)
    save_figure(fig, folder / f"agent-{agent}-failing-at-{at:g}-s.png")
    followers, inner, ahead = edge_groups(edges, agent)  # agents; edges' columns
    name = [f"({i},{j})" for i, j in edges]
    claims = []
    for mode in FAIL_MODES:
        t, e, p = runs[mode]["time"], np.abs(runs[mode]["distance_error"]), runs[mode]["position"]
        k0 = int(np.searchsorted(t, at))
        speed = np.linalg.norm(p[-1] - p[-2], axis=-1) / (t[-1] - t[-2])
        drift = np.linalg.norm(p[-1, agent - 1] - p[k0, agent - 1]) / (t[-1] - t[k0])
        inside = dict(zip(inner, e[t >= at + 1.0][:, inner].max(axis=0), strict=True))
        measured = (
            f"agent {agent} moves {drift:.3g} m/s on average after t = {at:g} s, its followers "
            f"{_listing(followers, speed[np.asarray(followers) - 1])} m/s at t = {duration:g} s; "
            f"largest |d_ij - d_ij*| after t = {at + 1:g} s on "
            f"{_listing([name[k] for k in inner], inside.values())} m; at t = {duration:g} s on "
            f"{_listing([name[k] for k in ahead], e[-1, ahead])} m (no failure: "
            f"{np.abs(runs['none']['distance_error']).max():.3g} m at most)"
        )
        if mode == "vanish":
            lost = [v for k, v in inside.items() if edges[k][1] == agent]
            kept = [v for k, v in inside.items() if edges[k][1] != agent]
            claim = (f"vanish: the followers keep their last view of agent {agent} and drift "
                     "off it (> 0.5 m), keeping their other edges (< 0.05 m)")  # fmt: skip
            holds = min(lost) > 0.5 and max(kept, default=0.0) < 0.05
        else:
            claim = (f"{mode}: the agents behind agent {agent} go with it (edges < 0.05 m), "
                     "their edges to the agents ahead open (> 1 m)")  # fmt: skip
            holds = max(inside.values()) < 0.05 and e[-1, ahead].max() > 1.0
            if mode == "stop":
                holds = holds and max(speed[i - 1] for i in followers) < 1e-6
        claims.append(Claim(scenario="ch3-failure", where=f"fig3.6, agent {agent} at {at:g} s",
                            claim=claim, thesis_value="Remark 3.5.1: A_i may switch to A_{i-2}",
                            measured=measured, holds=bool(holds)))  # fmt: skip
    return claims
