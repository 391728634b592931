"""Range-only target capture by a unicycle, thesis section 6.2, (6.1)-(6.14): the pieces.

A unicycle ``p_A' = v [cos theta_h, sin theta_h]``, ``theta_h' = omega`` (6.1) measures
only its range ``d_AT = ||p_A - p_T||`` (6.2) to a target at an unknown ``p_T``. In the
coordinates centred on the vehicle, with ``theta_T`` the angle from ``p_T - p_A`` to the
heading, the range dynamics are (6.3)-(6.4)

    d_AT' = -v cos(theta_T),        theta_T' = omega + v sin(theta_T) / d_AT.

The steering law (6.7) with the penalty ``sigma`` (6.8) turns the vehicle while
``cos(theta_T) = -d_AT' / v`` (6.9) is below ``1 - eps_theta``; substituted into (6.4) it
gives the closed-loop angle dynamics (6.12)

    theta_T' = (1 - sgn(cos theta_T)) sigma(cos theta_T)
               + v / d_AT (2 sigma(cos theta_T) + sin theta_T).

Proposition 6.2.1 (i) states an isolated equilibrium at ``theta_T = 0`` and a unique stable
one at ``theta_T = theta_eps`` in ``(0, pi/2)`` with ``sin(theta_eps) = 2 sigma(cos
theta_eps)`` (6.10) and ``cos(theta_eps) < 1 - theta_eps`` (6.11). On ``(0, pi/2)`` both
terms of (6.12) are positive, so no equilibrium lies there: its proof (case 6.b) finds the
stable one at ``2 pi - theta_eps``, which is where :func:`equilibria` puts it.

Functions of angles take arrays and are traceable (jit, vmap); :func:`theta_epsilon` and
:func:`equilibria` solve numerically and check their parameters eagerly.
"""

from __future__ import annotations

from typing import Annotated

import jax.numpy as jnp
import numpy as np
from pydantic import BaseModel, Field
from scipy.optimize import brentq

from formationkit.errors import FormationError
from formationkit.settings import checked

ROOT_GRID = 4096
"""Sign changes of (6.10) are bracketed on this many points of ``(0, pi/2]``, then refined."""


PenaltyRate = Annotated[float, Field(gt=0, allow_inf_nan=False)]
"""``gamma > 0`` of the penalty (6.8)."""
PenaltyWindow = Annotated[float, Field(gt=0, lt=1, allow_inf_nan=False)]
"""``eps_theta`` of the penalty (6.8), in (0, 1)."""


class _PenaltyGains(BaseModel):
    gamma: PenaltyRate
    eps_theta: PenaltyWindow


def check_capture_gains(gamma, eps_theta) -> tuple[float, float]:
    """``(gamma, eps_theta)`` as floats, refused unless ``gamma > 0`` and ``0 < eps_theta < 1``
    (the types of the laws' ``Params``), naming ``law.gamma`` or ``law.eps_theta``."""
    gains = checked(_PenaltyGains, {"gamma": gamma, "eps_theta": eps_theta}, "law")
    return gains.gamma, gains.eps_theta


def sigma(x, gamma, eps_theta):
    """The penalty (6.8): ``1 - exp(gamma (x + eps_theta - 1))`` for ``x < 1 - eps_theta``, else 0.

    ``x`` is ``-d_AT' / v = cos(theta_T)`` (6.9): sigma is 0 once the heading points
    within ``arccos(1 - eps_theta)`` of the target and grows as the vehicle turns away,
    to ``sigma(-1) = 1 - exp(gamma (eps_theta - 2))`` pointing straight away.
    """
    x = jnp.asarray(x)
    return jnp.where(x < 1.0 - eps_theta, 1.0 - jnp.exp(gamma * (x + eps_theta - 1.0)), 0.0)


def range_coordinates(position, heading, target):
    """``(d_AT, theta_T)`` of (6.2)-(6.4): the range and the angle in ``[0, 2 pi)`` from the
    vector ``p_T - p_A`` to the heading ``theta_h``. Arrays ``(..., 2)``, ``(...)``, ``(2,)``."""
    rel = jnp.asarray(target) - jnp.asarray(position)
    d = jnp.linalg.norm(rel, axis=-1)
    bearing = jnp.arctan2(rel[..., 1], rel[..., 0])
    return d, jnp.mod(jnp.asarray(heading) - bearing, 2 * jnp.pi)


def range_rates(d_AT, theta_T, v, omega):
    """``(d_AT', theta_T')`` of the range dynamics (6.3)-(6.4) for inputs ``v``, ``omega``."""
    return -v * jnp.cos(theta_T), omega + v * jnp.sin(theta_T) / d_AT  # eqs. (6.3)-(6.4)


def steering(d_AT, d_AT_rate, v, gamma, eps_theta):
    """The steering law (6.7) off the stop disc:
    ``omega = (sgn(d_AT') + 1 + 2 v / d_AT) sigma(-d_AT' / v)``, for ``v > 0``."""
    return (jnp.sign(d_AT_rate) + 1.0 + 2.0 * v / d_AT) * sigma(
        -d_AT_rate / v, gamma, eps_theta
    )  # eq. (6.7)


