"""The sensor's random draws: counter-based standard normals, and dropout thresholds.

Step k's sample of a run is a function of the run's key and k alone
(:func:`standard_normals`), so drawing many steps at once gives the samples of
drawing them one by one. A dropout of probability p loses a row where its standard
normal falls below Phi^-1(p) (:func:`dropout_levels`).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from formationkit.errors import FormationError
from formationkit.measurements import measurement_kind

_LOW = np.nextafter(np.float32(-1.0), np.float32(0.0))


def standard_normals(key, steps, size: int):
    """``size`` float32 standard normals for each step of ``steps``: ``(*steps.shape, size)``.

    Counter-based: the Threefry-2x32 hash (Salmon et al. 2011; JAX's own) of
    ``key`` with the 64-bit counters ``(k, j)`` gives two uniform words per
    counter, turned into normals by the inverse error function as
    :func:`jax.random.normal` does. ``key`` is a legacy uint32[2] key
    (:func:`jax.random.PRNGKey`) or a typed threefry key.
    """
    from jax.extend.random import threefry_2x32

    if size == 0:
        return jnp.zeros((*jnp.shape(steps), 0), jnp.float32)
    if jax.dtypes.issubdtype(key.dtype, jax.dtypes.prng_key):
        key = jax.random.key_data(key)
    steps = jnp.asarray(steps).astype(jnp.uint32)
    pairs = (size + 1) // 2
    hi = jnp.broadcast_to(steps[..., None], (*steps.shape, pairs))
    lo = jnp.broadcast_to(jnp.arange(pairs, dtype=jnp.uint32), hi.shape)
    words = threefry_2x32(key, jnp.concatenate([hi.ravel(), lo.ravel()]))
    bits = jnp.concatenate(
        [words[: hi.size].reshape(hi.shape), words[hi.size :].reshape(hi.shape)], axis=-1
    )[..., :size]
    unit = jax.lax.bitcast_convert_type((bits >> 9) | jnp.uint32(0x3F800000), jnp.float32) - 1.0
    u = jnp.maximum(_LOW, unit * (1.0 - _LOW) + _LOW)  # uniform on (-1, 1)
    return np.float32(np.sqrt(2.0)) * jax.lax.erf_inv(u)


def dropout_levels(dropout, kinds) -> dict:
    """Kind -> ``Phi^-1(p)`` for the kinds with a dropout probability ``p > 0``."""
    from statistics import NormalDist

    levels = {}
    for name, p in dict(dropout or {}).items():
        if measurement_kind(name).rows != "station":
            raise FormationError(
                "dropouts are modelled for ranges to stations only", field=f"sensing.dropout.{name}"
            )
        try:
            ok = np.ndim(p) == 0 and bool(0 <= float(p) < 1)
        except (TypeError, ValueError):
            ok = False
        if not ok:
            raise FormationError(
                f"must be a probability in [0, 1), got {p!r}", field=f"sensing.dropout.{name}"
            )
        if name not in kinds:
            raise FormationError(
                f"the sensor does not measure {name}", field=f"sensing.dropout.{name}"
            )
        if float(p) > 0:
            levels[name] = jnp.asarray(NormalDist().inv_cdf(float(p)))
    return levels
