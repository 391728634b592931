"""Projection (4.10) under hostile conditions: beta_hat stays in S and nonsingular at every step.

Remark 4.3.2 of the thesis rests on the projection keeping beta_hat in the set S,
whose matrices are strictly diagonally dominant and so nonsingular. The thesis
shows one case; here hypothesis draws the whole adaptive virtual-leader loop of
section 4.4.1 (three agents, r = 2, m = 3) with

* projection bounds M1, M2 anywhere with (m - 1) M2 < M1, and diagonal signs of
  either kind;
* beta_hat(0) on the boundary of S (the diagonal at M1, off-diagonal entries at
  +-M2) or anywhere inside, and alpha_hat(0) up to +-20;
* a true beta satisfying Assumption 4.2.1 but possibly outside S, so that the
  least squares pushes beta_hat against the boundary;
* controller poles up to 20 /s, observer poles up to 10 times faster, P0 up to
  1000 and mu up to P0, both reset rules (the virtual-leader law made from its Params).

Every step is recorded (save_dt = dt = 0.001 s, RK4 stays inside its stability
region for these rates) and every recorded beta_hat must lie in S with
|det beta_hat| at or above the Ostrowski bound prod_j (M_j1 - (m - 1) M_j2).
The adaptive CFSFC loop (4.23) gets the same treatment with large shape gains (fig4.5 with the
drawn values, built as a scenario is).
"""

from __future__ import annotations

import numpy as np
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

import formationkit  # noqa: F401  (float64)
from formationkit.errors import SimulationError
from formationkit.estimation import BetaRowSet
from formationkit.estimation.observer import controller_gain_from_poles
from formationkit.sim import simulate
from tests import test_adaptive as vl

DT = 0.001
SETTINGS = settings(
    max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow], derandomize=True
)


@st.composite
def beta_set_and_estimate(draw, m):
    """A set S of (4.10) and a beta_hat(0) in it, often on its boundary."""
    signs = np.array(draw(st.lists(st.sampled_from([-1.0, 1.0]), min_size=m, max_size=m)))
    M1 = np.array(draw(st.lists(st.floats(0.3, 2.0), min_size=m, max_size=m)))
    share = np.array(draw(st.lists(st.floats(0.0, 0.95), min_size=m, max_size=m)))
    M2 = share * M1 / (m - 1)
    beta_hat = np.zeros((m, m))
    for j in range(m):
        on_edge = draw(st.booleans())
        extra = 0.0 if on_edge else draw(st.floats(0.0, 2.0))
        beta_hat[j, j] = signs[j] * (M1[j] + extra)
        for k in range(m):
            if k != j:
                edge = draw(st.sampled_from([-1.0, 1.0, None]))
                beta_hat[j, k] = M2[j] * (edge if edge is not None else draw(st.floats(-1, 1)))
    return BetaRowSet(signs, M1, M2), beta_hat


@st.composite
def true_beta(draw, signs):
    """A beta with the given diagonal signs, strictly dominant by rows (Assumption 4.2.1)."""
    m = signs.size
    beta = np.zeros((m, m))
    for j in range(m):
        beta[j, j] = signs[j] * draw(st.floats(0.2, 5.0))
        off = np.array(draw(st.lists(st.floats(-1, 1), min_size=m - 1, max_size=m - 1)))
        scale = draw(st.floats(0.0, 0.9)) * abs(beta[j, j]) / max(np.abs(off).sum(), 1e-9)
        beta[j, [k for k in range(m) if k != j]] = off * scale
    return beta


def assert_in_set_at_every_step(ds, projection):
    beta_hat = ds["theta_hat"].values[..., 1:]
    assert np.all(np.isfinite(beta_hat))
    assert np.all(np.asarray(projection.contains(beta_hat)))
    det = np.abs(np.linalg.det(beta_hat))
    assert det.min() >= float(projection.det_bound()) * (1 - 1e-12)
    np.testing.assert_allclose(np.abs(ds["det_beta_hat"].values), det, rtol=1e-10)


@SETTINGS
@given(data=st.data())
def test_virtual_leader_loop_keeps_beta_hat_in_s_at_every_step(data):
    projection, beta_hat0 = data.draw(beta_set_and_estimate(3))
    beta = data.draw(true_beta(np.asarray(projection.signs)))
    alpha_hat0 = np.array(data.draw(st.lists(st.floats(-20, 20), min_size=3, max_size=3)))
    poles = -np.array(data.draw(st.lists(st.floats(1.0, 20.0), min_size=2, max_size=2)))
    speedup = data.draw(st.floats(1.5, 10.0))
    P0 = data.draw(st.floats(0.1, 1000.0))
    mu = data.draw(st.floats(0.01, 1.0)) * P0
    loop, state = vl.build(  # the law made from its Params, as a scenario gives them
        ["0.1", "0.2", "0.2"],
        beta=beta,
        c=controller_gain_from_poles(poles).tolist(),
        observer_speedup=speedup,
        alpha_hat0=alpha_hat0.tolist(),
        beta_hat0=beta_hat0.tolist(),
        M1=np.asarray(projection.M1).tolist(),
        M2=np.asarray(projection.M2).tolist(),
        mu=mu,
        P0=P0,
        resetting=data.draw(st.sampled_from(["mu", "P0"])),
    )
    ds = simulate(loop, state, 2.0, DT, save_dt=DT).to_dataset()
    assert_in_set_at_every_step(ds, projection)


@SETTINGS
@given(data=st.data())
def test_adaptive_cfsfc_loop_keeps_beta_hat_in_s_at_every_step(data):
    """fig4.5 with the drawn [law] and plant.beta values, built as a scenario is."""
    import json

    from formationkit.scenarios import load_scenario, resolve
    from formationkit.scenarios.build import build

    projection, beta_hat0 = data.draw(beta_set_and_estimate(2))
    beta = data.draw(true_beta(np.asarray(projection.signs)))
    alpha_hat0 = np.array(data.draw(st.lists(st.floats(-20, 20), min_size=2, max_size=2)))
    P0 = data.draw(st.floats(0.1, 1000.0))
    values = {
        "law.mu": data.draw(st.floats(0.01, 1.0)) * P0,
        "law.P0": P0,
        "law.resetting": data.draw(st.sampled_from(["mu", "P0"])),
        "law.shape_gain": data.draw(st.floats(1.0, 20.0)),
        "law.flocking_gain": data.draw(st.floats(0.5, 10.0)),
        "law.alpha_hat0": alpha_hat0.tolist(),
        "law.beta_hat0": beta_hat0.tolist(),
        "law.M1": np.asarray(projection.M1).tolist(),
        "law.M2": np.asarray(projection.M2).tolist(),
        "plant.beta": [np.eye(2).tolist(), beta.tolist(), beta.tolist()],  # the leader's: I
    }
    source, text = resolve("fig4.5")
    overrides = [f"{key}={json.dumps(value)}" for key, value in values.items()]
    built = build(load_scenario(text, source, overrides), source)
    try:
        ds = simulate(built.loop, built.state0, 2.0, DT, save_dt=DT).to_dataset()
    except SimulationError:
        # Some drawn loops are unstable (true beta = diag(-3, -1) with beta_hat(0) =
        # [[-2, -1.5], [0, -0.5]], P0 = mu = 0.25, gains 5 and 1 blow up at t = 1.731 s): the
        # property is of the projection on runs that exist, not of the loop's stability.
        assume(False)
    assert_in_set_at_every_step(ds, projection)
