"""Chapter 4's adaptive law on Crazyflies with an unknown mass (``make reproduce``, the quad
extra), beyond the thesis, whose chapter 4 runs on the chains (4.22).

:func:`adaptive_mass` flies ``ch4-crazyflies`` (the adaptive virtual-leader law (4.6), (4.15)
with the least squares (4.9)-(4.11), through the feedforward setpoint of
:mod:`formationkit.dynamics.crazyflie_setpoints`) at crazyflow's identified mass and with
payloads (:data:`MASS_FACTORS`), against the same law with its estimates held (P(0) ~ 0, no
resetting): at the firmware's model (alpha_hat = 0, beta_hat = I), and at the estimates the
adaptive law reached on the unloaded drone (a model right for one mass, flown at another).
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from formationkit.analysis.claims_base import Claim

SCENARIO = "ch4-crazyflies"
MASS_FACTORS = (1.0, 1.2, 1.4)
"""True mass over crazyflow's identified one (0.0434 kg for cf21B_500): no payload, 20 %, 40 %."""
HELD = ("law.P0=1e-12", 'law.resetting="none"')
"""Overrides that hold the estimates at their start: P(0) = 1e-12 I and no resetting make the
least squares' gain P phi / m^2 (4.9) negligible (the estimates move by < 1e-9)."""
THESIS_C = "law.c=[25, 15]"
"""Section 4.5's c_0 = 25, c_1 = 15 (the scenario flies (9, 6))."""
CRASHED = 0.2
"""m: a Crazyflie lower than this has fallen."""
LATE = 20.0
"""s: errors and estimates are judged after this (the scenario's transient)."""
SETTLED = 10.0
"""s: an estimate has converged if it moves by little over the run's last SETTLED seconds."""


def _batch(sets=(), masses=MASS_FACTORS, starts=None) -> dict:
    """``ch4-crazyflies`` with ``sets`` for each true mass factor of ``masses``, in one
    vmapped batch; ``starts``: per run, the (alpha_hat, beta_hat) the estimates start at
    (default the scenario's). The records, and the wall seconds."""
    import equinox as eqx
    import jax
    import jax.numpy as jnp

    from formationkit.scenarios import load_scenario, resolve
    from formationkit.scenarios.build import build
    from formationkit.sim import simulate_batch

    source, text = resolve(SCENARIO)
    b = build(load_scenario(text, source, list(sets)), source)
    identified = float(b.loop.plant.plant.physics["mass"])
    states = []
    for k, factor in enumerate(masses):
        sc = load_scenario(text, source, [*sets, f"plant.mass={factor * identified}"])
        built = build(sc, source)  # its start hovers at this mass's rotor speed
        plant0, law0 = built.state0
        if starts is not None:
            alpha, beta = (jnp.asarray(a, dtype=float) for a in starts[k])
            theta = jnp.concatenate([alpha[:, :, None], beta], axis=-1)
            law0 = {**law0, "theta_hat": theta}
        states.append((plant0, law0))
    stacked = jax.tree_util.tree_map(lambda *a: jnp.stack(a), *states)
    mass = jnp.asarray([f * identified for f in masses])
    loop = eqx.tree_at(lambda c: c.plant.plant.physics["mass"], b.loop, mass)
    none = jax.tree_util.tree_map(lambda _: None, b.loop)
    axes = eqx.tree_at(
        lambda c: c.plant.plant.physics["mass"], none, 0, is_leaf=lambda x: x is None
    )
    kwargs = {k: v for k, v in b.run_kwargs.items() if k != "seed"}
    start = time.perf_counter()
    out = simulate_batch(loop, stacked, loop_axes=axes, **kwargs)
    out["seconds"] = time.perf_counter() - start
    out["mass"] = np.asarray(mass)
    return out


def _summary(out: dict) -> dict:
    """Per run: late rms and max tracking error, lowest height, the estimates at the end
    and their largest change over the last :data:`SETTLED` seconds."""
    t = out["time"]
    late = t >= LATE
    e = np.abs(out["tracking_error"])[:, late]
    theta = out["theta_hat"]  # (runs, time, agent, axis, 1 + m)
    last = t >= t[-1] - SETTLED
    drift = np.abs(theta[:, last] - theta[:, -1:]).max(axis=(1, 2, 3, 4))
    size = np.abs(theta[:, -1]).max(axis=(1, 2, 3))
    return {
        "rms": np.sqrt((e**2).mean(axis=(1, 2))),
        "max": e.max(axis=(1, 2)),
        "lowest": out["position"][..., 2].min(axis=(1, 2)),
        "alpha_hat": theta[:, -1, :, :, 0],
        "beta_hat": theta[:, -1, :, :, 1:],
        "drift": drift / size,
        "prediction_rms": np.sqrt((out["prediction_error"][:, late] ** 2).mean(axis=(1, 2, 3))),
    }


