"""Stable low-pass filters and the filtered parametric model, thesis eqs. (4.7)-(4.8).

The filter ``F(s) = lambda^r / (s + lambda)^r`` (unit DC gain) is realised as
``r`` cascaded first-order sections

    x_1' = lambda (w - x_1),   x_k' = lambda (x_{k-1} - x_k),  k = 2..r,

so ``x_k = (lambda / (s + lambda))^k [w]`` and ``F[w] = x_r``. Writing
``x_0 = w``, every section obeys ``s x_k = lambda (x_{k-1} - x_k)`` exactly, so
for ``0 <= k <= r``

    s^k F[w] = lambda^k  sum_{i=0}^{k} C(k, i) (-1)^i  x_{r-k+i}

from the states and the input alone (no numerical differentiation).
"""

from __future__ import annotations

from math import comb

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from formationkit.errors import FormationError


class LowPassFilter(eqx.Module):
    """The filter ``lambda^r / (s + lambda)^r`` of eqs. (4.7)-(4.8), as r first-order sections.

    Works on a signal ``w`` of any shape; the state has shape ``w.shape + (r,)``
    (section k on the trailing axis, the output is the last section).

    Parameters
    ----------
    order:
        ``r >= 1`` (static).
    bandwidth:
        ``lambda > 0`` (the thesis's lambda_filt; an array leaf, so it can be vmapped).
    checked:
        The caller has checked ``bandwidth`` (a law's ``Params`` or a localiser's settings
        do): it is not checked again.

    Raises
    ------
    FormationError
        ``filter.order`` not an integer >= 1, or ``filter.bandwidth`` not finite and > 0.
    """

    bandwidth: jax.Array
    order: int = eqx.field(static=True)

    def __init__(self, order: int, bandwidth, *, checked: bool = False):
        if isinstance(order, bool) or not isinstance(order, (int, np.integer)) or order < 1:
            raise FormationError(f"must be an integer >= 1, got {order!r}", field="filter.order")
        lam = np.asarray(bandwidth, dtype=float)
        if not checked and (lam.shape != () or not np.isfinite(lam) or lam <= 0):
            raise FormationError(
                f"must be a finite scalar > 0, got {bandwidth!r}",
                field="filter.bandwidth",
            )
        self.order = int(order)
        self.bandwidth = lam.copy()

    def init(self, w0=None, shape=()):
        """Initial state: at rest on ``w0`` (every section equal to ``w0``), or zeros of ``shape``.

        Starting at rest on a constant ``w0`` makes ``F[w] = w0`` and ``s^k F[w] = 0``
        for a signal that stays at ``w0``; zeros is the thesis's implicit choice.
        """
        if w0 is None:
            return jnp.zeros(tuple(shape) + (self.order,), dtype=jnp.float64)
        w0 = jnp.asarray(w0, dtype=jnp.float64)
        return jnp.broadcast_to(w0[..., None], w0.shape + (self.order,))

    def _chain(self, state, w):
        """``[x_0 = w, x_1, ..., x_r]`` on the trailing axis."""
        w = jnp.broadcast_to(jnp.asarray(w, dtype=state.dtype), state.shape[:-1])
        return jnp.concatenate([w[..., None], state], axis=-1)

    def rate(self, state, w):
        """d(state)/dt for input ``w``: ``x_k' = lambda (x_{k-1} - x_k)``."""
        chain = self._chain(state, w)
        return self.bandwidth * (chain[..., :-1] - chain[..., 1:])

    def output(self, state):
        """``F[w] = x_r``."""
        return state[..., -1]

    def derivative_output(self, state, w, k: int):
        """``s^k F[w]`` for ``0 <= k <= r`` (static ``k``), exact from the states and ``w``.

        ``s^r F[w] = lambda^r s^r / (s + lambda)^r [w]`` is the thesis's z of (4.8).
        """
        if not 0 <= k <= self.order:
            raise FormationError(f"k: must be in 0..{self.order}, got {k}")
        chain = self._chain(state, w)
        r = self.order
        coeff = jnp.array([comb(k, i) * (-1.0) ** i for i in range(k + 1)])
        window = chain[..., r - k :]  # x_{r-k}, ..., x_r
        return self.bandwidth**k * jnp.sum(coeff * window, axis=-1)

    def washout(self, state, w):
        """``s^r / (s + lambda)^r [w] = s^r F[w] / lambda^r`` from the states and ``w``.

        For ``r = 1`` and ``lambda = alpha``: ``w - x_1``, the thesis's
        ``zeta' = -alpha zeta + w`` of (5.12), (5.13), (5.20), (5.23) with ``x_1 = alpha zeta``.
        """
        return self.derivative_output(state, w, self.order) / self.bandwidth**self.order


def regressor_signal(u):
    """``phi_bar = [1, u^T]^T``, the unfiltered regressor of (4.13), ``(..., m+1)``."""
    u = jnp.asarray(u, dtype=jnp.float64)
    return jnp.concatenate([jnp.ones(u.shape[:-1] + (1,), dtype=u.dtype), u], axis=-1)


def parametric_model(filt: LowPassFilter, p_state, p, phi_state):
    """The filtered parametric model ``z_j = theta_j*^T phi`` of eqs. (4.7)-(4.8).

    Parameters
    ----------
    filt:
        The filter ``F = lambda^r / (s + lambda)^r``, ``r`` the relative degree.
    p_state:
        ``F``'s state driven by the output ``p``, ``(..., m, r)``
        (its rate is ``filt.rate(p_state, p)``).
    p:
        The output ``p`` now, ``(..., m)``.
    phi_state:
        ``F``'s state driven by ``regressor_signal(u)`` (shape ``(..., m+1, r)``).

    Returns
    -------
    (z, phi)
        ``z = s^r F[p]`` (``(..., m)``) and ``phi = F[[1, u^T]^T]`` (``(..., m+1)``).
        With both filters started at zero and ``p(0) = p'(0) = ... = p^{(r-1)}(0) = 0``
        the identity ``z = theta*^T phi`` is exact; otherwise it holds up to a
        transient ``sum_k c_k t^k exp(-lambda t)``, ``k < r``, from the initial conditions.
    """
    z = filt.derivative_output(
        p_state, p, filt.order
    )  # eq. (4.8): z_j = lambda^r s^r/(s+lambda)^r [p_j]
    phi = filt.output(phi_state)  # eq. (4.8): phi = F[[1, u^T]^T]
    return z, phi
