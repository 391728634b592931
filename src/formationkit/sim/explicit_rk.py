"""A step of an explicit Runge-Kutta solver of diffrax with its stages written out.

diffrax's Runge-Kutta step runs its stages in a loop (an ``eqxi.while_loop``, so that
autodiff sees one stage, and one implementation serves every kind of tableau). Inside the
adaptive method's own loop over steps (:mod:`formationkit.sim.adaptive`) that inner loop is
a second level of control flow around every rate evaluation: on XLA's CPU runtime each
stage then costs its loop's bookkeeping besides its kernels, and no kernel is fused across
stages. :func:`explicit_step` takes the same step with the stages traced one after the
other from the solver's Butcher tableau (``y_i = y_0 + sum_j a_ij k_j``,
``k_i = h f(t_0 + c_i h, y_i)``), and returns what diffrax's ``step`` returns: the same
values up to the order of the sums (measured on ``ch5-five-vehicles``, whose sliding bound
(5.15) amplifies rounding: 3e-4 m in position over 200 s, within the 1e-3 m the adaptive
method is held to against its rtol-1e-10 reference). Measured before formationkit raised
XLA's small-loop threshold (:data:`formationkit.SMALL_LOOP_BYTES`), with the programs loaded
from the compilation cache: 2.41 -> 1.59 s a five-vehicle run; freshly compiled, diffrax's
loop ran 1.20 s against 1.63 s (benchmarks/results-ch5.md).

:func:`writes_out` says which solvers it takes: diffrax's explicit Runge-Kutta solvers of one
Butcher tableau (``Tsit5``, ``Dopri5``, ``Dopri8``, ``Bosh3``, ``Heun``, ...). Implicit ones
(``Kvaerno5``) keep diffrax's step.
"""

from __future__ import annotations

import diffrax
import jax
import jax.numpy as jnp


def writes_out(solver) -> bool:
    """Whether :func:`explicit_step` takes ``solver``'s steps: an explicit Runge-Kutta solver
    of diffrax with a single Butcher tableau."""
    return isinstance(solver, diffrax.AbstractERK) and isinstance(
        solver.tableau, diffrax.ButcherTableau
    )


def explicit_step(solver, term, t0, t1, y0, solver_state, made_jump):
    """``solver.step(term, t0, t1, y0, None, solver_state, made_jump)`` with its stages
    written out: ``(y1, y_error, dense_info, solver_state, result)``.

    ``solver`` is one :func:`writes_out` takes; ``y0`` one array. First same as last (FSAL)
    tableaus reuse the previous step's last rate (``solver_state``, as diffrax's ``init``
    makes it) unless this is the first step or the state ``made_jump``. The dense output's
    ``k`` holds the stages' ``h f`` in the tableau's order, as diffrax's interpolations read
    them; the error is ``sum_i b_error_i k_i``.
    """
    tableau = solver.tableau
    h = t1 - t0

    def rate(t, y):
        return term.vf(t, y, None)

    if tableau.fsal:
        first_step, f_last = solver_state
        f0 = jax.lax.cond(first_step | made_jump, lambda: rate(t0, y0), lambda: f_last)
    else:
        f0 = rate(t0, y0)
    ks, y_i, f_i = [f0 * h], y0, f0
    for a_row, c in zip(tableau.a_lower, tableau.c, strict=True):
        y_i = y0
        for a, k in zip(a_row, ks, strict=True):
            if a != 0:
                y_i = y_i + a * k
        f_i = rate(t0 + c * h, y_i)
        ks.append(f_i * h)
    if tableau.ssal:
        y1 = y_i  # the solution is the last stage's point
    else:
        y1 = y0
        for b, k in zip(tableau.b_sol, ks, strict=True):
            if b != 0:
                y1 = y1 + b * k
    y_error = jnp.zeros_like(y0)
    for e, k in zip(tableau.b_error, ks, strict=True):
        if e != 0:
            y_error = y_error + e * k
    new_state = (jnp.array(False), f_i) if tableau.fsal else None
    dense_info = {"y0": y0, "y1": y1, "k": jnp.stack(ks)}
    return y1, y_error, dense_info, new_state, diffrax.RESULTS.successful