def adaptive_mass(out: Path) -> list[Claim]:
    """ch4-crazyflie-mass: the adaptive law and the held ones over :data:`MASS_FACTORS`, and
    the thesis's c. Writes ``mass.csv``, ``crazyflie-mass.md`` and ``crazyflie-mass.png``."""
    from formationkit.plotting.quadrotor_mass import plot_mass_study, write_mass_table

    folder = Path(out) / "ch4-crazyflie-mass"
    folder.mkdir(parents=True, exist_ok=True)
    adaptive = _batch()
    learned = _summary(adaptive)
    unloaded = (learned["alpha_hat"][0], learned["beta_hat"][0])
    firmware = (np.zeros_like(unloaded[0]), np.broadcast_to(np.eye(3), unloaded[1].shape))
    n = len(MASS_FACTORS)
    held = _batch(HELD, MASS_FACTORS * 2, [firmware] * n + [unloaded] * n)
    thesis = _batch((THESIS_C,), MASS_FACTORS[:1])
    runs = {
        "adaptive": (adaptive, learned),
        "held at the firmware's model": _split(held, slice(0, n)),
        "held at the unloaded drone's estimates": _split(held, slice(n, 2 * n)),
        "adaptive, the thesis's c = (25, 15)": (thesis, _summary(thesis)),
    }
    write_mass_table(folder, runs)
    plot_mass_study(runs, LATE).savefig(folder / "crazyflie-mass.png", dpi=110)
    return _claims(runs)


def _split(out: dict, part: slice) -> tuple[dict, dict]:
    """Runs ``part`` of a batch's records, and their summary."""
    runs = {k: (v[part] if k not in ("time", "seconds") else v) for k, v in out.items()}
    return runs, _summary(runs)


def _claims(runs: dict) -> list[Claim]:
    where = "ch4-crazyflie-mass (ch4-crazyflies at 3 masses)"
    _, adaptive = runs["adaptive"]
    _, firmware = runs["held at the firmware's model"]
    _, unloaded = runs["held at the unloaded drone's estimates"]
    _, thesis = runs["adaptive, the thesis's c = (25, 15)"]
    masses = ", ".join(f"{f:g}" for f in MASS_FACTORS)
    flies = adaptive["lowest"].min() > CRASHED
    return [
        Claim(
            scenario="ch4-crazyflie-mass",
            where=where,
            claim="the thesis's c = (25, 15) flies Crazyflies",
            thesis_value="(chains (4.22) only)",
            measured=f"lowest height {thesis['lowest'][0]:.3g} m, rms tracking error after "
            f"{LATE:g} s {thesis['rms'][0]:.3g} m",
            holds=bool(thesis["lowest"][0] > CRASHED),
        ),
        Claim(
            scenario="ch4-crazyflie-mass",
            where=where,
            claim="Corollary 4.4.1 on Crazyflies: every tracking error tends to zero "
            "(below 5 cm after 20 s)",
            thesis_value="e_i -> 0",
            measured=f"mass x ({masses}): max {', '.join(f'{v:.3g}' for v in adaptive['max'])}"
            f" m, rms {', '.join(f'{v:.3g}' for v in adaptive['rms'])} m",
            holds=bool(flies and adaptive["max"].max() < 0.05),
        ),
        Claim(
            scenario="ch4-crazyflie-mass",
            where=where,
            claim="adaptation takes out the firmware's thrust error: at every mass the adaptive "
            "law tracks better than the law held at the firmware's model",
            thesis_value="(beyond the thesis)",
            measured="rms adaptive / held: "
            + ", ".join(
                f"{a:.3g} / {h:.3g} m"
                for a, h in zip(adaptive["rms"], firmware["rms"], strict=True)
            ),
            holds=bool(flies and np.all(adaptive["rms"] < firmware["rms"])),
        ),
        Claim(
            scenario="ch4-crazyflie-mass",
            where=where,
            claim="with a payload, the estimates of the unloaded drone held lose the tracking "
            "the adaptive law keeps",
            thesis_value="(beyond the thesis)",
            measured="rms held / adaptive at mass x "
            + ", ".join(
                f"{f:g}: {h:.3g} / {a:.3g} m"
                for f, h, a in zip(MASS_FACTORS, unloaded["rms"], adaptive["rms"], strict=True)
            ),
            holds=bool(np.all(adaptive["rms"][1:] < unloaded["rms"][1:])),
        ),
        Claim(
            scenario="ch4-crazyflie-mass",
            where=where,
            claim="the estimates converge (Lemma 4.3.1: theta_hat' -> 0): they move by under 5 % "
            f"over the last {SETTLED:g} s",
            thesis_value="theta_hat' -> 0",
            measured="largest relative change "
            + ", ".join(f"{d:.2g}" for d in adaptive["drift"])
            + "; alpha_hat_z "
            + ", ".join(f"{a:.3g}" for a in adaptive["alpha_hat"][:, 0, 2])
            + " m/s^2",
            holds=bool(np.all(adaptive["drift"] < 0.05)),
        ),
    ]
