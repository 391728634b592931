"""The adaptive method: diffrax's solver and step-size controller on a noise-free loop, the
law's jumps located as events, stopping on divergence.

One ``lax.while_loop`` takes the steps of a diffrax adaptive solver (``Tsit5`` by default)
under diffrax's PID controller, on the state flattened to one vector. A law whose jumps are
due where a continuous margin reaches zero (``Law.locates_resets``: covariance resetting at
``lambda_min(P) = rho_min``, (5.16), and the switches of the bound (5.15) of station
keeping) runs as a hybrid system: a step along which the margin turns from > 0 to <= 0 is
cut at the margin's zero, located on the step's dense output to ``ROOT_TOL`` (an event);
the law's ``jump`` is applied there and the stepping goes on from the jumped state, up to
``MAX_JUMPS`` times. Other laws with jumps after each step are refused.
"""

from __future__ import annotations

import functools
from typing import NamedTuple

import diffrax
import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jax.flatten_util import ravel_pytree

from formationkit.errors import SimulationError
from formationkit.sim.scan import first_bad, leaf_names

MAX_JUMPS = 100_000
"""Most located jumps in one adaptive run (a Zeno-like loop of resets stops the run)."""
MAX_STEPS = 10_000_000
"""Most steps (accepted and rejected) in one adaptive run."""
ROOT_TOL = 1e-12
"""An event's time is located to a bracket of ``ROOT_TOL (1 + |t|)``: the jump at a looser
one may not clear its margin (the bound (5.15) sliding)."""

