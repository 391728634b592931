"""The exponential method (ETDRK4 on the stiff linear part of (5.33)-(5.34)) against closed
forms and the event-located reference."""

from __future__ import annotations

from decimal import Decimal, localcontext
from math import factorial

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from formationkit.errors import FormationError
from formationkit.sim import RK4, Exponential, simulate
from formationkit.sim.etd_weights import phi_functions, weights_of_step
from formationkit.sim.exponential import (
    _split_rejected,
    etd_step,
    etd_step_embedded,
    sub_steps,
)
from formationkit.sim.scan import fixed_step
from tests.test_station_keeping import built


def _phi_exact(z: float, k: int) -> float:
    """phi_k(z) by phi_{k+1} = (phi_k - 1/k!) / z at 80 digits (the series at z = 0)."""
    if z == 0:
        return 1.0 / factorial(k)
    with localcontext() as ctx:
        ctx.prec = 80
        q = Decimal(z)
        value = q.exp()
        for j in range(k):
            value = (value - Decimal(1) / factorial(j)) / q
        return float(value)


@pytest.mark.parametrize("z", [0.0, -1e-8, -0.3, -0.999, -1.0, -2.5, -40.0, -1e3, 0.7])
def test_phi_functions_against_the_series(z):
    values = phi_functions(jnp.asarray(z))
    for k, value in enumerate(values):
        assert float(value) == pytest.approx(_phi_exact(z, k), rel=1e-12, abs=1e-300), (k, z)


def test_phi_functions_to_rounding_on_a_grid():
    """Within 2 ulp-sized relative errors (1e-15) of the 80-digit values on both sides of the
    switch at |z| = 1, from the series' range down to where exp underflows the differences."""
    grid = np.concatenate([-np.logspace(-10, 0, 41), np.linspace(-6.0, 0.99, 300)])
    values = phi_functions(jnp.asarray(grid))
    for k, value in enumerate(values):
        exact = np.array([_phi_exact(float(z), k) for z in grid])
        worst = float(np.max(np.abs(np.asarray(value) - exact) / np.abs(exact)))
        assert worst < 1e-15, (k, worst)


def test_the_weights_of_a_step_are_cox_and_matthews():
    """``weights_of_step`` (one call of the phi-functions on -h lam / 2, -h lam, -h kappa / 2 and
    -h kappa side by side, one matrix product) gives each weight of the ETDRK4 step, written
    out here from the phi-functions of each part, in its own shape, to rounding."""
    lam = jnp.asarray([[0.3, 2.0], [40.0, 1e-3], [5.0, 0.7]])
    kappa, h = jnp.asarray(1.5), 0.25
    got = weights_of_step(h, lam, kappa)
    for on, half, whole in (("on_A", -0.5 * h * lam, -h * lam), ("on_kappa", -0.5 * h * kappa,
                                                                  -h * kappa)):  # fmt: skip
        p0, p1, _, _ = phi_functions(half)
        q0, q1, q2, q3 = phi_functions(whole)
        wanted = {
            "E2": p0, "half": 0.5 * p1, "whole": p1, "minus_half": -0.5 * p1, "E": q0,
            "b1": q1 - 3 * q2 + 4 * q3, "b23": 2 * q2 - 4 * q3, "b4": -q2 + 4 * q3,
        }  # fmt: skip
        for name, value in wanted.items():
            a = getattr(got[name], on)
            assert a.shape == value.shape, name
            np.testing.assert_allclose(np.asarray(a), np.asarray(value), rtol=1e-15, atol=1e-16)
    scalars = {k: v.scalar for k, v in got.items()}
    assert scalars == {"E2": 1.0, "half": 0.5, "whole": 1.0, "minus_half": -0.5, "E": 1.0,
                       "b1": 1 / 6, "b23": 1 / 3, "b4": 1 / 6}  # fmt: skip