def angle_rate(theta_T, v_over_d, gamma, eps_theta):
    """``theta_T'`` of the closed loop (6.12) at ``v / d_AT = v_over_d`` (off the stop disc).

    ``(1 - sgn(cos theta_T)) sigma(cos theta_T) + v / d_AT (2 sigma(cos theta_T) + sin theta_T)``.
    """
    c = jnp.cos(theta_T)
    s = sigma(c, gamma, eps_theta)
    return (1.0 - jnp.sign(c)) * s + v_over_d * (2.0 * s + jnp.sin(theta_T))  # eq. (6.12)


def _balance(theta, gamma, eps_theta):
    """``2 sigma(cos theta) - sin theta``: zero at the theta_eps of (6.10)."""
    return 2.0 * float(sigma(np.cos(theta), gamma, eps_theta)) - np.sin(theta)


def theta_epsilon(gamma, eps_theta) -> float:
    """The angle ``theta_eps`` in ``(0, pi/2)`` with ``sin(theta_eps) = 2 sigma(cos theta_eps)``
    (6.10), solved by bracketing every sign change on a grid and Brent's method.

    Raises
    ------
    FormationError
        For ``gamma <= 0`` or ``eps_theta`` outside (0, 1); when (6.10) has no root in
        ``(0, pi/2)`` (``gamma (1 - eps_theta) <= ln 2``: then ``2 sigma(0) <= 1``), or
        more than one (Proposition 6.2.1 claims one), naming the roots.
    """
    g, e = check_capture_gains(gamma, eps_theta)
    roots = _roots(g, e)
    if len(roots) != 1:
        found = ", ".join(f"{r:.6g}" for r in roots) or "none"
        raise FormationError(
            f"with gamma = {g:g}, eps_theta = {e:g}, (6.10) sin(theta) = "
            f"2 sigma(cos theta) has {len(roots)} roots in (0, pi/2) ({found}), not one; "
            "a unique root needs gamma (1 - eps_theta) > ln 2 at least",
            field="law.gamma",
        )
    return roots[0]


def _roots(g: float, e: float) -> list[float]:
    """The roots of (6.10) in (0, pi/2] for checked gains."""
    grid = np.linspace(0.0, np.pi / 2, ROOT_GRID + 1)[1:]
    values = 2.0 * np.asarray(sigma(np.cos(grid), g, e)) - np.sin(grid)  # one call, the grid
    roots = []
    for k in np.flatnonzero(np.sign(values[:-1]) != np.sign(values[1:])):
        if values[k] == 0.0:
            roots.append(float(grid[k]))
            continue
        roots.append(float(brentq(_balance, grid[k], grid[k + 1], args=(g, e), xtol=1e-15)))
    return roots


def equilibria(gamma, eps_theta, v_over_d=1.0) -> dict:
    """The equilibria of (6.12) on ``[0, 2 pi)`` at ``v / d_AT = v_over_d``, found numerically.

    Every sign change of ``theta_T'`` on a grid of ``[0, 2 pi)`` (and a zero at a grid point)
    is refined by Brent's method; an equilibrium is ``"stable"`` when the flow points into
    it from both sides and ``"unstable"`` otherwise (``theta_T = 0``, where ``sigma(1) = 0``
    and ``sin 0 = 0``, is left on both sides). Returns ``{"stable": [...], "unstable":
    [...]}`` in radians. (6.12) is discontinuous only at ``pi/2`` and ``3 pi/2`` (the sgn),
    where it is positive on both sides, so no sign change there is taken for a root.
    """
    g, e = check_capture_gains(gamma, eps_theta)
    if not np.isfinite(float(v_over_d)) or float(v_over_d) <= 0:
        raise FormationError(f"v_over_d: must be a finite number > 0, got {v_over_d!r}")

    def rate(theta):
        return float(angle_rate(theta, float(v_over_d), g, e))

    grid = np.linspace(0.0, 2 * np.pi, 8 * ROOT_GRID + 1)
    values = np.asarray(angle_rate(grid, float(v_over_d), g, e))  # one call, the grid
    roots = [0.0] if values[0] == 0.0 else []
    for k in range(len(grid) - 1):
        if values[k + 1] == 0.0 and k + 1 < len(grid) - 1:
            roots.append(float(grid[k + 1]))
        elif values[k] * values[k + 1] < 0:
            roots.append(float(brentq(rate, grid[k], grid[k + 1], xtol=1e-15)))
    step = 1e-6
    out = {"stable": [], "unstable": []}
    for r in roots:
        before, after = rate((r - step) % (2 * np.pi)), rate(r + step)
        out["stable" if before > 0 > after else "unstable"].append(r)
    return out


def claim_6_11(gamma, eps_theta) -> dict:
    """(6.11) as printed, ``cos(theta_eps) < 1 - theta_eps``, beside the reading
    ``cos(theta_eps) < 1 - eps_theta`` (the equilibrium lies where sigma > 0)."""
    t_eps = theta_epsilon(gamma, eps_theta)
    c = float(np.cos(t_eps))
    return {
        "theta_eps": t_eps,
        "cos_theta_eps": c,
        "as_printed": c < 1.0 - t_eps,
        "with_eps_theta": c < 1.0 - float(eps_theta),
    }
