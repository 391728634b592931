"""Observer-based linear tracking law of one channel, eqs. (4.15)-(4.21).

Per channel j (one axis of one agent) with the tracking error ``e_j = p_j - p_j*`` and its
derivatives ``E_j = [e_j, e_j', ..., e_j^(r-1)]`` (4.16), the linearised plant (4.14) is
``e_j^(r) = nu_j - theta_tilde_j^T phi_bar - p_j*^(r)``. The law is

* (4.15) ``nu_j = p_j*^(r) - c^T E_hat_j``, ``c = [c_0, ..., c_{r-1}]`` (ascending), so that
  ``A = A_c - b c^T`` has the characteristic polynomial ``Delta(s) = s^r + c_{r-1} s^{r-1} +
  ... + c_0``;
* (4.19) ``E_hat_j' = A_o E_hat_j + h e_j + b (nu_j - p_j*^(r))``, ``A_o = A_c - h c_c^T``,
  ``c_c = [1, 0, ..., 0]``.

Ordering of h: ``A_o`` is ``A_c`` with ``-h`` in its first column (observer companion form),
whose characteristic polynomial is ``s^r + h[0] s^{r-1} + h[1] s^{r-2} + ... + h[r-1]``. The
thesis's ordering ``h = [h_{r-1}, ..., h_1, h_0]`` (descending) therefore gives exactly
``Delta_h(s) = s^r + h_{r-1} s^{r-1} + ... + h_0``, and this module keeps it: ``h`` is
descending, ``c`` ascending, both as written in section 4.3.2.

With ``E_tilde = E_hat - E`` the error system is (4.21) in the state ``[E; E_tilde]``
(the thesis prints ``[E_tilde; E_hat]``, but its (4.18) is the equation of E)::

    [E; E_tilde]' = A_T [E; E_tilde] + [-b; b] theta_tilde^T phi_bar,
    A_T = [[A, -b c^T], [0, A_o]].

The listing of section 4.5 writes ``nu = p*'' + c_1 e_hat' + c_0 e``; that plus sign is a
misprint (it makes ``A = A_c + b c^T``, unstable for c > 0); (4.15) is implemented.
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from formationkit.errors import FormationError

DEFAULT_OBSERVER_SPEEDUP = 5.0
"""Default observer poles: the controller's poles times this factor (5x faster)."""


def _poly_text(coefficients) -> str:
    """``s^2 + 15 s + 25`` from descending coefficients with leading 1."""
    r = len(coefficients) - 1
    parts = [f"s^{r}"]
    for k, a in enumerate(coefficients[1:], start=1):
        power = r - k
        term = "" if power == 0 else ("s" if power == 1 else f"s^{power}")
        sign = "-" if a < 0 else "+"
        parts.append(f"{sign} {abs(a):.6g}{' ' + term if term else ''}")
    return " ".join(parts)


def _gain(values, name: str, r: int | None = None) -> np.ndarray:
    try:
        arr = np.asarray(values, dtype=float)
    except (TypeError, ValueError):
        raise FormationError(
            f"expected a 1-D array of numbers, got {values!r}", field=name
        ) from None
    if arr.ndim != 1 or arr.size < 1:
        raise FormationError(
            f"expected a 1-D array of r >= 1 gains, got shape {arr.shape}", field=name
        )
    if r is not None and arr.size != r:
        raise FormationError(f"expected {r} gains (order r = {r}), got {arr.size}", field=name)
    if not np.all(np.isfinite(arr)):
        raise FormationError(f"every gain must be finite, got {arr.tolist()}", field=name)
    return arr


def _poles(values, name: str, checked: bool = False) -> np.ndarray:
    """The real coefficients of the monic polynomial with roots ``values`` (descending);
    unless ``checked``, refused unless the roots are finite, Re < 0, in conjugate pairs."""
    try:
        arr = np.atleast_1d(np.asarray(values, dtype=complex))
    except (TypeError, ValueError):
        raise FormationError(f"expected a list of poles, got {values!r}", field=name) from None
    if not checked and (arr.ndim != 1 or arr.size < 1 or not np.all(np.isfinite(arr))):
        raise FormationError(
            f"expected a non-empty list of finite poles, got {values!r}", field=name
        )
    if not checked and not np.all(arr.real < 0):
        raise FormationError(f"every pole must have Re < 0, got {arr.tolist()}", field=name)
    coefficients = np.poly(arr)
    if not checked and np.max(np.abs(coefficients.imag)) > 1e-9 * np.max(np.abs(coefficients)):
        raise FormationError(
            f"complex poles must come in conjugate pairs, got {values!r}", field=name
        )
    return coefficients.real


