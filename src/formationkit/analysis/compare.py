"""Every chapter-3 law on one formation and one leader motion, side by side.

``compare_laws`` builds each applicable law of :data:`formationkit.control.LAWS`
on the same :class:`~formationkit.control.setup.FormationSpec`, the same
straight-line leader motion and the same perturbed start, runs it and measures:

* shape error: max and RMS of |d_ij - d_ij*| over the constraint edges after the transient;
* leader tracking error: max ||p_1 - p_1*(t)|| after the transient;
* control effort: the integral of sum_i ||u_i||^2 over the run (trapezoid on the records);
* peak speed: max over agents and time of ||v_i||;
* time to shape: the first record time after which max |d_ij - d_ij*| stays <= the tolerance.

Laws that cannot apply (the speed-profile laws (3.35)-(3.39) are two-agent
laws) are listed with the reason. The thesis gives no common gains; the
defaults of :func:`default_params` are formationkit's choice, stated there.
"""

from __future__ import annotations

import csv
import io
import time
from dataclasses import asdict, dataclass

import numpy as np

from formationkit.errors import FormationError

METRICS = (
    ("shape_max", "shape error max"),
    ("shape_rms", "shape error RMS"),
    ("tracking_max", "leader tracking max"),
    ("effort", "control effort"),
    ("peak_speed", "peak speed"),
    ("time_to_shape", "time to shape [s]"),
    ("wall_time", "wall time [s]"),
)


@dataclass(frozen=True)
class CompareRow:
    """One law's numbers (NaN where the law was left out, with ``note`` saying why)."""

    law: str
    plant: str
    agents: int
    shape_max: float = float("nan")
    shape_rms: float = float("nan")
    tracking_max: float = float("nan")
    effort: float = float("nan")
    peak_speed: float = float("nan")
    time_to_shape: float = float("nan")
    wall_time: float = float("nan")
    note: str = ""


@dataclass(frozen=True)
class Comparison:
    """The result of :func:`compare_laws`: a row per law, the runs, and the leader's reference."""

    rows: list[CompareRow]
    datasets: dict
    leader: int
    reference: object


def straight_line(start, velocity):
    """The leader reference p_1*(t) = start + velocity t as a Reference (derivatives by jacfwd)."""
    from formationkit.references import Reference

    parts = [f"{float(a)!r} + {float(b)!r}*t" for a, b in zip(start, velocity, strict=True)]
    return Reference.from_strings(parts, field="velocity")


def default_params(name: str, n: int, speed: float) -> dict:
    """Common-ground parameters of each law for the comparison (formationkit's choice).

    Proportional laws use gain 2 /s for every agent; sliding mode alpha = 1,
    beta = 3 (above the leader's speed per axis, the sliding condition);
    hierarchical: the leader at the reference's speed, followers twice as fast
    (they must outrun the leader to close up), eps_f = 0.05; CFSFC its (3.5) gains.
    """
    table = {
        "virtual_leader": {"gains": [2.0], "feedforward": True},
        "regulation": {"gains": [2.0] * n},
        "sliding_mode": {"alpha": 1.0, "beta": 3.0},
        "hierarchical": {"speeds": [speed] + [2.0 * speed] * (n - 1), "eps_f": 0.05},
        "cfsfc": {},
        "speed_profile": {},
    }
    return dict(table.get(name, {}))


def perturbed_start(spec, leader_position, perturbation: float, seed: int) -> np.ndarray:
    """The shape with the leader at ``leader_position``, followers moved by N(0, perturbation^2)."""
    roles = spec.roles()
    p0 = spec.shape - spec.shape[roles.leader - 1] + np.asarray(leader_position, dtype=float)
    rng = np.random.default_rng(seed)
    noise = perturbation * rng.standard_normal(p0.shape)
    noise[roles.leader - 1] = 0.0
    return p0 + noise


def _time_to_shape(t: np.ndarray, err: np.ndarray, tolerance: float) -> float:
    worst = np.abs(err).max(axis=1)
    above = np.flatnonzero(worst > tolerance)
    if above.size == 0:
        return float(t[0])
    if above[-1] == len(t) - 1:
        return float("inf")
    return float(t[above[-1] + 1])