def test_the_step_relaxes_exactly_where_rk4_blows_up():
    """With the estimates held (P = 1e-12 I) and the dither off, the generator (5.33) and the
    command (5.34) are linear over a step: ETDRK4 gives p_hat(h) = x* + exp(-A h)(p_hat - x*) and
    q = p - p_hat decays as exp(-kappa h), whatever h lambda_max(A)."""
    b = built("fig5.4", "law.beta=1e-9", "law.h=1e-9")
    loop, (x, z) = b.loop, b.state0
    law = loop.law
    # a layout far from the guesses: lambda_max(A_hat) = 4 ||e||^2 = 1.6e3
    # and a covariance P = 1e-12 I so small that the estimates hold over the step
    theta = jnp.asarray([[[0.0, 20.0], [0.0, -20.0], [5.0, 1.0]]])
    z = {**z, **law.localiser._pack(theta, 1e-12 * jnp.eye(2)[None])}
    # at rest on the first sample: no regressor (phi = 0) and no model output (z = 0), so
    # the estimator does not move (eps = 0) and the dither is off (sigma_a ~ 0, h ~ 0)
    p = x["position"]
    d, _ = law._measured(loop.observe(0.0, x))
    z = {
        **z,
        "zeta": law.localiser.signals(p, d)[..., None],
        "varphi": p[..., None],
        "sigma_a": 1e-12 * z["sigma_a"],
    }
    A, bvec = law.localiser.system(theta, law.d_star)
    fixed = np.linalg.solve(np.asarray(A[0]), np.asarray(bvec[0]))
    p_hat0 = np.asarray(z["p_hat_A"][0]) + np.array([3.0, -2.0])
    z["p_hat_A"] = jnp.asarray(p_hat0[None])
    h = 0.25
    nx, nz = eqx.filter_jit(etd_step)(loop, 0.0, (x, z), {}, h)
    lam, U = np.linalg.eigh(np.asarray(A[0]))
    assert lam[-1] * h > 100  # RK4 is stable to 2.8
    expected = fixed + U @ np.diag(np.exp(-lam * h)) @ U.T @ (p_hat0 - fixed)
    np.testing.assert_allclose(np.asarray(nz["p_hat_A"][0]), expected, atol=1e-9)
    q0 = np.asarray(x["position"][0]) - p_hat0
    q_h = np.asarray(nx["position"][0]) - np.asarray(nz["p_hat_A"][0])
    kappa = float(law.kappa)
    # the dither and the estimator contribute only at 1e-9; the rest of q is exp(-kappa h) q0
    np.testing.assert_allclose(q_h, np.exp(-kappa * h) * q0, atol=1e-6)


def test_a_law_without_a_linear_part_and_a_bad_schedule_are_refused():
    b = built("fig3.6")
    with pytest.raises(FormationError, match="no stiff linear part") as err:
        Exponential().check(b.loop)
    assert err.value.field == "method"
    with pytest.raises(FormationError, match="whole number") as err:
        sub_steps(0.25, 0.003, 10.0, "fine")
    assert err.value.field == "fine_dt"
    with pytest.raises(FormationError, match="whole multiple") as err:
        sub_steps(0.25, 0.05, 10.1, "medium")
    assert err.value.field == "medium_until"
    with pytest.raises(FormationError, match="fine_until") as err:
        Exponential(fine_steps=125, fine_until=2.0, medium_steps=5, medium_until=1.0)
    assert err.value.field == "medium_until"
    assert sub_steps(0.25, 0.002, 10.0, "fine") == (125, 10.0)
    assert sub_steps(0.25, None, 10.0, "medium") == (1, 0.0)


def test_the_scenario_option_builds_the_graded_schedule():
    b = built(
        "fig5.4",
        "simulation.method=exponential",
        "simulation.dt=0.25",
        "simulation.fine_dt=0.002",
        "simulation.fine_until=2",
        "simulation.medium_dt=0.05",
        "simulation.medium_until=20",
        "simulation.save_dt=0.5",
    )
    solver = b.run_kwargs["solver"]
    assert solver == Exponential(fine_steps=125, fine_until=2.0, medium_steps=5, medium_until=20.0)
    assert solver.schedule == ((2.0, 125, True), (20.0, 5, False))
    assert Exponential().schedule == ()