def controller_gain_from_poles(poles) -> np.ndarray:
    """``c = [c_0, ..., c_{r-1}]`` of (4.15) whose ``Delta(s)`` has the given roots."""
    return _poles(poles, "controller_poles")[1:][::-1].copy()


def observer_gain_from_poles(poles) -> np.ndarray:
    """``h = [h_{r-1}, ..., h_0]`` of (4.19) (thesis order) whose ``Delta_h(s)`` has these roots."""
    return _poles(poles, "observer_poles")[1:].copy()


def _delta(c) -> np.ndarray:
    """The descending coefficients of ``Delta(s) = s^r + c_{r-1} s^{r-1} + ... + c_0``."""
    return np.concatenate([[1.0], np.asarray(c, dtype=float)[::-1]])


def controller_poles(c) -> np.ndarray:
    """The roots of ``Delta(s) = s^r + c_{r-1} s^{r-1} + ... + c_0`` of (4.15)."""
    return np.roots(_delta(c))


def not_hurwitz(name: str, descending, equation: str) -> str | None:
    """Why the monic polynomial ``name`` with ``descending`` coefficients is not Hurwitz (its
    rightmost root), or ``None`` when every root has Re < 0."""
    roots = np.roots(descending)
    if np.all(roots.real < 0):
        return None
    worst = roots[np.argmax(roots.real)]
    return f"{name} = {_poly_text(descending)} is not Hurwitz (root {worst:.6g}) (eq. {equation})"


def hurwitz_gain(c):
    """``c`` as it is if ``Delta(s)`` of (4.15) is Hurwitz, else ValueError saying why: the
    check of :class:`TrackingObserver`'s ``c``, as a pydantic validator for a law's ``Params``."""
    why = not_hurwitz("Delta(s)", _delta(c), "(4.15)")
    if why:
        raise ValueError(why)
    return c


def companion(r: int) -> np.ndarray:
    """The shift matrix ``A_c`` of (4.17)."""
    return np.eye(r, k=1)