def measure(ds, leader: int, reference, transient: float, tolerance: float) -> dict:
    """The comparison metrics of one result dataset (see the module docstring)."""
    t = ds["time"].values
    late = t >= t[0] + transient - 1e-12
    err = ds["distance_error"].values
    p1 = ds["position"].sel(agent=leader).values
    ref = np.stack([np.asarray(reference(float(tk))) for tk in t])
    u = ds["control"].values.reshape(len(t), -1)
    speed_source = ds["velocity"].values if "velocity" in ds else ds["control"].values
    return {
        "shape_max": float(np.abs(err[late]).max()),
        "shape_rms": float(np.sqrt(np.mean(err[late] ** 2))),
        "tracking_max": float(np.linalg.norm(p1[late] - ref[late], axis=-1).max()),
        "effort": float(np.trapezoid(np.sum(u**2, axis=1), t)),
        "peak_speed": float(np.linalg.norm(speed_source, axis=-1).max()),
        "time_to_shape": _time_to_shape(t, err, tolerance),
    }


def compare_laws(
    spec,
    velocity,
    *,
    duration: float = 50.0,
    dt: float = 0.01,
    save_dt: float = 0.1,
    transient: float = 10.0,
    tolerance: float = 0.05,
    perturbation: float = 0.05,
    seed: int = 0,
    laws: list[str] | None = None,
    progress=None,
) -> Comparison:
    """Run every applicable law on ``spec`` with the leader moving at constant ``velocity``.

    The leader's reference is the straight line p_1*(t) = p_1(0) + velocity t;
    go-to laws head for p_1*(duration).
    """
    from formationkit.control import LAWS
    from formationkit.control.setup import InitialState, LeaderMotion
    from formationkit.sim import simulate

    velocity = np.asarray(velocity, dtype=float)
    if velocity.shape != (spec.dim,) or not np.all(np.isfinite(velocity)):
        raise FormationError(
            f"velocity: need {spec.dim} finite components, got {velocity.tolist()}"
        )
    for name, value in (("tolerance", tolerance), ("perturbation", perturbation + 1e-300)):
        if not (np.isfinite(value) and value > 0):
            raise FormationError(f"{name}: must be > 0, got {value}")
    roles = spec.roles()
    start = spec.shape[roles.leader - 1]
    reference = straight_line(start, velocity)
    motion = LeaderMotion(reference, np.asarray(reference(duration)))
    p0 = perturbed_start(spec, start, perturbation, seed)
    speed = float(np.linalg.norm(velocity))
    rows, datasets = [], {}
    for name in laws or list(LAWS):
        module = LAWS[name]
        if getattr(module, "NEEDS", "formation") != "formation":
            if laws:  # asked for by name: say why it is not compared
                rows.append(CompareRow(name, module.PLANT, spec.n, note="not a formation law"))
            continue
        if name == "speed_profile" and spec.n != 2:
            rows.append(CompareRow(name, module.PLANT, spec.n, note="two-agent law (3.35)-(3.39)"))
            continue
        if module.PLANT == "brunovsky":
            rows.append(
                CompareRow(
                    name, module.PLANT, spec.n, note="needs uncertain Brunovsky agents (ch. 4)"
                )
            )
            continue
        if name == "hierarchical" and spec.dim != 2:
            rows.append(CompareRow(name, module.PLANT, spec.n, note="planar law (circle targets)"))
            continue
        params = module.Params.model_validate(default_params(name, spec.n, speed))
        initial = InitialState(
            p0, np.zeros_like(p0) if module.PLANT == "double_integrator" else None
        )
        try:
            loop, state0 = module.build_loop(spec, motion, params, initial)
        except FormationError as err:
            rows.append(CompareRow(name, module.PLANT, spec.n, note=f"left out: {err}"))
            continue
        if progress:
            progress(name)
        tic = time.perf_counter()
        ds = simulate(loop, state0, duration, dt, save_dt=save_dt, seed=seed).to_dataset()
        wall = time.perf_counter() - tic
        metrics = measure(ds, roles.leader, reference, transient, tolerance)
        rows.append(CompareRow(name, module.PLANT, spec.n, wall_time=wall, **metrics))
        datasets[name] = ds
    return Comparison(rows, datasets, roles.leader, reference)


def _fmt(value: float) -> str:
    if np.isnan(value):
        return "-"
    if np.isinf(value):
        return "never"
    return f"{value:.4g}"


def to_markdown(rows: list[CompareRow], title: str = "") -> str:
    """The comparison as a Markdown table."""
    head = ["law", "plant"] + [label for _, label in METRICS] + ["note"]
    lines = [f"## {title}", ""] if title else []
    lines += ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r in rows:
        cells = [r.law, r.plant] + [_fmt(getattr(r, key)) for key, _ in METRICS] + [r.note]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def to_csv(rows: list[CompareRow]) -> str:
    """The comparison as CSV (one row per law, NaN where left out)."""
    buf = io.StringIO()
    fields = list(asdict(rows[0]))
    writer = csv.DictWriter(buf, fieldnames=fields, lineterminator="\n")
    writer.writeheader()
    for r in rows:
        writer.writerow(asdict(r))
    return buf.getvalue()
