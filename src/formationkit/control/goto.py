"""Pieces of the go-to laws of thesis sections 3.3.3 and 3.6.2: (3.6)-(3.7) and (3.35)-(3.39).

The hierarchical law (3.6) (:mod:`formationkit.control.hierarchical`) and the
speed-profile laws (3.37), (3.39) (:mod:`formationkit.control.speed_profile`)
drive each agent at a bounded speed towards a point, switched off near it by
gamma of (3.7). This module holds what they share and the geometry of the
hierarchical law's ordinary followers:

* :func:`switching_gamma`, the switch (3.7), and :func:`safe_unit`, a unit vector
  that stays differentiable at 0;
* :func:`circle_target`, the closest intersection of an ordinary follower's two
  circles (thesis Fig. 2.1), and :func:`check_circles_meet` at t = 0;
* :func:`leader_targets`, the leader's waypoints then its final point, and
  :class:`GoalReference`, the final point as what the loop records the leader's
  ``tracking_error`` against.
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from formationkit.control.setup import FormationSpec, LeaderMotion
from formationkit.errors import FormationError


def switching_gamma(r, eps_f):
    """Switch gamma of eq. (3.7): 0 below eps_f, (r - eps_f)/eps_f to 2 eps_f, 1 above."""
    return jnp.clip((r - eps_f) / eps_f, 0.0, 1.0)  # eq. (3.7)


def safe_unit(v):
    """``(v / ||v||, ||v||)`` along the last axis; the unit vector is 0 (finite jacfwd) at v = 0."""
    n2 = jnp.sum(v * v, axis=-1)
    nonzero = n2 > 0
    norm = jnp.where(nonzero, jnp.sqrt(jnp.where(nonzero, n2, 1.0)), 0.0)
    unit = jnp.where(nonzero[..., None], v / jnp.where(nonzero, norm, 1.0)[..., None], 0.0)
    return unit, norm


def circle_target(c1, r1, c2, r2):
    """Closest intersection to the origin of the circles (c1, r1) and (c2, r2) (thesis Fig. 2.1).

    Vectorised jnp version for an ordinary follower sitting at the origin of
    its own frame: ``c_k = p_jk - p_i = -r_ijk`` are its leaders seen from it
    and ``r_k = d_ijk*``. With ``d = ||c2 - c1||`` and ``u = (c2 - c1)/d`` the
    chord lies at ``a = (d^2 + r1^2 - r2^2) / (2d)`` from c1 along u, with
    half-length ``h = sqrt(r1^2 - a^2)``; of ``c1 + a u +- h u_perp`` the one
    nearer the origin is returned.

    When the circles do not meet (``h^2 <= 0``) the point ``c1 + a u`` is
    returned: where the radical axis of the two circles crosses the line
    through the leaders, the point on that line with equal circle power, so
    the law stays finite and heads for the nearest "compromise" until the
    circles meet again. If the leaders coincide it is c1.

    Returns
    -------
    (point, meets):
        ``(..., 2)`` target relative to the agent and a boolean mask ``(...)``.
    """
    u, d = safe_unit(c2 - c1)
    safe_d = jnp.where(d > 0, d, 1.0)
    a = jnp.where(d > 0, (d * d + r1 * r1 - r2 * r2) / (2.0 * safe_d), 0.0)
    h2 = r1 * r1 - a * a
    meets = (h2 > 0) & (d > 0)
    h = jnp.where(meets, jnp.sqrt(jnp.where(meets, h2, 1.0)), 0.0)
    base = c1 + a[..., None] * u
    perp = jnp.stack([-u[..., 1], u[..., 0]], axis=-1)
    side = jnp.where(jnp.sum(base * perp, axis=-1) > 0, -1.0, 1.0)  # the point nearer the agent
    return base + (side * h)[..., None] * perp, meets


def check_circles_meet(spec: FormationSpec, roles, positions) -> None:
    """FormationError on ``initial.positions`` naming the first ordinary follower whose
    leaders' circles miss at t = 0."""
    p = np.asarray(positions, dtype=float)
    for agent in roles.order:
        if agent not in roles.ordinary:
            continue
        j, k = roles.ordinary[agent]
        r1, r2 = (float(np.linalg.norm(spec.relative(agent, m))) for m in (j, k))
        gap = float(np.linalg.norm(p[j - 1] - p[k - 1]))
        tol = 1e-12 * max(r1, r2, gap)
        if gap > r1 + r2 + tol or gap < abs(r1 - r2) - tol:
            raise FormationError(
                f"agent {agent}'s leaders' circles do not meet at t = 0 "
                f"(d_{agent},{j}* = {r1:.6g}, d_{agent},{k}* = {r2:.6g}, "
                f"|p{j} - p{k}| = {gap:.6g})",
                field="initial.positions",
            )


def leader_targets(motion: LeaderMotion, goal_time: float | None) -> np.ndarray:
    """The leader's waypoints then its final point, ``(K, dim)``.

    FormationError on ``reference.final_point`` when the motion has no final point and
    no ``goal_time`` is given.
    """
    if motion.final_point is None and goal_time is None:
        raise FormationError(
            "a go-to law needs a final point (or law.goal_time)", field="reference.final_point"
        )
    goal = motion.goal(0.0 if goal_time is None else goal_time)
    return np.stack([*(np.asarray(w, dtype=float) for w in motion.waypoints), goal])


class GoalReference(eqx.Module):
    """p*(t), ``(N, dim)``, the leader's final point in its row: tracking_error = ||p_1 - p_1f||.

    ``leader`` is 1-based.
    """

    goal: jax.Array
    leader: int = eqx.field(static=True)
    n_agents: int = eqx.field(static=True)

    def __call__(self, t):
        return jnp.zeros((self.n_agents, self.goal.shape[-1])).at[self.leader - 1].set(self.goal)
