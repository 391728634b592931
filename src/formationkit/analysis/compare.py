"""Every chapter-3 law on one formation and one leader motion, side by side.

``compare_laws`` builds each applicable law of :data:`formationkit.registry.LAWS`
on the same :class:`~formationkit.control.setup.FormationSpec`, the same
straight-line leader motion and the same perturbed start, runs it and measures:

* shape error: max and RMS of |d_ij - d_ij*| over the constraint edges after the transient;
* leader tracking error: max ||p_1 - p_1*(t)|| after the transient;
* control effort: the integral of sum_i ||u_i||^2 over the run (trapezoid on the records);
* peak speed: max over agents and time of ||v_i||;
* time to shape: the first record time after which max |d_ij - d_ij*| stays <= the tolerance.

Every registered formation law that declares comparison parameters
(:meth:`formationkit.control.Law.compare_params`) is run; a law that cannot apply
(the speed-profile laws (3.35)-(3.39) are two-agent laws, the hierarchical law is
planar) is listed with the reason its build gave, and a law without comparison
parameters (the adaptive laws of chapter 4, which need uncertain agents) with that
reason. The thesis gives no common gains; each law's ``compare_params`` are
formationkit's choice, stated there.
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
    from formationkit.control.problems import FormationProblem
    from formationkit.control.setup import InitialState, LeaderMotion
    from formationkit.registry import LAWS
    from formationkit.scenarios.build import compose
    from formationkit.sim import simulate

    velocity = np.asarray(velocity, dtype=float)
    if velocity.shape != (spec.dim,) or not np.all(np.isfinite(velocity)):
        raise FormationError(
            f"velocity: need {spec.dim} finite components, got {velocity.tolist()}"
        )
    for name, value in (("tolerance", tolerance), ("perturbation", perturbation + 1e-300)):
        if not (np.isfinite(value) and value > 0):
            raise FormationError(f"must be > 0, got {value}", field=name)
    roles = spec.roles()
    start = spec.shape[roles.leader - 1]
    reference = straight_line(start, velocity)
    motion = LeaderMotion(reference, np.asarray(reference(duration)))
    p0 = perturbed_start(spec, start, perturbation, seed)
    problem = FormationProblem(spec, motion, InitialState(p0))
    speed = float(np.linalg.norm(velocity))
    rows, datasets = [], {}
    for law in [LAWS.get(name) for name in laws] if laws else LAWS.classes():
        name, plant = law.name, law.default_plant
        if law.problem is not FormationProblem:
            if laws:  # asked for by name: say why it is not compared
                rows.append(CompareRow(name, plant, spec.n, note="not a formation law"))
            continue
        values = law.compare_params(spec.n, speed)
        if values is None:
            rows.append(
                CompareRow(
                    name, plant, spec.n, note=f"declares no comparison parameters ({plant} agents)"
                )
            )
            continue
        try:
            loop, state0 = compose(law, problem, values)
        except FormationError as err:
            rows.append(CompareRow(name, plant, spec.n, note=f"left out: {err}"))
            continue
        if progress:
            progress(name)
        tic = time.perf_counter()
        ds = simulate(loop, state0, duration, dt, save_dt=save_dt, seed=seed).to_dataset()
        wall = time.perf_counter() - tic
        metrics = measure(ds, roles.leader, reference, transient, tolerance)
        rows.append(CompareRow(name, plant, spec.n, wall_time=wall, **metrics))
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
