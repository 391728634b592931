"""What is in the world besides the vehicles: stations the sensors range to (thesis ch. 5-6).

Stations are not agents: no law commands them and they sense nothing. A sensor
measures the range from each vehicle to each station (``station_range``,
:class:`formationkit.sensing.Sensor`); the vehicles' laws never see where the
stations are. Stations are fixed, or drift rigidly at a constant velocity
(Remark 5.1.1): ``p_i(t) = p_i(0) + v t``.
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from formationkit.errors import FormationError


class Stations(eqx.Module):
    """Station positions ``p_1..p_M`` at ``t = 0`` and a common drift velocity.

    Parameters
    ----------
    positions:
        ``(M, n)`` with ``n`` 2 or 3, finite.
    velocity:
        ``(n,)`` the rigid drift of Remark 5.1.1 (default zero: fixed stations).

    Raises
    ------
    FormationError
        ``stations`` of the wrong shape or not finite, ``station_velocity`` of
        another dimension or not finite.
    """

    positions: jax.Array
    velocity: jax.Array

    def __init__(self, positions, velocity=None):
        p = np.asarray(positions, dtype=float)
        if p.ndim != 2 or p.shape[1] not in (2, 3) or p.shape[0] < 1:
            raise FormationError(f"stations: expected an (M, 2) or (M, 3) array, got {p.shape}")
        if not np.all(np.isfinite(p)):
            raise FormationError("stations: every coordinate must be finite")
        v = np.zeros(p.shape[1]) if velocity is None else np.asarray(velocity, dtype=float)
        if v.shape != (p.shape[1],) or not np.all(np.isfinite(v)):
            raise FormationError(
                f"station_velocity: expected {p.shape[1]} finite components, got {velocity!r}"
            )
        self.positions = p.copy()  # the caller's array is not aliased
        self.velocity = v.copy()

    @property
    def count(self) -> int:
        """M, the number of stations."""
        return self.positions.shape[0]

    @property
    def dim(self) -> int:
        return self.positions.shape[1]

    def at(self, t):
        """``(M, n)`` positions at time ``t``: ``p_i(0) + v t``."""
        return self.positions + jnp.asarray(t, dtype=self.positions.dtype) * self.velocity

    def ranges(self, t, position):
        """``(N, M)`` ranges ``d_i = ||p_a - p_i(t)||`` from vehicles at ``position`` ``(N, n)``."""
        diff = position[:, None, :] - self.at(t)[None, :, :]
        return jnp.linalg.norm(diff, axis=-1)

    def range_slopes(self, t, position, heading):
        """``(N, M)`` derivatives of the ranges along the headings ``theta_h`` ``(N,)``:
        ``(p_a - p_i)^T [cos theta_h, sin theta_h] / d_i = -cos(theta_hi)`` (6.3), (6.17)."""
        diff = position[:, None, :] - self.at(t)[None, :, :]
        direction = jnp.stack([jnp.cos(heading), jnp.sin(heading)], axis=-1)
        return jnp.einsum("nmk,nk->nm", diff, direction) / jnp.linalg.norm(diff, axis=-1)
