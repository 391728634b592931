"""The exponential method: fourth-order exponential time differencing (ETDRK4, Cox and
Matthews 2002) on the stiff linear part a law declares, for loops whose stiffness is a
fast linear relaxation.

A law with ``has_linear_part`` gives :meth:`~formationkit.control.Law.linear_part`: one
of its state leaves ``w`` (``(V, n)``) obeys ``w' = -A w + ...`` with ``A`` symmetric and
positive definite per vehicle (``(V, n, n)``), and its command is ``w' - kappa (p - w) +
...``. Station keeping's trajectory generator (5.33), ``p_hat_A' = -A_hat p_hat_A +
b_hat``, is one: ``A_hat = E_hat E_hat^T`` of (5.25) has eigenvalues of the order of the
squared station spread (up to 1000 /s in the Monte Carlo of ``examples/sweeps``), which
holds RK4 to dt < 2.8 / lambda_max(A_hat), while the rest of the loop moves at the
dither's 1 rad/s and kappa = 10 /s. A plant whose ``integrated_input`` names its
position (``p' = u``, the single integrator (2.1)) follows ``w`` through the command, so
the linear part over ``(p, w)`` is

    L = [[-kappa I, (kappa I - A)], [0, -A]] = S diag(-kappa I, -A) S^-1,  S = [[I, I], [0, I]]

(``q = p - w`` relaxes at kappa, ``w`` at A). With ``A`` and ``kappa`` frozen at the step's
start, each step is ETDRK4 on ``x' = L x + N(t, x)``, ``N = rate - L x``: the phi-functions
of ``h L`` come from the eigen-decomposition of ``A`` (closed form in 2D), and every leaf
outside the linear part takes the classical RK4 weights (the limit L -> 0). A constant
forcing is integrated exactly whatever ``h lambda``, so the step is stable and the relaxation
exact where RK4 blows up. The law's ``reset`` still follows every step; the solver's
``fine_steps`` sub-steps (``fine_dt``) until ``fine_until`` resolve the estimator's early
transient and the first meetings of the bound (5.15), which the linear part does not cover.
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp

from formationkit.errors import FormationError
from formationkit.linalg import symmetric_eigh
from formationkit.sim.etd_weights import Weight, weights_of_step


class LinearPart(eqx.Module):
    """What a law declares of its stiff linear part (:meth:`Law.linear_part`).

    ``leaf``: the name of the law's state leaf ``w`` ``(V, n)``; ``A`` ``(V, n, n)``
    symmetric positive definite with ``w' = -A w + ...``; ``follow``: the gain kappa of a
    command ``u = w' - kappa (p - w) + ...`` (a scalar).
    """

    leaf: str = eqx.field(static=True)
    A: jax.Array
    follow: jax.Array


def etd_step(loop, t, state, noise, h):
    """One ETDRK4 step of ``loop`` from ``(t, state)`` over ``h`` (Cox-Matthews)."""
    return _etd(loop, t, state, noise, h, embedded=False)


def etd_step_embedded(loop, t, state, noise, h):
    """``(new, third)``: one ETDRK4 step and its embedded third-order solution.

    ``third`` puts the step's last weight ``h b_4(hL)`` on ``N(t + h, new)`` instead of on
    ``N(t + h, c)``: for ``L = 0`` the weights ``(1/6, 1/3, 1/3, 0, 1/6)`` on the stages and on
    ``new`` meet the four conditions of order 3 (the RK4(3) pair with a fifth, "first same as
    last" stage), so ``new - third = h b_4(hL) (N(c) - N(new))`` estimates the step's error,
    ``O(h^4)``, for one more evaluation of the rate.
    """
    return _etd(loop, t, state, noise, h, embedded=True)


def _etd(loop, t, state, noise, h, embedded: bool):
    """One ETDRK4 step; with ``embedded``, ``(new, third)`` of :func:`etd_step_embedded`."""
    x, z = state
    part = loop.law.linear_part(t, loop.observe(t, x, noise), z)
    leaf, A, kappa = part.leaf, part.A, part.follow
    follows = loop.plant.integrated_input  # the plant leaf with p' = u, or None
    lam, U = symmetric_eigh(A)

    def on_A(f, v):  # U diag(f) U^T v, per vehicle
        return jnp.einsum("vak,vk,vbk,vb->va", U, f, U, v)

    def rest(t_stage, s):  # N = rate - L s
        dx, dz = loop.rate_with(t_stage, s, noise)
        w = s[1][leaf]
        Aw = jnp.einsum("vab,vb->va", A, w)
        dz = {**dz, leaf: dz[leaf] + Aw}
        if follows is not None:
            p = s[0][follows]
            dx = {**dx, follows: dx[follows] + kappa * (p - w) + Aw}
        return dx, dz

    def linear(weight: Weight, vx, vz):  # weight(hL) on the linear leaves of (vx, vz)
        w = on_A(weight.on_A, vz[leaf])
        new_z = {**vz, leaf: w}
        if follows is None:
            return vx, new_z
        p = weight.on_kappa * (vx[follows] - vz[leaf]) + w
        return {**vx, follows: p}, new_z

    def combine(base_weight, base, terms):
        """``base_weight(hL) base + h sum weight_i(hL) k_i``, leaf by leaf."""
        bx, bz = base
        out_x, out_z = linear(base_weight, bx, bz)
        skip_x = () if follows is None else (follows,)
        for weight, (kx, kz) in terms:
            lx, lz = linear(weight, kx, kz)
            out_x = {
                key: out_x[key] + h * (lx[key] if key in skip_x else weight.scalar * kx[key])
                for key in out_x
            }
            out_z = {
                key: out_z[key] + h * (lz[key] if key == leaf else weight.scalar * kz[key])
                for key in out_z
            }
        return out_x, out_z

    weights = weights_of_step(h, lam, kappa)
    E2, E, half, whole = (weights[k] for k in ("E2", "E", "half", "whole"))
    minus_half, b1, b23, b4 = (weights[k] for k in ("minus_half", "b1", "b23", "b4"))

    n1 = rest(t, state)
    a = combine(E2, state, [(half, n1)])
    n2 = rest(t + h / 2, a)
    b = combine(E2, state, [(half, n2)])
    n3 = rest(t + h / 2, b)
    c = combine(E2, a, [(whole, n3), (minus_half, n1)])
    n4 = rest(t + h, c)
    new = combine(E, state, [(b1, n1), (b23, n2), (b23, n3), (b4, n4)])
    if not embedded:
        return new
    n5 = rest(t + h, new)
    zero = jax.tree_util.tree_map(jnp.zeros_like, state)
    correction = combine(E, zero, [(b4, jax.tree_util.tree_map(jnp.subtract, n5, n4))])
    return new, jax.tree_util.tree_map(jnp.add, new, correction)  # h b_4 (N(new) - N(c))


def error_norm(new, third, state, rtol: float, atol: float):
    """The error of a step: ``max |new - third| / (atol + rtol max(|state|, |new|))`` over every
    entry of every leaf, per run (NaN where the step is not finite); ``third`` is the
    embedded solution of :func:`etd_step_embedded`."""
    ratios = jax.tree_util.tree_map(
        lambda a, b, x: jnp.max(
            jnp.abs(a - b) / (atol + rtol * jnp.maximum(jnp.abs(x), jnp.abs(a))), initial=0.0
        ),
        new,
        third,
        state,
    )
    return jnp.max(jnp.stack(jax.tree_util.tree_leaves(ratios)))


REFINE_LANES = 8
"""Runs of a vmapped batch whose rejected steps are split side by side (:func:`controlled_step`)."""


def controlled_step(loop, t, state, noise, dt: float, rtol: float, atol: float, halvings: int):
    """ETDRK4 over ``dt`` under error control: the whole step, or ``2^k`` equal sub-steps where
    its error (:func:`error_norm` of :func:`etd_step_embedded`) is above 1.

    A rejected (sub-)step is taken again in sub-steps ``2^j`` times shorter, ``j`` the
    halvings that bring its error to 1 if it falls as ``h^4`` (:func:`_halvings_for`), ``k``
    at most ``halvings``; the law's ``reset`` follows every accepted sub-step but the last (the
    fixed-step engine applies it after the step). A sub-step still above the tolerance at
    ``k = halvings`` is kept (a run that then blows up is reported as one).

    In a vmapped batch every run takes its own ``k``, and only the runs whose whole step was
    rejected are split, :data:`REFINE_LANES` of them side by side (:func:`_split_rejected`):
    a batch pays for its few hard runs, not for every run at the pace of the hardest. Not
    reverse-mode differentiable (a while loop).
    """
    if halvings == 0:  # nothing to split: the step as it is, without its estimate
        return etd_step(loop, t, state, noise, dt)
    new, third = etd_step_embedded(loop, t, state, noise, dt)
    error = error_norm(new, third, state, rtol, atol)
    dynamic, static = eqx.partition(loop, eqx.is_array)

    def sub_step(dynamic, t, noise, carry):
        lp = eqx.combine(dynamic, static)
        return _sub_step(lp, t, noise, carry, dt, rtol, atol, halvings)

    finish = _split_rejected(sub_step, halvings)
    return finish(dynamic, jnp.asarray(t), state, noise, error, new)


def _pick(flag, a, b):
    """``a`` where ``flag``, else ``b``, leaf by leaf (``flag`` over the leading axes)."""
    flag = jnp.asarray(flag)

    def one(u, v):
        return jnp.where(flag.reshape(flag.shape + (1,) * (u.ndim - flag.ndim)), u, v)

    return jax.tree_util.tree_map(one, a, b)


def _halvings_for(error):
    """Halvings that bring an error ``error > 1`` to 1 if it falls as ``h^4`` (the order of
    ``new - third``), at least 1 (2 for a step that is not finite)."""
    wanted = jnp.ceil(jnp.log2(jnp.maximum(error, 2.0)) / 4).astype(jnp.int32)
    return jnp.where(jnp.isfinite(error), jnp.maximum(wanted, 1), 2)


def _sub_step(loop, t, noise, carry, dt, rtol, atol, halvings):
    """One sub-step of a split step: ``(k, i, s)`` is the state ``s`` at ``t + i dt / 2^k``;
    accepted, ``i + 1`` (and the law's reset unless it ends the step); rejected, the same
    time at a larger ``k``."""
    k, i, s = carry
    h = dt / (1 << k)
    t_sub = t + i * h
    stepped, third = etd_step_embedded(loop, t_sub, s, noise, h)
    error = error_norm(stepped, third, s, rtol, atol)
    reject = ~(error <= 1.0) & (k < halvings)
    finer = jnp.minimum(k + _halvings_for(error), halvings)
    last = i + 1 == (1 << k)
    kept = _pick(last, stepped, loop.reset_with(t_sub + h, stepped, noise))
    return (
        jnp.where(reject, finer, k),
        jnp.where(reject, i << (finer - k), i + 1),
        _pick(reject, s, kept),
    )


def _split_rejected(sub_step, halvings: int):
    """``finish(dynamic, t, state, noise, error, new)``: ``new`` where ``error <= 1``, else
    the step from ``state`` in the sub-steps of ``sub_step(dynamic, t, noise, (k, i, s))``.

    One run loops over its sub-steps. Vmapped, the runs to split are queued (rejected first)
    and go through :data:`REFINE_LANES` slots: each pass takes one sub-step in every busy
    slot, writes the runs that reached ``t + dt`` into ``new`` and gives their slots to the
    next in the queue, so the passes number about the rejected runs' sub-steps over the slots.
    A batch step that no run rejects skips the queue and the slots altogether.
    """

    def first(error):
        return jnp.minimum(_halvings_for(error), halvings)

    def one_run(dynamic, t, state, noise, error, new):
        done = error <= 1.0
        start = (jnp.where(done, 0, first(error)), jnp.where(done, 1, 0), state)
        _, _, out = jax.lax.while_loop(
            lambda c: c[1] < (1 << c[0]), lambda c: sub_step(dynamic, t, noise, c), start
        )
        return _pick(done, new, out)

    finish = jax.custom_batching.custom_vmap(one_run)

    @finish.def_vmap
    def batched(size, in_batched, dynamic, t, state, noise, error, new):
        ones = jax.tree_util.tree_map(lambda _: True, new)
        state = _broadcast(state, in_batched[2], size)
        error = _broadcast(error, in_batched[4], size)
        new = _broadcast(new, in_batched[5], size)
        every = jax.tree_util.tree_map(lambda _: True, state)
        shared, flags = (dynamic, t, noise), (in_batched[0], in_batched[1], in_batched[3])
        axes = jax.tree_util.tree_map(lambda b: 0 if b else None, flags)
        step = jax.vmap(sub_step, in_axes=(*axes, 0))
        lanes = min(REFINE_LANES, size)
        rejected = ~(error <= 1.0)
        count = jnp.sum(rejected, dtype=jnp.int32)
        # the rejected runs in order, then zeros (only the first `count` are read)
        queue = jnp.nonzero(rejected, size=size, fill_value=0)[0].astype(jnp.int32)

        def rows_of(tree, batched, rows):
            return jax.tree_util.tree_map(lambda x, b: x[rows] if b else x, tree, batched)

        def busy(carry):
            head, slot = carry[:2]
            return (head < count) | jnp.any(slot >= 0)

        def one_pass(carry):
            head, slot, k, i, s, out = carry
            free = slot < 0
            rank = jnp.cumsum(free) - 1
            load = free & (head + rank < count)
            slot = jnp.where(load, queue[jnp.minimum(head + rank, size - 1)], slot)
            head = head + jnp.sum(load, dtype=jnp.int32)
            rows = jnp.maximum(slot, 0)
            k = jnp.where(load, first(error[rows]), k)
            i = jnp.where(load, 0, i)
            s = _pick(load, rows_of(state, every, rows), s)
            taken = [rows_of(x, b, rows) for x, b in zip(shared, flags, strict=True)]
            k2, i2, s2 = step(*taken, (k, i, s))
            active = slot >= 0
            k, i, s = jnp.where(active, k2, k), jnp.where(active, i2, i), _pick(active, s2, s)
            ended = active & (i >= (1 << k))
            target = jnp.where(ended, slot, size)  # out of range: dropped
            out = jax.tree_util.tree_map(lambda o, r: o.at[target].set(r, mode="drop"), out, s)
            return head, jnp.where(ended, -1, slot), k, i, s, out

        def split(new):
            idle = jnp.full((lanes,), -1, jnp.int32)
            zeros = jnp.zeros((lanes,), jnp.int32)
            start = (jnp.int32(0), idle, zeros, zeros, rows_of(state, every, zeros), new)
            return jax.lax.while_loop(busy, one_pass, start)[-1]

        # a step no run rejects costs its estimate alone: the batch's count is one scalar,
        # so this is a branch, not a select of both sides
        out = jax.lax.cond(count > 0, split, lambda new: new, new)
        return out, ones

    return finish


def _broadcast(tree, batched, size: int):
    """Every leaf of ``tree`` with a leading batch axis of ``size`` (added where not batched)."""
    return jax.tree_util.tree_map(
        lambda x, b: x if b else jnp.broadcast_to(x, (size, *jnp.shape(x))), tree, batched
    )


def sub_steps(dt: float, sub_dt, until: float, phase: str) -> tuple[int, float]:
    """``(steps, until)`` of a phase of the schedule: sub-steps of ``sub_dt`` in each step of
    ``dt`` until ``until`` (a whole number of steps); ``(1, 0.0)`` without one.
    FormationError naming ``{phase}_dt`` or ``{phase}_until`` otherwise."""
    if sub_dt is None or until <= 0:
        return 1, 0.0
    steps = round(dt / sub_dt)
    if steps < 1 or abs(steps * sub_dt - dt) > 1e-9 * dt:
        raise FormationError(
            f"must divide dt = {dt:g} a whole number of times, got {sub_dt:g}",
            field=f"{phase}_dt",
        )
    whole = round(until / dt)
    if abs(whole * dt - until) > 1e-9 * max(until, dt):
        raise FormationError(
            f"must be a whole multiple of dt = {dt:g}, got {until:g}", field=f"{phase}_until"
        )
    return int(steps), float(until)


def check_loop(name: str, loop) -> None:
    """Refuse a loop the exponential method cannot run, naming ``method``."""
    if not loop.law.has_linear_part:
        raise FormationError(
            f"law {loop.law.name!r} declares no stiff linear part: use 'rk4'", field="method"
        )
    if loop.plant.discrete or loop.samples:
        raise FormationError(
            f"{name!r} integrates the law's command continuously: a plant that steps itself or "
            "a sampled law (deployment effects) needs 'rk4'",
            field="method",
        )