# ------------------------------------------------------------------- error control
RUN_8866 = (
    "world.stations=[[3.0352305053436055, 0.12385265686935831], "
    "[-6.905068152871914, 2.1212370968119174], [4.761678850958763, 9.609497767680619]]",
    "law.target_points=[[14.7235786377864, 12.760302098957979]]",
    "initial.positions=[[-24.37302093273398, 15.351624772905097]]",
)
"""Run 8866 of examples/sweeps/ch5-monte-carlo.toml: ETDRK4 steps of 0.1 s blow it up at
t = 20.4 s, in the loop vehicle -> filtered models -> estimator -> generator (5.33), which
oscillates at ~100 rad/s there (benchmarks/results-ch5.md)."""
GRADED = dict(fine_steps=50, fine_until=5.0, medium_steps=10, medium_until=20.0)


def _rk4_reference(loop, state, t, h, steps):
    """Classical RK4 of the loop's rate in ``steps`` sub-steps of ``h / steps``, no resets:
    an integrator independent of the exponential method."""
    rate = lambda t_stage, s: loop.rate_with(t_stage, s, {})  # noqa: E731

    def sub(i, s):
        return RK4().step(rate, t + i * (h / steps), s, h / steps)

    return jax.lax.fori_loop(0, steps, sub, state)


def _flat(tree):
    return np.concatenate([np.ravel(np.asarray(x)) for x in jax.tree_util.tree_leaves(tree)])


def test_the_embedded_solution_is_third_order_and_estimates_the_step_error():
    """Against RK4 in 400 sub-steps: ``third`` has a local error of order h^4 (falls ~16x a
    halving) and ``new - third`` measures the ETDRK4 step's own error to a factor 2."""
    b = built("fig5.4", "simulation.save_dt=0.5")
    loop, state = b.loop, b.state0
    key = jax.random.PRNGKey(0)
    advance = eqx.filter_jit(lambda t, s: fixed_step(loop, RK4(), t, s, key, 0.001))
    for k in range(2000):  # 2 s into Case 1: the dither on, the estimator moving
        state = advance(jnp.asarray(k * 0.001), state)
    embedded = eqx.filter_jit(lambda s, h: etd_step_embedded(loop, 2.0, s, {}, h))
    reference = eqx.filter_jit(lambda s, h: _rk4_reference(loop, s, 2.0, h, 400))
    third_errors = []
    for h in (0.01, 0.005):
        new, third = embedded(state, jnp.asarray(h))
        exact = _flat(reference(state, jnp.asarray(h)))
        estimate = np.abs(_flat(new) - _flat(third)).max()
        new_error = np.abs(_flat(new) - exact).max()
        third_errors.append(np.abs(_flat(third) - exact).max())
        assert 0.5 < estimate / new_error < 2.0, (h, estimate, new_error)
    assert 12 < third_errors[0] / third_errors[1] < 20, third_errors


def _toy_finish(dt=0.1, halvings=6):
    """``_split_rejected`` on a toy: ``x' = -lam x`` stepped exactly, ``lam`` the run's
    "loop"; a sub-step at level ``k`` is rejected while ``k < need`` (the run's own), and
    every accepted one counts itself."""

    def sub_step(lam, t, noise, carry):
        k, i, s = carry
        h = dt / (1 << k)
        reject = (k < s["need"]) & (k < halvings)
        done = {**s, "x": s["x"] * jnp.exp(-lam * h), "count": s["count"] + 1}
        return (
            jnp.where(reject, k + 1, k),
            jnp.where(reject, 2 * i, i + 1),
            jax.tree_util.tree_map(lambda a, b: jnp.where(reject, a, b), s, done),
        )

    return _split_rejected(sub_step, halvings)


