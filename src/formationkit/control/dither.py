"""The dither of the adaptive station-keeping law: sigma_a' = H(t) sigma_a (5.35) and its gain f.

* :class:`DitherMatrix`: ``H = hJ`` in 2D (5.37); in 3D the switching ``H(t)`` of
  (5.38)-(5.39), which turns sigma_a about the x axis (``H_1``) for ``pi/|h_1|``,
  then about the z axis (``H_2``) for ``pi/|h_2|``, with smooth ramps ``g`` of
  length ``rho`` between them. Both are skew-symmetric (Assumption 5.4.2 ii), so
  ``||sigma_a(t)|| = ||sigma_a(0)||`` (Lemma 5.4.2 i) and
  ``||sigma_a'|| <= max|h| ||sigma_a(0)||`` (the sigma_bar_a of Lemma 5.4.2 ii).
* :class:`DitherGain`: ``f`` of (5.34), an expression of ``x`` checked against
  Assumption 5.4.1 (``f(0) = 0``, ``f(x) <= x``, increasing, bounded). The thesis
  names none; formationkit's default is ``tanh(x)``.
"""

from __future__ import annotations

import functools
import math

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from formationkit.errors import FormationError, ScenarioError

J = np.array([[0.0, 1.0], [-1.0, 0.0]])
"""The rotation generator J of (5.37) and of H_1, H_2 in (5.38)."""


def ramp(s):
    """``g`` under (5.39): 0 for s < 0, (1 - cos(pi s)) / 2 on [0, 1], 1 for s > 1."""
    s = jnp.clip(s, 0.0, 1.0)
    return 0.5 * (1.0 - jnp.cos(jnp.pi * s))


def check_rates(h):
    """``h`` as it is if its rates (one, or the pair ``[h1, h2]``) are finite and nonzero
    (5.37)-(5.38), else ValueError naming them: the check of :class:`DitherMatrix`'s ``h``,
    as a pydantic validator for a law's ``Params``."""
    hs = np.atleast_1d(np.asarray(h, dtype=float))
    if not np.all(np.isfinite(hs)) or np.any(hs == 0):
        raise ValueError(f"must be finite and nonzero (5.37), got {[float(v) for v in hs]}")
    return h


class DitherMatrix(eqx.Module):
    """``H(t)`` of (5.37) (2D, constant ``hJ``) or (5.38)-(5.39) (3D, switching).

    Parameters
    ----------
    dim:
        2 or 3.
    h:
        2D: the nonzero scalar h of ``H = hJ``. 3D: the pair ``(h_1, h_2)``.
    rho:
        3D only: the ramp length ``rho > 0`` of (5.39) (default 0.1).
    checked:
        The caller has checked ``h`` (:func:`check_rates`) and ``rho`` (a law's ``Params``
        do): only whether ``h`` fits ``dim`` is checked.

    Raises
    ------
    FormationError
        ``law.h`` zero or not finite, a 2D scenario with a pair or a 3D one with
        a scalar, ``law.rho <= 0``.
    """

    h: jax.Array
    rho: jax.Array
    dim: int = eqx.field(static=True)

    def __init__(self, dim: int, h, rho=0.1, *, checked: bool = False):
        hs = np.atleast_1d(np.asarray(h, dtype=float))
        shown = [float(v) for v in hs]
        if dim == 2 and hs.shape != (1,):
            raise FormationError(
                f"a 2D scenario takes one scalar h (H = hJ, (5.37)), got {shown}",
                field="law.h",
            )
        if dim == 3 and hs.shape != (2,):
            raise FormationError(
                f"a 3D scenario needs the pair [h1, h2] of the switching H(t) (5.38), got {shown}",
                field="law.h",
            )
        if dim not in (2, 3):
            raise FormationError(f"dim: must be 2 or 3, got {dim}")
        r = float(rho)
        if not checked:
            try:
                check_rates(hs)
            except ValueError as err:
                raise FormationError(str(err), field="law.h") from None
            if not math.isfinite(r) or r <= 0:
                raise FormationError(f"must be > 0, got {rho!r}", field="law.rho")
        self.dim = int(dim)
        self.h = np.array(hs, dtype=float)
        self.rho = np.asarray(r)

    @property
    def period(self):
        """``T_1``: ``pi/|h|`` in 2D (Lemma 5.4.1), ``4 rho + pi/|h_1| + pi/|h_2|`` (5.39) in 3D."""
        if self.dim == 2:
            return jnp.pi / jnp.abs(self.h[0])
        return 4 * self.rho + jnp.pi / jnp.abs(self.h[0]) + jnp.pi / jnp.abs(self.h[1])

    def __call__(self, t):
        """``H(t)``, ``(n, n)``: ``hJ`` (5.37), or the switching matrix of (5.38)-(5.39)."""
        if self.dim == 2:
            return self.h[0] * jnp.asarray(J)  # eq. (5.37): H = hJ
        h1, h2, rho = self.h[0], self.h[1], self.rho
        t1 = self.period
        r = jnp.mod(t, t1)  # r_T1(t) = t - K_T1(t) T1
        b1 = rho
        b2 = rho + jnp.pi / jnp.abs(h1)
        b3 = 2 * rho + jnp.pi / jnp.abs(h1)
        b4 = 3 * rho + jnp.pi / jnp.abs(h1)
        b5 = b4 + jnp.pi / jnp.abs(h2)
        # eq. (5.38): the weight of H_1 and of H_2 over one period
        w1 = jnp.select(
            [r <= b1, r <= b2, r <= b3], [ramp(r / rho), 1.0, 1.0 - ramp((r - b2) / rho)], 0.0
        )
        w2 = jnp.select(
            [r <= b3, r <= b4, r <= b5],
            [0.0, ramp((r - b3) / rho), 1.0],
            1.0 - ramp((r - b5) / rho),
        )
        H1 = jnp.zeros((3, 3)).at[1:, 1:].set(h1 * jnp.asarray(J))  # H_1 = diag(0, h_1 J)
        H2 = jnp.zeros((3, 3)).at[:2, :2].set(h2 * jnp.asarray(J))  # H_2 = diag(h_2 J, 0)
        return w1 * H1 + w2 * H2

    def bound(self, sigma_norm):
        """``sigma_bar_a = max|h| ||sigma_a(0)||``, the bound of Lemma 5.4.2 (ii)."""
        return jnp.max(jnp.abs(self.h)) * sigma_norm


