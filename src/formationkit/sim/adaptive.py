"""The adaptive method: diffrax on a noise-free loop, stopping on divergence.

A law whose jumps are due where a continuous margin reaches zero
(``Law.locates_resets``: covariance resetting at ``lambda_min(P) = rho_min``,
(5.16), and the switches of the bound (5.15) of station keeping) runs as a
hybrid system: each segment is solved until the margin's zero, located by
bisection on the solver's dense output (an event), then the law's ``jump`` is
applied and the solve restarts from the jumped state, up to ``MAX_JUMPS`` times.
Other laws with jumps after each step are refused.
"""

from __future__ import annotations

import diffrax
import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import optimistix as optx

from formationkit.errors import SimulationError
from formationkit.sim.scan import first_bad, leaf_names

MAX_JUMPS = 100_000
"""Most located jumps in one adaptive run (a Zeno-like loop of resets stops the run)."""

# An adaptive run stops as diverged once a state entry exceeds this: beyond it squares (norms,
# distances) overflow, and diffrax would otherwise grind towards the overflow in ever smaller steps.
_DIVERGED = float(np.sqrt(np.finfo(np.float64).max))


def _largest(state):
    """(leaf, agent row, value) of the largest ``|entry|`` of a finite state."""
    leaves = jax.tree_util.tree_leaves(state)
    rows = [
        jnp.abs(leaf.reshape(leaf.shape[0], -1) if leaf.ndim else leaf.reshape(1, 1))
        for leaf in leaves
    ]
    peaks = jnp.array([r.max() for r in rows])
    agents = jnp.array([jnp.argmax(r.max(axis=1)) for r in rows])
    leaf = jnp.argmax(peaks)
    return leaf, agents[leaf], peaks[leaf]


def run_adaptive(loop, state0, key, t0, t1, dt0, n_save, rtol, atol, solver):
    """Records at ``n_save + 1`` even times, and the number of jumps located (0 without).

    ``solver`` is a diffrax adaptive solver; the loop is one that
    :meth:`formationkit.sim.solvers.Adaptive.check` accepts.
    """
    ts = jnp.linspace(t0, t1, n_save + 1)
    # A step size collapsing below dtmin ends the solve (instead of grinding to max_steps).
    dtmin = 1e-12 * (t1 - t0)
    recs, ok, event, message, t_end, bad, biggest, jumps = _adaptive_core(
        loop, state0, key, ts, dt0, rtol, atol, dtmin, solver
    )
    jumps = int(jumps)
    if jumps < 0:
        raise SimulationError(
            f"adaptive solver stopped at t = {float(t_end):.6g}: the law's jump did not "
            f"clear its reset condition, or more than {MAX_JUMPS} jumps were due",
            time=float(t_end),
        )
    names = leaf_names(state0)
    leaf, agent, kind = (int(v) for v in bad)  # kind: 0 state, 1 rate non-finite, 2 largest
    if bool(ok) and kind == 2:
        return recs, jumps
    t_end = float(t_end)
    why = "non-finite state" if bool(ok) else diffrax.RESULTS[message]
    if bool(event):
        why = f"stopped once |state| > {_DIVERGED:.3g}"
    if kind == 2 and not float(biggest) > _DIVERGED / 2:
        raise SimulationError(
            f"adaptive solver stopped at t = {t_end:.6g} with a bounded state ({why}); "
            "the loop may be stiff or discontinuous: try "
            "Adaptive(solver=diffrax.Kvaerno5()) or RK4()",
            time=t_end,
        )
    what = ("it is not finite", "its rate is not finite", f"|value| = {float(biggest):.3g}")[kind]
    raise SimulationError(
        f"simulation blew up at t = {t_end:.6g}: {names[leaf]} of agent {agent + 1} "
        f"diverges ({what}; adaptive solver: {why})",
        time=t_end,
        variable=names[leaf],
    )


class _SignBisection(optx.Bisection):
    """Bisection that stops once the bracket is below tolerance, whatever the value there.

    ``optx.Bisection`` also waits for ``|f| < atol``, which a steep margin or the
    step of the divergence event (a margin, then -1) never reaches in float64.
    """

    def terminate(self, fn, y, args, options, state, tags):
        scale = self.atol + self.rtol * jnp.abs(y)
        return jnp.abs(state.lower - state.upper) < scale, optx.RESULTS.successful


def _diverged(t, y, args, **kwargs):
    """Event: some state entry is non-finite or larger than ``_DIVERGED``."""
    leaves = jax.tree_util.tree_leaves(y)
    return jnp.any(jnp.array([~jnp.all(jnp.abs(leaf) <= _DIVERGED) for leaf in leaves]))


def _margin(loop, key):
    """The law's reset margin on a state: the event function of a hybrid run.

    A law that locates no resets has a margin of +inf: its event never fires and
    the run is one segment.
    """

    def margin(t, y, args, **kwargs):
        if not loop.law.locates_resets:
            return jnp.asarray(jnp.inf)
        x, z = y
        return loop.law.reset_margin(t, loop.observe(t, x), z)

    return margin