def test_a_batch_splits_only_its_rejected_runs_each_as_alone(monkeypatch):
    """The vmapped queue (3 slots for 9 rejected runs of 12) gives every run what it gives
    alone: ``x(dt) = exp(-lam dt) x(0)`` in exactly ``2^need`` sub-steps where the whole step
    was rejected, and the whole step untouched elsewhere."""
    monkeypatch.setattr("formationkit.sim.exponential.REFINE_LANES", 3)
    need = jnp.asarray([0, 1, 3, 0, 2, 5, 1, 0, 4, 2, 3, 1])
    error = jnp.where(need > 0, 2.0, 0.5)  # rejected where a finer step is needed
    lam = jnp.linspace(0.5, 30.0, need.size)
    state = {"x": jnp.ones(need.size), "count": jnp.zeros(need.size), "need": need}
    whole = {**state, "x": jnp.full(need.size, -1.0)}  # the "whole step": kept where accepted
    finish = _toy_finish()
    out = jax.jit(jax.vmap(finish))(lam, jnp.zeros(need.size), state, {}, error, whole)
    split = need > 0
    np.testing.assert_allclose(out["x"][split], np.exp(-0.1 * lam[split]), rtol=1e-12)
    np.testing.assert_array_equal(out["count"][split], 2.0 ** need[split])
    np.testing.assert_array_equal(out["x"][~split], -1.0)
    alone = [jax.jit(finish)(lam[r], 0.0, jax.tree_util.tree_map(lambda a, r=r: a[r], state), {},
                             error[r], jax.tree_util.tree_map(lambda a, r=r: a[r], whole))
             for r in range(need.size)]  # fmt: skip
    np.testing.assert_allclose(out["x"], [float(a["x"]) for a in alone], rtol=1e-15)


@pytest.mark.slow
def test_the_error_control_follows_rk4_where_etdrk4_steps_blow_up():
    """Run 8866: the graded schedule alone blows up at t = 20.4 s (measured in
    benchmarks/results-ch5.md; not rerun here, its replay to name the step takes 20 s);
    under error control (rtol = atol = 1e-5) every ETDRK4 step that fails its estimate is
    split, and the run follows RK4 at dt = 0.002 (an independent integrator) to 1e-3 m
    through 25 s. (A batch gives each run what it gives alone: the queue's test above, and
    the Monte Carlo's statistics in benchmarks/results-ch5.md.)"""
    b = built("fig5.4", *RUN_8866)
    solver = Exponential(**GRADED, rtol=1e-5, atol=1e-5)
    run = simulate(b.loop, b.state0, 25.0, 0.1, save_dt=0.5, solver=solver)
    rk4 = simulate(b.loop, b.state0, 25.0, 0.002, save_dt=0.5, solver=RK4())
    for name in ("position", "p_hat_A", "e_hat", "p_hat_N"):
        gap = np.abs(np.asarray(run[name]) - np.asarray(rk4[name])).max()
        assert gap < 1e-3, (name, gap)


def test_tolerances_in_the_scenario_turn_the_error_control_on():
    sets = ["simulation.method=exponential", "simulation.dt=0.1", "simulation.fine_dt=0.002",
            "simulation.fine_until=5", "simulation.medium_dt=0.01",
            "simulation.medium_until=20"]  # fmt: skip
    plain = built("fig5.4", *sets).run_kwargs["solver"]
    assert plain == Exponential(**GRADED)
    controlled = built("fig5.4", *sets, "simulation.rtol=1e-5", "simulation.atol=1e-5")
    assert controlled.run_kwargs["solver"] == Exponential(**GRADED, rtol=1e-5, atol=1e-5)
    with pytest.raises(FormationError, match="0..20") as err:
        Exponential(halvings=-1)
    assert err.value.field == "halvings"
    with pytest.raises(FormationError, match=">= 0") as err:
        Exponential(rtol=-1e-5)
    assert err.value.field == "rtol"
