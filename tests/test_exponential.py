"""The exponential method (ETDRK4 on the stiff linear part of (5.33)-(5.34)) against closed
forms and the event-located reference."""

from __future__ import annotations

from decimal import Decimal, localcontext
from math import factorial

import equinox as eqx
import jax.numpy as jnp
import numpy as np
import pytest

from formationkit.errors import FormationError
from formationkit.sim import Exponential
from formationkit.sim.exponential import etd_step, phi_functions, sub_steps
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
