"""formationkit.sim.explicit_rk: the stages written out take diffrax's own step.

diffrax's ``step`` of the same solver is the reference: the new state, the error estimate,
the solver state carried to the next step and the dense output, on a first step, on the step
after it (first same as last: the carried rate) and after a jump, for every explicit tableau
diffrax has of each kind (FSAL or not, solution the last stage or a weighted sum).
"""

from __future__ import annotations

import diffrax
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from formationkit.sim.explicit_rk import explicit_step, writes_out

SOLVERS = [diffrax.Tsit5(), diffrax.Dopri5(), diffrax.Dopri8(), diffrax.Bosh3(), diffrax.Heun(),
           diffrax.Ralston(), diffrax.Midpoint()]  # fmt: skip


def _term():
    """A nonlinear, time-varying field on R^5 (a damped coupled oscillator with a forcing)."""
    coupling = jnp.asarray(np.random.default_rng(3).normal(size=(5, 5)))

    def field(t, y, args):
        return jnp.tanh(coupling @ y) - 0.3 * y**3 + jnp.sin(2.0 * t) * y[::-1]

    return diffrax.ODETerm(field)


def _close(a, b):
    np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-13, atol=1e-14)


def _same_step(mine, theirs):
    """The new state, error, dense output and carried solver state of two steps agree."""
    ours, reference = (jax.tree_util.tree_leaves(step[:4]) for step in (mine, theirs))
    for a, b in zip(ours, reference, strict=True):
        _close(a, b)


@pytest.mark.parametrize("solver", SOLVERS, ids=lambda s: type(s).__name__)
def test_the_written_out_step_is_diffraxs(solver):
    term, y0 = _term(), jnp.linspace(-1.0, 1.5, 5)
    t0, t1, t2 = 0.3, 0.37, 0.45
    state = solver.init(term, t0, t1, y0, None)
    mine = explicit_step(solver, term, t0, t1, y0, state, jnp.array(False))
    theirs = solver.step(term, t0, t1, y0, None, state, jnp.array(False))
    _same_step(mine, theirs)
    assert mine[4] == theirs[4] == diffrax.RESULTS.successful
    # the next step from the carried state (FSAL: the last rate), then one after a jump
    y1, carried = theirs[0], theirs[3]
    for jumped in (False, True):
        y_start = y1 + (0.25 if jumped else 0.0)
        mine = explicit_step(solver, term, t1, t2, y_start, carried, jnp.array(jumped))
        theirs = solver.step(term, t1, t2, y_start, None, carried, jnp.array(jumped))
        _same_step(mine, theirs)
    dense_mine = solver.interpolation_cls(t0=t1, t1=t2, **mine[2])
    dense_theirs = solver.interpolation_cls(t0=t1, t1=t2, **theirs[2])
    for s in np.linspace(t1, t2, 7):
        _close(dense_mine.evaluate(s), dense_theirs.evaluate(s))


def test_a_jump_makes_the_fsal_step_evaluate_its_first_rate():
    """After a jump the carried rate is stale: the step must use f(t1, jumped state)."""
    solver, term = diffrax.Tsit5(), _term()
    y0 = jnp.linspace(-1.0, 1.5, 5)
    stale = (jnp.array(False), jnp.full(5, 1e3))  # a carried rate far from the field's
    with_jump = explicit_step(solver, term, 0.0, 0.05, y0, stale, jnp.array(True))
    fresh = explicit_step(solver, term, 0.0, 0.05, y0, solver.init(term, 0, 0.05, y0, None),
                          jnp.array(False))  # fmt: skip
    _close(with_jump[0], fresh[0])
    without = explicit_step(solver, term, 0.0, 0.05, y0, stale, jnp.array(False))
    assert np.max(np.abs(np.asarray(without[0] - fresh[0]))) > 1.0


def test_which_solvers_are_written_out():
    assert all(writes_out(s) for s in SOLVERS)
    assert not writes_out(diffrax.Kvaerno5())
    assert not writes_out(diffrax.Euler())  # not a Runge-Kutta tableau of diffrax's
    assert not writes_out(diffrax.KenCarp4())  # two tableaus (IMEX)
