"""The adaptive method's loop over steps (formationkit.sim.adaptive): diffrax's solver and
controller stepping once through a run, the law's jumps located (ITP) and applied between
steps, the save times read off the dense output.

* Without events the run is diffrax's own solve: the same steps, the same saves.
* The event's time is located to the bracket ``ROOT_TOL (1 + |t|)``, at its end where the
  margin has reached zero, whether the margin is smooth, infinite before its zero or zero
  at the step's start (the bound (5.15) sliding), in no more evaluations than bisection's
  plus one.
* The saves only read the dense output: a run over thousands of jumps records the same
  states at the save times whatever the save interval.
"""

from __future__ import annotations

import diffrax
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jax.flatten_util import ravel_pytree

import formationkit  # noqa: F401  (float64)
from formationkit.sim import Adaptive, simulate
from formationkit.sim.adaptive import ROOT_TOL, _locate
from tests.test_sim import P0, linear_loop, start


@pytest.mark.parametrize("solver", [diffrax.Tsit5(), diffrax.Kvaerno5()], ids=["tsit5", "kvaerno5"])
def test_without_events_the_run_is_diffrax_s_solve(solver):
    loop = linear_loop()
    s0 = start(loop, P0)
    tr = simulate(
        loop, s0, 2.0, 0.01, save_dt=0.1, solver=Adaptive(rtol=1e-10, atol=1e-12, solver=solver)
    )
    flat0, unravel = ravel_pytree(s0)
    sol = diffrax.diffeqsolve(
        diffrax.ODETerm(lambda t, y, args: ravel_pytree(loop.rate(t, unravel(y), None))[0]),
        solver,
        0.0,
        2.0,
        0.01,
        flat0,
        saveat=diffrax.SaveAt(ts=jnp.linspace(0.0, 2.0, 21)),
        stepsize_controller=diffrax.PIDController(
            rtol=1e-10, atol=1e-12, dtmin=2e-12, force_dtmin=False
        ),
        max_steps=100_000,
    )
    position = np.asarray(jax.vmap(unravel)(sol.ys)[0]["position"])
    np.testing.assert_allclose(tr["position"], position, rtol=0, atol=1e-12)
    assert tr.attrs["located_jumps"] == 0


def _located(fn, a, b):
    t, steps = jax.jit(lambda: _locate(fn, a, b, fn(a), fn(b)))()
    return float(t), int(steps)


def _bisections(a, b):
    """Bisection's steps to narrow ``[a, b]`` below ``ROOT_TOL (1 + |b|)``."""
    return int(np.ceil(np.log2((b - a) / (ROOT_TOL * (1 + abs(b))))))


@pytest.mark.parametrize(
    ("name", "fn", "root", "most"),
    [
        ("smooth", lambda t: 0.3 - t**2, np.sqrt(0.3), 8),
        ("infinite before its zero", lambda t: jnp.where(t < 0.7, jnp.inf, -1.0), 0.7, None),
        ("zero at the start", lambda t: 1e-17 - (t - 0.25), 0.25 + 1e-17, 6),
        ("kinked", lambda t: jnp.minimum(1e-9, 0.6 - t), 0.6, None),
    ],
)
def test_the_event_is_located_to_the_bracket_at_its_far_end(name, fn, root, most):
    a, b = 0.25, 1.0
    t, steps = _located(fn, a, b)
    tol = ROOT_TOL * (1 + t)
    assert float(fn(t)) <= 0, name  # the end at which the margin has reached zero
    assert root - 2 * tol <= t <= root + tol, (name, t - root)
    assert steps <= _bisections(a, b) + 1, (name, steps)  # ITP's bound: bisection's plus n_0
    if most is not None:
        assert steps <= most, (name, steps)


@pytest.mark.slow
def test_thousands_of_jumps_record_the_same_states_whatever_the_save_interval():
    """ch5-3d over its first 6 s: the bound (5.15) slides from about 5.4 s. Saving every
    0.02 s or every 0.1 s takes the same steps (saves read the dense output, they cut no
    step), so the records at the common times are the same (to the rounding of the save
    times themselves)."""
    from tests.test_station_keeping import built

    b = built("ch5-3d", "simulation.duration=6")
    kwargs = {**b.run_kwargs}
    kwargs.pop("seed")
    coarse = simulate(b.loop, b.state0, **kwargs)
    fine = simulate(b.loop, b.state0, **{**kwargs, "save_dt": 0.02})
    assert coarse.attrs["located_jumps"] == fine.attrs["located_jumps"] > 5000
    np.testing.assert_allclose(fine.time[::5], coarse.time, rtol=0, atol=1e-12)
    for name in ("position", "p_hat_A", "P_lambda_max", "bound_held"):
        assert np.all(np.isfinite(fine[name]))
        np.testing.assert_allclose(fine[name][::5], coarse[name], rtol=0, atol=1e-12)