class TrackingObserver(eqx.Module):
    """Linear law (4.15) with the Luenberger observer (4.19), all channels at once.

    Parameters
    ----------
    c:
        ``[c_0, ..., c_{r-1}]`` with ``Delta(s) = s^r + c_{r-1} s^{r-1} + ... + c_0`` Hurwitz.
    h:
        ``[h_{r-1}, ..., h_0]`` (the thesis's order) with ``Delta_h(s) = s^r + h_{r-1} s^{r-1}
        + ... + h_0`` Hurwitz. Default: the controller's poles times
        :data:`DEFAULT_OBSERVER_SPEEDUP` (= 5).
    allow_slow_observer:
        The thesis asks for observer poles faster than the controller's. By default a
        ``h`` whose slowest pole is not faster (max Re of the roots of ``Delta_h`` >= max Re
        of the roots of ``Delta``) is a :class:`FormationError`; ``True`` accepts it.
    checked:
        The caller has checked ``c`` and ``h`` (a law whose ``Params`` check ``c`` with
        :func:`hurwitz_gain` and take observer poles faster than the controller's): they
        are not checked again.

    Raises
    ------
    FormationError
        On ``c`` or ``h``: not a 1-D array of finite gains (``h`` of r of them), not
        Hurwitz, or observer poles not faster than the controller's.

    Notes
    -----
    Arrays are vectorised over leading axes: ``E_hat`` is ``(..., r)`` (e.g. ``(N, m, r)``),
    ``e``, ``nu`` and ``p_star_r`` are ``(...)``.
    """

    c: jax.Array
    h: jax.Array
    order: int = eqx.field(static=True)

    def __init__(self, c, h=None, *, allow_slow_observer: bool = False, checked: bool = False):
        c = np.asarray(c, dtype=float) if checked else _gain(c, "c")
        roots_c = controller_poles(c)
        if not checked:
            why = not_hurwitz("Delta(s)", _delta(c), "(4.15)")
            if why:
                raise FormationError(why, field="c")
        if h is None:
            h = _poles(DEFAULT_OBSERVER_SPEEDUP * roots_c, "observer_poles", checked)[1:].copy()
        h = np.asarray(h, dtype=float) if checked else _gain(h, "h", c.size)
        if not checked:
            delta_h = np.concatenate([[1.0], h])
            why = not_hurwitz("Delta_h(s)", delta_h, "(4.19)")
            if why:
                raise FormationError(why, field="h")
            slow_h, slow_c = float(np.max(np.roots(delta_h).real)), float(np.max(roots_c.real))
            if slow_h >= slow_c and not allow_slow_observer:
                raise FormationError(
                    f"observer poles are not faster than the controller's: max Re = "
                    f"{slow_h:.6g} >= {slow_c:.6g} (eq. (4.19)); pass allow_slow_observer=True "
                    "to accept",
                    field="h",
                )
        self.c = jnp.asarray(c)
        self.h = jnp.asarray(h)
        self.order = int(c.size)

    @classmethod
    def from_poles(
        cls, controller_poles, observer_poles=None, *, checked: bool = False, **kwargs
    ) -> TrackingObserver:
        """Gains from the roots of ``Delta`` and ``Delta_h`` (default observer: 5x the poles);
        ``checked``: the caller has checked the poles (Re < 0, in conjugate pairs, as many
        of each, the observer's faster), and the gains are not checked again."""
        c = _poles(controller_poles, "controller_poles", checked)[1:][::-1].copy()
        if observer_poles is None:
            observer_poles = DEFAULT_OBSERVER_SPEEDUP * np.atleast_1d(controller_poles)
        h = _poles(observer_poles, "observer_poles", checked)[1:].copy()
        if not checked and h.size != c.size:
            raise FormationError(
                f"expected {c.size} poles (order r = {c.size}), got {h.size}",
                field="observer_poles",
            )
        return cls(c, h, checked=checked, **kwargs)

    def nu(self, E_hat, p_star_r):
        """Linear tracking input ``nu`` of (4.15)."""
        return p_star_r - E_hat @ self.c  # eq. (4.15)

    def rate(self, E_hat, e, nu, p_star_r):
        """``E_hat'`` of the Luenberger observer (4.19)."""
        shifted = jnp.concatenate(
            [E_hat[..., 1:], jnp.zeros_like(E_hat[..., :1])], axis=-1
        )  # A_c E_hat
        last = jnp.zeros(self.order).at[-1].set(1.0)  # b
        ao_e = shifted - self.h * E_hat[..., :1]  # A_o E_hat = A_c E_hat - h c_c^T E_hat
        return ao_e + self.h * e[..., None] + last * (nu - p_star_r)[..., None]  # eq. (4.19)

    def matrices(self) -> dict[str, np.ndarray]:
        """``A_c``, ``b``, ``A = A_c - b c^T``, ``A_o = A_c - h c_c^T`` and ``A_T`` of (4.21)."""
        r = self.order
        c, h = np.asarray(self.c), np.asarray(self.h)
        a_c, b, c_c = companion(r), np.eye(r)[:, -1], np.eye(r)[:, 0]
        a = a_c - np.outer(b, c)
        a_o = a_c - np.outer(h, c_c)
        a_t = np.block([[a, -np.outer(b, c)], [np.zeros((r, r)), a_o]])  # eq. (4.21)
        return {"A_c": a_c, "b": b, "A": a, "A_o": a_o, "A_T": a_t}

    def poles(self) -> tuple[np.ndarray, np.ndarray]:
        """Roots of ``Delta`` (controller) and ``Delta_h`` (observer)."""
        return controller_poles(self.c), np.roots(np.concatenate([[1.0], np.asarray(self.h)]))


__all__ = [
    "DEFAULT_OBSERVER_SPEEDUP",
    "TrackingObserver",
    "companion",
    "controller_gain_from_poles",
    "controller_poles",
    "hurwitz_gain",
    "not_hurwitz",
    "observer_gain_from_poles",
]