def _failure(loop, key, t_end, y_end):
    """``(bad, biggest)`` of a solve that ended at ``(t_end, y_end)``: what went wrong, where.

    ``bad`` = (leaf, agent, kind) with kind 0 (a non-finite state), 1 (a
    non-finite rate) or 2 (finite: the largest entry, in ``biggest``).
    """
    leaf, agent = first_bad(y_end)
    rate_leaf, rate_agent = first_bad(loop.rate(t_end, y_end, key))
    big_leaf, big_agent, biggest = _largest(y_end)
    kind = jnp.where(leaf >= 0, 0, jnp.where(rate_leaf >= 0, 1, 2))
    bad = jnp.stack(
        [
            jnp.select([kind == 0, kind == 1], [leaf, rate_leaf], big_leaf),
            jnp.select([kind == 0, kind == 1], [agent, rate_agent], big_agent),
            kind,
        ]
    )
    return bad, biggest


@eqx.filter_jit
def _adaptive_core(loop, state0, key, ts, dt0, rtol, atol, dtmin, solver):
    """Segments between located jumps under ``lax.while_loop``; saves merged by time.

    Each segment solves from the current ``(t, y)`` to ``ts[-1]``, stopping at the
    first zero of the law's reset margin (root finding) or at divergence; its
    saves at ``ts`` in ``(t, t_event]`` are kept. The jump is applied at the
    event and the next segment starts from the jumped state.
    """
    term = diffrax.ODETerm(lambda t, y, args: loop.rate(t, y, key))
    margin = _margin(loop, key)

    def condition(t, y, args, **kwargs):
        """One event, located by bisection: the law's margin, -1 once the state diverged.

        Bisection needs only the sign, so it locates a margin that switches
        thousands of times (the bound (5.15) sliding) where Newton's method fails.
        """
        return jnp.where(_diverged(t, y, args), -1.0, margin(t, y, args))

    event = diffrax.Event(
        condition, root_finder=_SignBisection(rtol=1e-12, atol=1e-12), direction=False
    )
    controller = diffrax.PIDController(rtol=rtol, atol=atol, dtmin=dtmin, force_dtmin=False)
    n = ts.shape[0]
    saves0 = jax.tree_util.tree_map(lambda a: jnp.zeros((n, *a.shape), a.dtype), state0)

    def segment(carry):
        t, y, saves, filled, jumps, _, _ = carry
        sol = diffrax.diffeqsolve(
            term,
            solver,
            t0=t,
            t1=ts[-1],
            dt0=dt0,
            y0=y,
            saveat=diffrax.SaveAt(ts=jnp.clip(ts, t, ts[-1]), t1=True),
            stepsize_controller=controller,
            max_steps=2_000_000,
            event=event,
            throw=False,
        )
        # diffrax packs the saves reached first, then the final state (the event's), then infs
        final = jnp.sum(jnp.isfinite(sol.ts)) - 1
        t_end = sol.ts[final]
        y_end = jax.tree_util.tree_map(lambda a: a[final], sol.ys)
        take = ~filled & (jnp.arange(n) < final)
        saves = jax.tree_util.tree_map(
            lambda old, new: jnp.where(take.reshape((n,) + (1,) * (old.ndim - 1)), new[:n], old),
            saves,
            sol.ys,
        )
        # an event that is not the state's divergence is the law's: a jump is due
        event_hit = sol.result == diffrax.RESULTS.event_occurred
        reset_due = event_hit & (_largest(y_end)[2] < _DIVERGED / 2)
        x, z = y_end
        seen = loop.observe(t_end, x)
        jumped = (x, loop.law.jump(t_end, seen, z) if loop.law.locates_resets else z)
        cleared = margin(t_end, jumped, None) > 0
        y_next = jax.tree_util.tree_map(lambda a, b: jnp.where(reset_due, a, b), jumped, y_end)
        stuck = reset_due & (~cleared | (jumps >= MAX_JUMPS))
        go_on = reset_due & ~stuck & (t_end < ts[-1])
        code = diffrax.RESULTS.where(reset_due, diffrax.RESULTS.successful, sol.result)
        return (
            t_end,
            y_next,
            saves,
            filled | take,
            jnp.where(stuck, -1, jumps + reset_due.astype(jumps.dtype)),
            code,
            go_on,
        )

    carry0 = (
        ts[0],
        state0,
        saves0,
        jnp.zeros(n, bool),
        jnp.array(0),
        # an array-valued result (the carry's type), as diffrax.RESULTS.where gives
        diffrax.RESULTS.where(
            jnp.array(True), diffrax.RESULTS.successful, diffrax.RESULTS.successful
        ),
        jnp.array(True),
    )
    t_end, y_end, saves, filled, jumps, code, _ = jax.lax.while_loop(
        lambda c: c[-1], segment, carry0
    )
    recs = jax.vmap(lambda t, y: loop.record(t, y, key))(ts, saves)
    ok = (code == diffrax.RESULTS.successful) & jnp.all(filled)
    event = code == diffrax.RESULTS.event_occurred
    bad, biggest = _failure(loop, key, t_end, y_end)
    return recs, ok, event, code, t_end, bad, biggest, jumps
