"""The phi-functions of exponential time differencing and the weights of an ETDRK4 step
(Cox and Matthews 2002) on the eigenvalues of a law's stiff linear part
(:mod:`formationkit.sim.exponential`)."""

from __future__ import annotations

from itertools import accumulate
from math import factorial

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

_TERMS = 18
"""Taylor terms of the phi-functions for |z| < 1 (remainder below 1e-16)."""


def phi_functions(z, order: int = 3):
    """``[phi_0(z), ..., phi_order(z)]`` elementwise: ``phi_0 = exp``,
    ``phi_{k+1}(z) = (phi_k(z) - 1/k!) / z``.

    For |z| < 1, ``phi_order`` is its Taylor series ``sum_j z^j / (j + order)!`` in Horner form
    and the lower ones follow down from it by ``phi_k = 1/k! + z phi_{k+1}``, which multiplies
    the error by |z| < 1; elsewhere the recurrence above runs up from ``exp(z)``."""
    small = jnp.abs(z) < 1.0
    zs = jnp.where(small, z, 0.0)
    zb = jnp.where(small, 1.0, z)
    series = jnp.full_like(zs, 1.0 / factorial(order + _TERMS - 1))
    for j in reversed(range(_TERMS - 1)):
        series = series * zs + 1.0 / factorial(order + j)
    taylor = [series]  # phi_order, then down to phi_0
    for k in reversed(range(order)):
        taylor.append(zs * taylor[-1] + 1.0 / factorial(k))
    taylor.reverse()
    out, big = [], jnp.exp(zb)
    for k in range(order + 1):
        if k > 0:
            big = (big - 1.0 / factorial(k - 1)) / zb
        out.append(jnp.where(small, taylor[k], big))
    return out


_COMBINATIONS = (
    # (name, of the half step or the whole, the scalar weight (L -> 0), ((c_k, k), ...)):
    # the weight is sum c_k phi_k(z) of z = -h lambda / 2 or -h lambda (Cox-Matthews)
    ("E2", "half", 1.0, ((1.0, 0),)),  # exp(h L / 2)
    ("half", "half", 0.5, ((0.5, 1),)),  # (h / 2) phi_1(h L / 2), over h
    ("whole", "half", 1.0, ((1.0, 1),)),
    ("minus_half", "half", -0.5, ((-0.5, 1),)),
    ("E", "whole", 1.0, ((1.0, 0),)),  # exp(h L)
    ("b1", "whole", 1 / 6, ((1.0, 1), (-3.0, 2), (4.0, 3))),
    ("b23", "whole", 1 / 3, ((2.0, 2), (-4.0, 3))),
    ("b4", "whole", 1 / 6, ((-1.0, 2), (4.0, 3))),
)
"""The weights of an ETDRK4 step as combinations of the phi-functions (:func:`weights_of_step`)."""

_COMBINATION_MATRIX = np.array(
    [[dict((k, c) for c, k in combo).get(order, 0.0) for *_, combo in _COMBINATIONS]
     for order in range(4)]
)  # fmt: skip
"""``(orders, combinations)``: the c_k of each of :data:`_COMBINATIONS` by the order k."""


class Weight(eqx.Module):
    """One weight of an ETDRK4 step: a scalar for the leaves outside the linear
    part, its value on the eigenvalues of A ``(V, n)`` and on the follow rate kappa."""

    scalar: float
    on_A: jax.Array
    on_kappa: jax.Array


def weights_of_step(h, lam, kappa) -> dict[str, Weight]:
    """The :data:`_COMBINATIONS` of a step of ``h``: their values on the eigenvalues ``lam``
    of A and on kappa, by name.

    :func:`phi_functions` is called once, on ``-h lam / 2``, ``-h lam``, ``-h kappa / 2``
    and ``-h kappa`` side by side, and every combination comes from one matrix product of
    its four orders with :data:`_COMBINATION_MATRIX`. The product also keeps XLA from
    fusing the series of :func:`phi_functions` into each combination that reads it, where it
    would be evaluated again (a dozen times a step on the CPU)."""
    parts = [jnp.asarray(p) for p in (-0.5 * h * lam, -h * lam, -0.5 * h * kappa, -h * kappa)]
    flat = jnp.concatenate([jnp.ravel(p) for p in parts])
    combined = jnp.stack(phi_functions(flat), -1) @ _COMBINATION_MATRIX  # (F, combinations)
    ends = list(accumulate(p.size for p in parts))[:-1]
    split = jnp.split(combined, ends)
    pieces = [c.reshape(p.shape + (-1,)) for c, p in zip(split, parts, strict=True)]
    out = {}
    for j, (name, step, scalar, _) in enumerate(_COMBINATIONS):
        on_A, on_kappa = (pieces[0], pieces[2]) if step == "half" else (pieces[1], pieces[3])
        out[name] = Weight(scalar, on_A[..., j], on_kappa[..., j])
    return out