# An adaptive run stops as diverged once a state entry exceeds this: beyond it squares (norms,
# distances) overflow, and the solver would otherwise grind towards the overflow in ever
# smaller steps.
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
    :meth:`formationkit.sim.solvers.Adaptive.check` accepts. SimulationError if the run
    stopped early, naming what diverged (:func:`_failure`, compiled only then).
    """
    ts = jnp.linspace(t0, t1, n_save + 1)
    # A step size collapsing below dtmin ends the solve (instead of grinding to max_steps).
    dtmin = 1e-12 * (t1 - t0)
    recs, ok, finite, event, message, t_end, y_end, jumps = _compiled_core()(
        loop, state0, key, ts, dt0, rtol, atol, dtmin, solver
    )
    jumps = int(jumps)
    if jumps < 0:
        raise SimulationError(
            f"adaptive solver stopped at t = {float(t_end):.6g}: the law's jump did not "
            f"clear its reset condition, or more than {MAX_JUMPS} jumps were due",
            time=float(t_end),
        )
    if bool(ok) and bool(finite):
        return recs, jumps
    bad, biggest = _failure(loop, key, t_end, y_end)
    names = leaf_names(state0)
    leaf, agent, kind = (int(v) for v in bad)  # kind: 0 state, 1 rate non-finite, 2 largest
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


def _margin(loop, key):
    """The law's reset margin on a state: the event function of a hybrid run.

    A law that locates no resets has a margin of +inf: only the divergence of the state
    is an event.
    """

    def margin(t, y):
        if not loop.law.locates_resets:
            return jnp.asarray(jnp.inf)
        x, z = y
        return loop.law.reset_margin(t, loop.observe(t, x), z)

    return margin


@eqx.filter_jit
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


class _Bracket(NamedTuple):
    """A bracket ``[a, b]`` of an event: the margin is > 0 at ``a`` (``fa``), <= 0 at ``b``."""

    a: jax.Array
    b: jax.Array
    fa: jax.Array
    fb: jax.Array
    j: jax.Array
    """Steps taken (a float: the projection radius halves with each)."""


def _locate(fn, a, b, fa, fb):
    """Where ``fn`` turns from > 0 (``fa`` at ``a``) to <= 0 (``fb`` at ``b``): the end of a
    bracket narrower than ``ROOT_TOL (1 + |b|)`` at which ``fn <= 0``, and the number of
    evaluations of ``fn`` it took.

    The ITP method (Oliveira and Takahashi, ACM TOMS 47(1), 2021: interpolate, truncate,
    project, with kappa_1 = 0.2 / (b - a), kappa_2 = 2, n_0 = 1): the regula falsi point,
    moved towards the midpoint and kept within a radius of it that shrinks as bisection's
    bracket would. It takes at most one step more than bisection, and a few on a smooth
    margin or one whose zero is at an end of the step (the bound (5.15) sliding). Where
    the margin is not finite (the mode of the bound away from its floor) the midpoint is
    taken: only the sign of ``fn`` is used there, as by bisection.
    """
    eps = 0.5 * ROOT_TOL * (1.0 + jnp.abs(b))
    kappa1 = 0.2 / (b - a)
    n_max = jnp.ceil(jnp.log2(jnp.maximum((b - a) / (2 * eps), 1.0))) + 1

    def wide(s: _Bracket):
        return (s.b - s.a >= 2 * eps) & (s.j <= n_max)

    def narrow(s: _Bracket) -> _Bracket:
        width = s.b - s.a
        mid = s.a + 0.5 * width
        falsi = (s.fa * s.b - s.fb * s.a) / (s.fa - s.fb)
        falsi = jnp.where(jnp.isfinite(falsi) & (falsi >= s.a) & (falsi <= s.b), falsi, mid)
        toward = jnp.sign(mid - falsi)
        shift = kappa1 * width**2
        x = jnp.where(shift <= jnp.abs(mid - falsi), falsi + toward * shift, mid)
        radius = eps * jnp.exp2(n_max - s.j) - 0.5 * width
        x = jnp.where(jnp.abs(x - mid) <= radius, x, mid - toward * radius)
        fx = fn(x)
        past = ~(fx > 0)  # x is at or past the zero: it replaces b
        return _Bracket(
            a=jnp.where(past, s.a, x),
            b=jnp.where(past, x, s.b),
            fa=jnp.where(past, s.fa, fx),
            fb=jnp.where(past, fx, s.fb),
            j=s.j + 1,
        )

    out = jax.lax.while_loop(wide, narrow, _Bracket(a, b, fa, fb, jnp.array(0.0)))
    return out.b, out.j


def _with_tolerances(solver, controller):
    """``solver`` with the controller's ``rtol``, ``atol`` and ``norm`` where its root finder
    takes them from the controller (diffrax's implicit solvers, e.g. ``Kvaerno5``), as
    ``diffrax.diffeqsolve`` sets them."""
    if not isinstance(solver, diffrax.AbstractImplicitSolver):
        return solver
    from_controller = diffrax.Kvaerno5().root_finder.rtol  # diffrax's marker of an unset value
    names = [
        n for n in ("rtol", "atol", "norm") if getattr(solver.root_finder, n) is from_controller
    ]
    return eqx.tree_at(
        lambda s: [getattr(s.root_finder, n) for n in names],
        solver,
        [getattr(controller, n) for n in names],
    )


class _Carry(NamedTuple):
    """The state of :func:`_adaptive_core`'s loop over steps."""

    t: jax.Array
    """Where the next step starts."""
    t_next: jax.Array
    """Where it ends (the controller's proposal, clipped to the run's end)."""
    y: jax.Array
    """The flattened state at ``t`` (jumped, if a jump was applied there)."""
    solver_state: object
    controller_state: object
    made_jump: jax.Array
    """Whether the state jumped at ``t`` (the solver's first-same-as-last rate is stale)."""
    margin: jax.Array
    """The event function at ``(t, y)``: an event is a step along which it turns <= 0."""
    saves: jax.Array
    """The flattened state at every save time, ``(n, size)``; rows ``>= done`` not filled."""
    done: jax.Array
    """How many save times are filled (they fill in order)."""
    jumps: jax.Array
    """Jumps applied so far; -1 once a jump was due that did not clear its margin."""
    code: object
    """diffrax's result: successful, or why the run stopped."""
    steps: jax.Array
    """Steps tried (accepted and rejected)."""


FAST_COMPILE = {"xla_cpu_use_fusion_emitters": False}
"""XLA's option for the adaptive method's program: its CPU fusions (a few hundred small
kernels) emitted as LLVM IR directly, not through the MLIR fusion emitters, which halves its
compile (measured on ch5-3d: 2.8 s of CPU, not 4.7) and runs as fast; ch5-3d's records are
bit-identical, ch5-five-vehicles' move by 3e-4 (rounding, amplified by the sliding)."""


@functools.cache
def _compiled_core():
    """:func:`_adaptive_core` jitted, with :data:`FAST_COMPILE` if this XLA knows it."""
    try:
        jax.jit(lambda x: x + 1.0, compiler_options=FAST_COMPILE).lower(1.0).compile()
    except RuntimeError:  # an XLA without the option: "No such compile option"
        return eqx.filter_jit(_adaptive_core)
    return eqx.filter_jit(_adaptive_core, compiler_options=FAST_COMPILE)


def _adaptive_core(loop, state0, key, ts, dt0, rtol, atol, dtmin, solver):
    """diffrax's ``solver`` under its PID controller from ``ts[0]`` to ``ts[-1]``, the law's
    jumps applied where they are due, and the state at every save time ``ts``.

    The state is one flat vector (a solver step costs a few operations per stage, not a
    few per leaf). After each accepted step the event function (the law's margin, -1 once
    the state diverged) is evaluated at the step's end; if it turned from > 0 to <= 0, its
    zero on the step's dense output is located (:func:`_locate`), the step is cut there
    and the law's ``jump`` applied: the next step starts from the jumped state, the solver
    re-evaluating its first stage. The save times an accepted step reaches are filled
    from its dense output. There is no restart of a solve at each event: a run with
    thousands of them (the bound (5.15) sliding) costs its steps and root finds only.
    """
    flat0, unravel = ravel_pytree(state0)
    term = diffrax.ODETerm(lambda t, y, args: ravel_pytree(loop.rate(t, unravel(y), key))[0])
    law_margin = _margin(loop, key)
    controller = diffrax.PIDController(rtol=rtol, atol=atol, dtmin=dtmin, force_dtmin=False)
    solver = _with_tolerances(solver, controller)
    error_order = solver.error_order(term)
    successful = diffrax.RESULTS.successful
    n, t_final = ts.shape[0], ts[-1]
    near_end = t_final - 100 * jnp.spacing(t_final)  # 100 ULPs from the end, as diffrax's

    def condition(t, y):
        """The event function: the law's margin, -1 once an entry is past ``_DIVERGED``."""
        return jnp.where(jnp.all(jnp.abs(y) <= _DIVERGED), law_margin(t, unravel(y)), -1.0)

    def jump(t, y):
        """The law's jump at an event (none for a law without located jumps)."""
        if not loop.law.locates_resets:
            return y
        x, z = unravel(y)
        return ravel_pytree((x, loop.law.jump(t, loop.observe(t, x), z)))[0]

    def on_event(t0, t1, g0, g1, interpolation, jumps):
        """``(t, y, margin, due, stuck)`` at the event on ``[t0, t1]``: the law's jump applied
        (``due``) unless the event is the state's divergence; ``stuck`` if the jumped
        state does not clear its margin or ``MAX_JUMPS`` were applied."""
        t, _ = _locate(lambda s: condition(s, interpolation.evaluate(s)), t0, t1, g0, g1)
        y = interpolation.evaluate(t)
        due = jnp.max(jnp.abs(y)) < _DIVERGED / 2
        jumped = jump(t, y)
        cleared = law_margin(t, unravel(jumped)) > 0
        stuck = due & (~cleared | (jumps >= MAX_JUMPS))
        return t, jnp.where(due, jumped, y), condition(t, jumped), due, stuck

    def fill(saves, done, t_end, interpolation):
        """The saves at the times up to ``t_end`` not yet filled, from the dense output."""

        def due(s):
            return (s[1] < n) & (ts[jnp.minimum(s[1], n - 1)] <= t_end)

        def save(s):
            rows, i = s
            return rows.at[i].set(interpolation.evaluate(ts[i])), i + 1

        return jax.lax.while_loop(due, save, (saves, done))

    def step(c: _Carry) -> _Carry:
        y1, y_error, dense, solver_state, solver_code = solver.step(
            term, c.t, c.t_next, c.y, None, c.solver_state, c.made_jump
        )
        y_error = jnp.where(jnp.isnan(y_error), jnp.inf, y_error)
        keep, t_start, t_next, _, controller_state, controller_code = controller.adapt_step_size(
            c.t, c.t_next, c.y, y1, None, y_error, error_order, c.controller_state
        )
        interpolation = solver.interpolation_cls(t0=c.t, t1=c.t_next, **dense)
        g1 = condition(c.t_next, y1)
        crossed = keep & (c.margin > 0) & (g1 <= 0)
        t_end, y_end, g_end, due, stuck = jax.lax.cond(
            crossed,
            lambda: on_event(c.t, c.t_next, c.margin, g1, interpolation, c.jumps),
            lambda: (c.t_next, y1, g1, jnp.array(False), jnp.array(False)),
        )
        saves, done = fill(c.saves, c.done, jnp.where(keep, t_end, -jnp.inf), interpolation)
        t = jnp.where(keep, t_end, c.t)
        # from an event: the proposed step, but no longer than the step the event cut (nor
        # shorter than dt0), the proposal being for the field before the jump (measured on
        # ch5-3d: 11 % fewer steps, 1.7e-5 m from the rtol 1e-10 reference, not 2.1e-4)
        h = jnp.minimum(t_next - t_start, jnp.maximum(t_end - c.t, dt0))
        t_next = jnp.minimum(jnp.where(crossed, t_end + h, t_next), t_final)
        # a step ending near the end goes to it (a rejected one there is halved), as diffrax's
        t_next = jnp.where(
            t_next > near_end, jnp.where(keep, t_final, t + 0.5 * (t_final - t)), t_next
        )
        code = diffrax.RESULTS.where(keep, solver_code, successful)
        code = diffrax.RESULTS.where(code == successful, controller_code, code)
        return _Carry(
            t=t,
            t_next=t_next,
            y=jnp.where(keep, y_end, c.y),
            solver_state=jax.tree_util.tree_map(
                lambda a, b: jnp.where(keep, a, b), solver_state, c.solver_state
            ),
            controller_state=controller_state,
            made_jump=jnp.where(keep, due, c.made_jump),
            margin=jnp.where(keep, g_end, c.margin),
            saves=saves,
            done=done,
            jumps=jnp.where(stuck, -1, c.jumps + due.astype(c.jumps.dtype)),
            code=diffrax.RESULTS.where(crossed & ~due, diffrax.RESULTS.event_occurred, code),
            steps=c.steps + 1,
        )

    def going(c: _Carry):
        running = (c.code == successful) & (c.jumps >= 0) & (c.t < t_final)
        return running & (c.steps < MAX_STEPS)

    t_next0, controller_state0 = controller.init(
        term, ts[0], t_final, flat0, dt0, None, solver.func, error_order
    )
    t_next0 = jnp.minimum(t_next0, t_final)
    carry0 = _Carry(
        t=ts[0],
        t_next=t_next0,
        y=flat0,
        solver_state=solver.init(term, ts[0], t_next0, flat0, None),
        controller_state=controller_state0,
        made_jump=jnp.array(False),
        margin=condition(ts[0], flat0),
        saves=jnp.zeros((n, flat0.size), flat0.dtype).at[0].set(flat0),
        done=jnp.array(1),
        jumps=jnp.array(0),
        # an array-valued result (the carry's type), as diffrax.RESULTS.where gives
        code=diffrax.RESULTS.where(jnp.array(True), successful, successful),
        steps=jnp.array(0),
    )
    out = jax.lax.while_loop(going, step, carry0)
    short = (out.code == successful) & (out.jumps >= 0) & (out.t < t_final)
    code = diffrax.RESULTS.where(short, diffrax.RESULTS.max_steps_reached, out.code)
    recs = jax.vmap(lambda t, y: loop.record(t, unravel(y), key))(ts, out.saves)
    ok = (code == successful) & (out.done == n)
    event = code == diffrax.RESULTS.event_occurred
    return recs, ok, jnp.all(jnp.isfinite(out.y)), event, code, out.t, unravel(out.y), out.jumps
