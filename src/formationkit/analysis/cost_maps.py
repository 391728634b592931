"""Where the known-station gradient laws end: the convex law (5.6) against the non-convex (5.9).

Section 5.2 motivates the radical-axis cost (5.2) by the false minima of the
non-convex cost (5.1) when the target lies outside the stations' region. This
module integrates both gradient flows from a grid of starts and classifies the
critical points the non-convex flow ends at (Hessian of (5.1)).

The flows are integrated with their time rescaled, ``p' = -g / (c + ||g||)`` for
the gradient ``g`` and ``c = SCALE``: the same paths and end points as
``p' = -g`` (a positive change of time scale), with speeds below 1 where the
quartic cost (5.1) is steep and rates ``H / c`` near its critical points, so
that one fixed RK4 step is stable everywhere.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from formationkit.control.radical_axis import (
    check_stations,
    distances_to,
    nonconvex_cost,
    nonconvex_gradient_law,
    radical_gradient_law,
)

SCALE = 1000.0
"""``c`` of the time rescaling: above the largest Hessian eigenvalue at the critical points of
the thesis's layouts (about 400), so RK4 at ``dt`` <= 1 is stable there."""


@dataclass(frozen=True)
class EndMap:
    """Ends of a gradient flow from a grid of starts (all ``(K, 2)`` or ``(K,)``)."""

    law: str
    starts: np.ndarray
    ends: np.ndarray
    miss: np.ndarray
    """``||end - p_A*||`` of each start."""
    speed: np.ndarray
    """``||p'||`` of the unscaled law at each end: near 0 at a critical point."""

    def reached(self, tol: float = 1e-3) -> np.ndarray:
        return self.miss < tol


def grid(lower, upper, n: int) -> np.ndarray:
    """``n x n`` starts on the box ``[lower, upper]`` (two corners), ``(n*n, 2)``."""
    xs = np.linspace(lower[0], upper[0], n)
    ys = np.linspace(lower[1], upper[1], n)
    return np.stack(np.meshgrid(xs, ys, indexing="xy"), -1).reshape(-1, 2)


def end_map(
    law: str, stations, target, starts, weights=None, duration: float = 4000.0, dt: float = 0.2
) -> EndMap:
    """Integrate the gradient flow ``law`` (``"convex"`` (5.6) or ``"nonconvex"`` (5.9)).

    ``duration`` is in the rescaled time (speeds <= 1, rates ``H / SCALE`` near
    rest). Returns the ends, their distance to ``target`` and the unscaled speed
    there (``EndMap.speed``: check it is small before calling an end a critical point).
    """
    import jax
    import jax.numpy as jnp

    stations = check_stations(stations)
    target = np.asarray(target, dtype=float)
    d_star = distances_to(target, stations)
    if law == "convex":

        def rate(p):
            return radical_gradient_law(p, stations, d_star)  # eq. (5.6)

    elif law == "nonconvex":

        def rate(p):
            return nonconvex_gradient_law(p, stations, d_star, weights)  # eq. (5.9)

    else:
        raise ValueError(f"law: must be 'convex' or 'nonconvex', got {law!r}")

    def scaled(p):
        g = rate(p)
        return g / (SCALE + jnp.linalg.norm(g))

    def step(p, _):
        k1 = scaled(p)
        k2 = scaled(p + dt / 2 * k1)
        k3 = scaled(p + dt / 2 * k2)
        k4 = scaled(p + dt * k3)
        return p + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4), None

    n_steps = int(round(duration / dt))

    @jax.jit
    def run(p0):
        return jax.lax.scan(step, p0, None, length=n_steps)[0]

    ends = np.asarray(jax.vmap(run)(jnp.asarray(starts, dtype=jnp.float64)))
    speed = np.linalg.norm(np.asarray(jax.vmap(rate)(jnp.asarray(ends))), axis=-1)
    miss = np.linalg.norm(ends - target, axis=-1)
    return EndMap(law, np.asarray(starts, dtype=float), ends, miss, speed)


def critical_points(ends: np.ndarray, miss: np.ndarray, tol: float = 1e-3) -> np.ndarray:
    """The distinct end points away from the target (clusters within ``100 tol``), ``(K, 2)``."""
    found: list[np.ndarray] = []
    for p in ends[miss >= tol]:
        if not any(np.linalg.norm(p - q) < 100 * tol for q in found):
            found.append(p)
    return np.array(found).reshape(-1, 2)


def hessian_eigenvalues(point, stations, target, weights=None) -> np.ndarray:
    """Eigenvalues of the Hessian of (5.1) at ``point``: all > 0 at a (false) minimum."""
    import jax
    import jax.numpy as jnp

    stations = check_stations(stations)
    d_star = distances_to(np.asarray(target, dtype=float), stations)
    hess = jax.hessian(lambda p: nonconvex_cost(p, stations, d_star, weights))
    return np.linalg.eigvalsh(np.asarray(hess(jnp.asarray(point, dtype=jnp.float64))))
