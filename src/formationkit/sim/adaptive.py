"""The adaptive method: diffrax on a noise-free loop without resets, stopping on divergence."""

from __future__ import annotations

import diffrax
import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from formationkit.errors import FormationError, SimulationError
from formationkit.sim.scan import _first_bad, _leaf_names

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


def _run_adaptive(loop, state0, key, t0, t1, dt0, n_save, rtol, atol, solver):
    if loop.law.has_reset:
        raise FormationError(
            "method: 'adaptive' cannot apply the law's resets after each step; use 'rk4' "
            "(an adaptive law runs without them with law.resetting = 'none')"
        )
    if loop.sensor.noisy:
        raise FormationError("method: 'adaptive' needs a noise-free sensor; use 'rk4' with noise")
    solvers = {"tsit5": diffrax.Tsit5, "kvaerno5": diffrax.Kvaerno5}
    if solver not in solvers:
        raise FormationError(f"solver: must be one of {tuple(solvers)}, got {solver!r}")
    ts = jnp.linspace(t0, t1, n_save + 1)
    # A step size collapsing below dtmin ends the solve (instead of grinding to max_steps).
    dtmin = 1e-12 * (t1 - t0)
    recs, ok, event, message, t_end, bad, biggest = _adaptive_core(
        loop, state0, key, ts, dt0, rtol, atol, dtmin, solvers[solver]()
    )
    names = _leaf_names(state0)
    leaf, agent, kind = (int(v) for v in bad)  # kind: 0 state, 1 rate non-finite, 2 largest
    if bool(ok) and kind == 2:
        return recs
    t_end = float(t_end)
    why = "non-finite state" if bool(ok) else diffrax.RESULTS[message]
    if bool(event):
        why = f"stopped once |state| > {_DIVERGED:.3g}"
    if kind == 2 and not float(biggest) > _DIVERGED:
        raise SimulationError(
            f"adaptive solver stopped at t = {t_end:.6g} with a bounded state ({why}); "
            "the loop may be stiff or discontinuous: try solver='kvaerno5' or method='rk4'",
            time=t_end,
        )
    what = ("it is not finite", "its rate is not finite", f"|value| = {float(biggest):.3g}")[kind]
    raise SimulationError(
        f"simulation blew up at t = {t_end:.6g}: {names[leaf]} of agent {agent + 1} "
        f"diverges ({what}; adaptive solver: {why})",
        time=t_end,
        variable=names[leaf],
    )


def _diverged(t, y, args, **kwargs):
    """Event: some state entry is non-finite or larger than ``_DIVERGED``."""
    leaves = jax.tree_util.tree_leaves(y)
    return jnp.any(jnp.array([~jnp.all(jnp.abs(leaf) <= _DIVERGED) for leaf in leaves]))


@eqx.filter_jit
def _adaptive_core(loop, state0, key, ts, dt0, rtol, atol, dtmin, solver):
    term = diffrax.ODETerm(lambda t, y, args: loop.rate(t, y, key))
    sol = diffrax.diffeqsolve(
        term,
        solver,
        t0=ts[0],
        t1=ts[-1],
        dt0=dt0,
        y0=state0,
        saveat=diffrax.SaveAt(ts=ts, t1=True),
        stepsize_controller=diffrax.PIDController(
            rtol=rtol, atol=atol, dtmin=dtmin, force_dtmin=False
        ),
        max_steps=2_000_000,
        event=diffrax.Event(_diverged),
        throw=False,
    )
    n = ts.shape[0]
    recs = jax.vmap(lambda t, y: loop.record(t, y, key))(
        ts, jax.tree_util.tree_map(lambda a: a[:n], sol.ys)
    )
    # On failure diffrax packs the saves it reached first, then the final state, then infs.
    last = jnp.argmax(jnp.where(jnp.isfinite(sol.ts), sol.ts, -jnp.inf))
    t_end = sol.ts[last]
    y_end = jax.tree_util.tree_map(lambda a: a[last], sol.ys)
    leaf, agent = _first_bad(y_end)
    rate_leaf, rate_agent = _first_bad(loop.rate(t_end, y_end, key))
    big_leaf, big_agent, biggest = _largest(y_end)
    kind = jnp.where(leaf >= 0, 0, jnp.where(rate_leaf >= 0, 1, 2))
    bad = jnp.stack(
        [
            jnp.select([kind == 0, kind == 1], [leaf, rate_leaf], big_leaf),
            jnp.select([kind == 0, kind == 1], [agent, rate_agent], big_agent),
            kind,
        ]
    )
    ok = sol.result == diffrax.RESULTS.successful
    event = sol.result == diffrax.RESULTS.event_occurred
    return recs, ok, event, sol.result, t_end, bad, biggest
