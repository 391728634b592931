"""Tune the regulation gains of a scenario by gradient descent under a bound on control effort.

The built-in ``fig3.6`` (the default; any scenario of the regulation law, e.g.
``ch3-crazyflies`` on quadrotors, is tuned the same way) runs the regulation law u = K zeta,
eqs. (3.24)-(3.26), on the five-agent MPF of Fig. 3.5 with gains k = (10, 6, 8, 10, 12).
Over a horizon ``[0, T]`` (records every ``save_dt``, trapezoidal rule on the record grid):

* cost   J(k) = integral from ``transient`` to T of ||zeta(t)||^2 dt: the leader's tracking
  error zeta_1 = p_1 - p_1* (3.13) and the followers' shape errors zeta_i = r_ji - r_ji*
  (3.16)-(3.17), squared and summed over agents and axes;
* effort E(k) = integral from 0 to T of ||u(t)||^2 dt, from ``records["control"]``.

Problem: minimise J(k) subject to E(k) <= E_max (default E_max = E(thesis gains): do
better than the thesis's gains with no more effort), gains k_i > 0.

Method: gradient descent on theta = log k (so every gain stays > 0) with a backtracking
(Armijo) line search, the gradients of log J and of E from ``jax.jacrev`` through
:func:`formationkit.sim.simulate_records`. The bound is handled by *projection*, not by a
penalty: E grows with a common scale of the gains, so any gains with E > E_max are brought
back onto the bound by multiplying them all by one factor s < 1 (Illinois on log s). While
the bound is active (on it, and descent on J would raise E) the iterates stay on the surface
E = E_max: each step follows the reduced gradient grad log J - (sum grad log J / sum grad E)
grad E, the gradient of log J composed with that common-scale retraction, and is retracted
onto the surface again. Every iterate satisfies E <= E_max (to 1e-12 relatively, on
the feasible side); the first iterate is the starting gains, projected if they exceed it.

``examples/tune_regulation_gains.py`` prints a table of the iterations for fig3.6; the
``ch3-crazyflies`` experiment of ``make reproduce`` tunes the quadrotors' gains.
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from formationkit.scenarios import load_scenario, resolve
from formationkit.scenarios.build import build
from formationkit.sim import simulate_records
from formationkit.sim.differentiable import is_finite


def trapezoid(y, t):
    """Trapezoidal integral of samples ``y`` over times ``t`` (leading axis)."""
    return jnp.sum((y[1:] + y[:-1]) * (t[1:] - t[:-1])) / 2


def scenario_run(name: str, duration: float, sets=()):
    """Scenario ``name`` (built-in or file) run for ``duration`` seconds with the overrides
    ``sets``: (loop, state0, the fixed-step run's arguments)."""
    source, text = resolve(name)
    overrides = [f"simulation.duration={duration}", *sets]
    built = build(load_scenario(text, source, overrides), source)
    run = {k: built.run_kwargs[k] for k in ("t1", "dt", "save_dt", "solver")}
    return built.loop, built.state0, run


def make_objective(loop, state0, run: dict, transient: float = 0.0):
    """Jitted ``theta -> (J, E)`` and ``theta -> ([log J, E], d[log J, E]/d theta)``, theta = log k.

    A run that is not finite gives J = E = inf, so a line search rejects it.
    """

    def cost_effort(theta):
        lp = eqx.tree_at(lambda c: c.law.gains, loop, jnp.exp(theta))
        rec = simulate_records(lp, state0, **run)
        t = rec["time"]
        after = (t >= transient)[:, None, None]  # zeta after the transient
        sq_zeta = jnp.sum(jnp.where(after, rec["zeta"], 0.0) ** 2, axis=(1, 2))
        cost = trapezoid(sq_zeta, t)
        effort = trapezoid(jnp.sum(rec["control"] ** 2, axis=(1, 2)), t)
        ok = is_finite(rec)
        return jnp.where(ok, cost, jnp.inf), jnp.where(ok, effort, jnp.inf)

    def log_cost_effort(theta):
        cost, effort = cost_effort(theta)
        return jnp.stack([jnp.log(cost), effort])

    def value_and_jacobian(theta):
        return log_cost_effort(theta), jax.jacrev(log_cost_effort)(theta)

    return jax.jit(cost_effort), jax.jit(value_and_jacobian)


def scale_to_bound(theta, bound: float, cost_effort, down_only: bool, iters: int = 50):
    """theta + c with the common log-scale c that puts E on the bound.

    With ``down_only`` a feasible theta (E <= bound) is returned unchanged: the projection
    of an infeasible one onto the bound. Otherwise E is brought to the bound from either
    side (the retraction onto the surface E = bound). The result is feasible: E <= bound,
    within 1e-12 of it relatively (or after ``iters`` steps). E grows with c: a bracket is
    doubled out from c = 0, then narrowed by the Illinois method (regula falsi that halves a
    stale end's value), a few runs where bisection takes some fifty.
    """
    effort = float(cost_effort(theta)[1])
    if effort == bound or (down_only and effort <= bound):
        return theta

    def excess(c: float) -> float:
        return float(cost_effort(theta + c)[1]) - bound

    # bracket [lo, hi]: E(theta + lo) <= bound < E(theta + hi)
    if effort > bound:
        lo, hi, f_hi = -0.125, 0.0, effort - bound
        while (f_lo := excess(lo)) > 0:
            lo, hi, f_hi = 2 * lo, lo, f_lo
            if lo < -50:
                raise ValueError(f"effort_bound: no common gain scale reaches {bound}")
    else:
        lo, f_lo, hi = 0.0, effort - bound, 0.125
        while (f_hi := excess(hi)) <= 0:
            lo, f_lo, hi = hi, f_hi, 2 * hi
            if hi > 50:
                raise ValueError(
                    f"effort_bound: {bound} is more than any common gain scale reaches"
                )
    below, side = f_lo, 0  # E - bound at lo (the weights f_lo, f_hi are halved when stale)
    for _ in range(iters):
        if -below <= 1e-12 * abs(bound) or hi - lo <= 1e-15:
            break
        c = (lo * f_hi - hi * f_lo) / (f_hi - f_lo)
        if not lo < c < hi:
            c = (lo + hi) / 2
        f_c = excess(c)
        if f_c <= 0:
            lo, f_lo, below = c, f_c, f_c
            f_hi = f_hi / 2 if side == -1 else f_hi
            side = -1
        else:
            hi, f_hi = c, f_c
            f_lo = f_lo / 2 if side == 1 else f_lo
            side = 1
    return theta + lo


def tune(
    steps: int = 20,
    effort_bound: float | None = None,
    *,
    scenario: str = "fig3.6",
    sets=(),
    duration: float = 20.0,
    transient: float = 0.0,
    gains0=None,
    step0: float = 1.0,
    armijo: float = 1e-4,
    max_halvings: int = 30,
) -> list[dict]:
    """Gradient descent on the log-gains of a regulation-law scenario (default fig3.6), the
    effort bound by projection (module doc).

    Parameters
    ----------
    steps:
        Number of gradient iterations.
    effort_bound:
        E_max; default the effort of ``gains0``.
    scenario, sets:
        The scenario (a built-in's name or a file) and overrides of it.
    duration, transient:
        Horizon T and start of the cost's integral, seconds.
    gains0:
        Starting gains (default the thesis's k = (10, 6, 8, 10, 12)); projected onto
        the bound first if they exceed it.
    step0, armijo, max_halvings:
        First trial step in log-gain space, Armijo constant, line-search halvings
        before giving up (the history then ends early).

    Returns
    -------
    list of dict
        One row per iterate (row 0 the start): ``iteration``, ``cost``, ``effort``,
        ``bound``, ``step`` (the accepted step length, 0 for the start) and ``gains``.
    """
    loop, state0, run = scenario_run(scenario, duration, sets)
    cost_effort, value_jac = make_objective(loop, state0, run, transient)
    k0 = np.asarray(loop.law.gains if gains0 is None else gains0, dtype=float)
    if k0.shape != (loop.n_agents,) or not np.all(k0 > 0):
        raise ValueError(f"gains0: need {loop.n_agents} gains > 0, got {k0}")
    return descend(
        cost_effort, value_jac, k0, steps, effort_bound,
        step0=step0, armijo=armijo, max_halvings=max_halvings,
    )  # fmt: skip


def descend(
    cost_effort,
    value_jac,
    gains0,
    steps: int = 20,
    effort_bound: float | None = None,
    *,
    step0: float = 1.0,
    armijo: float = 1e-4,
    max_halvings: int = 30,
) -> list[dict]:
    """The gradient descent of :func:`tune` on an objective of :func:`make_objective`
    (``cost_effort``, ``value_jac``), from the gains ``gains0`` (one per agent, > 0): a
    caller that has compiled the objective already reuses it. Parameters and rows as
    :func:`tune`'s.
    """
    k0 = np.asarray(gains0, dtype=float)
    if k0.ndim != 1 or not np.all(k0 > 0):
        raise ValueError(f"gains0: need one gain > 0 per agent, got {k0}")
    theta = jnp.log(jnp.asarray(k0))
    bound = float(cost_effort(theta)[1]) if effort_bound is None else float(effort_bound)
    theta = scale_to_bound(theta, bound, cost_effort, down_only=True)

    def row(it, theta, step):
        cost, effort = (float(v) for v in cost_effort(theta))
        gains = np.exp(np.asarray(theta))
        return dict(iteration=it, cost=cost, effort=effort, bound=bound, step=step, gains=gains)

    history = [row(0, theta, 0.0)]
    alpha = step0
    for it in range(1, steps + 1):
        (f, effort), (grad, normal) = value_jac(theta)
        # Active bound: on it, and plain descent would raise the effort. Then the problem is
        # min J(R(theta)) with R the common-scale retraction onto E = bound, whose gradient
        # removes from grad log J the part that a common scale would undo (reduced gradient).
        active = bool(effort >= bound * (1 - 1e-9) and grad @ normal < 0)
        direction = grad - (grad.sum() / normal.sum()) * normal if active else grad
        for _ in range(max_halvings):
            trial = scale_to_bound(theta - alpha * direction, bound, cost_effort, not active)
            f_trial = float(jnp.log(cost_effort(trial)[0]))
            if f_trial <= float(f) - armijo * alpha * float(direction @ direction):  # Armijo
                break
            alpha /= 2
        else:
            break  # no descent found: stationary to line-search precision
        theta = trial
        history.append(row(it, theta, alpha))
        alpha = min(2 * alpha, 8 * step0)  # let the next step grow again
    return history