DEFAULT_GAIN = "tanh(x)"
"""formationkit's f of (5.34): the thesis names none; tanh meets Assumption 5.4.1."""


class DitherGain(eqx.Module):
    """``f`` of (5.34) from an expression of ``x``, checked against Assumption 5.4.1.

    The check samples ``x`` at 0 and on ``[1e-6, 1e6]`` (400 points, log-spaced):
    ``f(0) = 0``; ``f(x) <= x``; ``f`` strictly increasing up to ``x = 1`` and
    not decreasing beyond (a bounded f saturates in floating point);
    bounded, read as ``f(1e6) - f(1e3) <= 0.01 max(1, f(1e3))`` (``tanh``,
    ``x/(1+x)`` and ``atan`` pass, ``log(1+x)`` does not); finite everywhere.
    ``checked=True``: the caller has checked ``text`` (a law's ``Params`` do, with
    :func:`check_gain_text`), and it is only parsed.

    Raises
    ------
    ScenarioError
        ``law.dither`` not a valid expression of ``x``, or failing the check at a
        sample, naming it.
    """

    expression: object
    text: str = eqx.field(static=True)

    def __init__(
        self, text: str = DEFAULT_GAIN, field: str = "law.dither", *, checked: bool = False
    ):
        parse = _gain_expression if isinstance(text, str) else _gain_expression.__wrapped__
        expr = parse(text, field)
        if not checked:
            why = _gain_breaks_assumption_5_4_1(text, expr)
            if why:
                raise ScenarioError(f"f = {text!r} breaks Assumption 5.4.1: {why}", field=field)
        self.expression = expr
        self.text = text

    def __call__(self, x):
        return self.expression(x)


@functools.lru_cache(maxsize=256)
def _gain_expression(text: str, field: str):
    """``f`` parsed from ``text`` (:func:`formationkit.references.parse_expression` of ``x``),
    once per text: a sweep builds one law thousands of times, and an expression is immutable.
    A text that is not a string goes to the parser uncached (``__wrapped__``), which refuses it."""
    from formationkit.references import parse_expression

    return parse_expression(text, field=field, variables=("x",))


_CHECKED_GAINS: dict[str, str | None] = {}
"""Texts of ``f`` already checked, with why they break Assumption 5.4.1 (``None``: they meet
it); a sweep validates the same law thousands of times."""


def _gain_breaks_assumption_5_4_1(text: str, expr) -> str | None:
    """:func:`_breaks_assumption_5_4_1` of ``expr``, parsed from ``text``, once per text."""
    if text not in _CHECKED_GAINS:
        _CHECKED_GAINS[text] = _breaks_assumption_5_4_1(expr)
    return _CHECKED_GAINS[text]


def _breaks_assumption_5_4_1(expr) -> str | None:
    """Why ``f = expr`` breaks Assumption 5.4.1 at a sample (see :class:`DitherGain`), or
    ``None``."""
    xs = np.concatenate([[0.0], np.logspace(-6, 6, 400)])
    with jax.ensure_compile_time_eval():
        fx = np.asarray(jax.vmap(expr)(jnp.asarray(xs)), dtype=float)
    if not np.all(np.isfinite(fx)):
        k = int(np.flatnonzero(~np.isfinite(fx))[0])
        return f"f({xs[k]:.3g}) is not finite"
    if abs(fx[0]) > 1e-12:
        return f"f(0) = {fx[0]:.6g}, must be 0"
    above = fx[1:] > xs[1:] * (1 + 1e-9)
    if np.any(above):
        k = int(np.flatnonzero(above)[0]) + 1
        return f"f({xs[k]:.3g}) = {fx[k]:.6g} > x"
    steps = np.diff(fx)
    early = xs[1:] <= 1.0
    if np.any(steps[early] <= 0) or np.any(steps < 0):
        k = int(np.flatnonzero((steps <= 0) & early | (steps < 0))[0])
        return f"not increasing between x = {xs[k]:.3g} and {xs[k + 1]:.3g}"
    f3 = float(np.interp(1e3, xs, fx))
    if fx[-1] - f3 > 0.01 * max(1.0, f3):
        return f"not bounded: f(1e3) = {f3:.6g}, f(1e6) = {fx[-1]:.6g}"
    return None


def check_gain_text(text: str) -> str:
    """``text`` as it is if it is an ``f`` of ``x`` meeting Assumption 5.4.1, else ValueError
    saying why: the check of :class:`DitherGain`, as a pydantic validator for a law's
    ``Params``."""
    try:
        DitherGain(text)
    except FormationError as err:
        raise ValueError(err.detail) from None
    return text
