"""Stability margins of the regulation law (3.24)-(3.27) under measurement delay and sampling.

Thesis section 3.5: on an acyclic MPF the lumped state zeta (3.12) obeys
zeta' = B u (3.19)-(3.20); the law u = K zeta (3.24) with K of (3.25) and gains
k_i > 0 (3.26) closes the loop zeta' = BK zeta (3.27), lower block triangular with
eigenvalues -k_i, each ``dim`` times. The thesis proves exponential stability for
ideal, continuous, instantaneous feedback only; this module gives the linear theory of
how far that survives two deployment effects, for a loop x' = A x (A = BK in zeta
coordinates, or the Jacobian of the implemented loop in position coordinates, similar to
it):

* a constant delay tau on every measurement, x'(t) = A x(t - tau) (the reference
  p_1*(t) is exogenous: it only forces the loop and does not change its stability),
  :func:`delay_margin`;
* sampled-data feedback with period T and zero-order hold, :func:`sampling_margin`.

:func:`bisect_margin` and :func:`growth_rate` / :func:`is_stable_run` are the
measurement side: the largest stable value of a parameter from a simulated
stability test.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import jax
import jax.numpy as jnp
import numpy as np
import scipy.linalg
import scipy.optimize

from formationkit.errors import FormationError

__all__ = [
    "bisect_margin",
    "delay_margin",
    "growth_rate",
    "is_stable_run",
    "position_jacobian",
    "regulation_closed_loop",
    "sampled_closed_loop",
    "sampled_spectral_radius",
    "sampling_margin",
    "scenario_jacobian",
]


def regulation_closed_loop(gains, dim: int = 2) -> np.ndarray:
    """BK of eq. (3.27): the closed loop zeta' = BK zeta of the law (3.24) with K of (3.25).

    The thesis's numbering of an acyclic MPF: agent 1 leads, agent 2 is the first
    follower of 1 and every ordinary follower i >= 3 takes agent i - 1 as the leader its
    zeta_i refers to (3.17). Block row 1 is ``-k_1 I``; row 2 is ``[-k_1 I, -k_2 I]``; row
    i >= 3 is ``k_{i-1} I`` at column i - 1 and ``-k_i I`` on the diagonal. Gains must be
    > 0 (3.26); ``dim`` is the space dimension (2 in the thesis). With two equal gains the
    matrix is defective (its scalar part is lower bidiagonal with a non-zero
    sub-diagonal, one eigenvector per distinct eigenvalue): section 3.5.2's
    k_1 = k_4 = 10 gives a 2x2 Jordan block at -10 per axis.
    """
    k = np.asarray(gains, dtype=float).reshape(-1)
    if k.size < 2:
        raise FormationError(f"gains: need one k_i per agent, at least 2, got {k.size}")
    for i, value in enumerate(k):
        if not (np.isfinite(value) and value > 0):
            raise FormationError(f"gains[{i + 1}]: must be > 0 (3.26), got {value}")
    if not isinstance(dim, int | np.integer) or dim < 1:
        raise FormationError(f"dim: must be a positive integer, got {dim!r}")
    scalar = np.diag(-k)
    scalar[1, 0] = -k[0]  # zeta_2' = v_1 - v_2 = -k_1 zeta_1 - k_2 zeta_2
    for i in range(2, k.size):
        scalar[i, i - 1] = k[i - 1]  # zeta_i' = v_{i-1} - v_i = k_{i-1} zeta_{i-1} - k_i zeta_i
    return np.kron(scalar, np.eye(dim))


def position_jacobian(loop, state, t: float = 0.0) -> np.ndarray:
    """d(p')/dp of a closed loop at ``state``: its homogeneous part in position coordinates.

    ``loop`` is a :class:`formationkit.sim.ClosedLoop` whose plant state is positions only
    (single integrators (2.1)); the rate is ``loop.rate_with(t, (x, z), {})`` (noise-free)
    differentiated with ``jax.jacfwd``. For the regulation law the rate is affine in the
    positions, p' = J p + f(t) (f carries the reference p_1*(t)), so J does not depend on
    ``state`` or ``t``; with zeta = S p + c(t) ((3.13), (3.16)-(3.17)) it is similar to
    (3.27): S J S^-1 = BK. Rows and columns are ordered (agent, axis), as ``np.kron``
    orders (3.27). Returns a ``(N dim, N dim)`` float array.
    """
    x, z = state
    if not isinstance(x, dict) or set(x) != {"position"}:
        keys = sorted(x) if isinstance(x, dict) else type(x).__name__
        raise FormationError(f"state: the plant state must be only 'position', got {keys}")
    if jax.tree_util.tree_leaves(z):
        raise FormationError("state: the law has an internal state; d(p')/dp is not the loop")
    p0 = jnp.asarray(x["position"], dtype=jnp.float64)

    def rate(p):
        return loop.rate_with(t, ({"position": p}, z), {})[0]["position"]

    size = p0.size
    return np.asarray(jax.jacfwd(rate)(p0), dtype=float).reshape(size, size)


def scenario_jacobian(name: str = "fig3.6", t: float = 0.0) -> np.ndarray:
    """:func:`position_jacobian` of a built-in scenario (or TOML file) at its initial state."""
    from formationkit.scenarios import load_scenario, resolve
    from formationkit.scenarios.build import build

    source, text = resolve(name)
    built = build(load_scenario(text, source), source)
    return position_jacobian(built.loop, built.state0, t)


def _square(a, field: str) -> np.ndarray:
    m = np.asarray(a, dtype=float)
    if m.ndim != 2 or m.shape[0] != m.shape[1] or m.shape[0] == 0:
        raise FormationError(f"{field}: must be a non-empty square matrix, got shape {m.shape}")
    if not np.all(np.isfinite(m)):
        raise FormationError(f"{field}: must be finite, got non-finite entries")
    return m


def _eigenvalues(m: np.ndarray) -> np.ndarray:
    """Eigenvalues; exactly the diagonal when ``m`` is triangular (as (3.27) is).

    A defective matrix's eigenvalues are computed only to about sqrt(eps) ||m||; (3.27)
    with two equal gains is defective (a lower bidiagonal matrix with a non-zero
    sub-diagonal has one eigenvector per eigenvalue), hence the triangular shortcut.
    """
    if not np.any(np.triu(m, 1)) or not np.any(np.tril(m, -1)):
        return np.diag(m).astype(complex)
    return np.linalg.eigvals(m)


def _hurwitz(a, field: str) -> np.ndarray:
    lam = _eigenvalues(_square(a, field))
    worst = float(np.max(lam.real))
    if worst >= 0:
        raise FormationError(f"{field}: must be Hurwitz, got max Re(eigenvalue) = {worst:.6g}")
    return lam


def delay_margin(a) -> float:
    """Exact delay margin (s) of x'(t) = A x(t - tau): every measurement delayed by tau.

    The smallest tau > 0 at which a root of det(s I - A e^{-s tau}) = 0 reaches the
    imaginary axis, for A Hurwitz (tau = 0 is then stable). A Schur form A = Q T Q*
    (T triangular, the eigenvalues lambda_i on its diagonal) gives
    det(s I - A e^{-s tau}) = prod_i (s - lambda_i e^{-s tau}), so the roots are those of
    the scalar modes whatever the Jordan structure: a defective A (e.g. (3.27) with two
    equal gains) only makes roots multiple (solutions t^j e^{st}), which matters at
    tau = tau* itself, not for where the crossing is. For one mode, s = i w gives
    |w| = |lambda|, and with theta = |arg(-lambda)| < pi/2 the first crossing is at
    tau_i = (pi/2 - theta) / |lambda| (pi / (2 k) for lambda = -k). There
    ds/dtau = w^2 / (1 + i w tau) has a positive real part: every crossing is from left to
    right, so the loop is stable for tau < min_i tau_i and unstable for all larger tau.
    For (3.27) (eigenvalues -k_i) the margin is pi / (2 max k_i).
    """
    lam = _hurwitz(a, "a")
    theta = np.abs(np.angle(-lam))
    return float(np.min((np.pi / 2 - theta) / np.abs(lam)))


def _plant(a_plant, b_plant, k) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    a = _square(a_plant, "a_plant")
    b = np.asarray(b_plant, dtype=float)
    if b.ndim == 1:
        b = b[:, None]
    n = a.shape[0]
    if b.ndim != 2 or b.shape[0] != n:
        raise FormationError(f"b_plant: expected shape ({n}, m), got {np.shape(b_plant)}")
    gain = np.asarray(k, dtype=float)
    if gain.ndim == 1 and b.shape[1] == 1:
        gain = gain[None, :]
    if gain.shape != (b.shape[1], n):
        raise FormationError(f"k: expected shape ({b.shape[1]}, {n}), got {np.shape(k)}")
    if not (np.all(np.isfinite(b)) and np.all(np.isfinite(gain))):
        raise FormationError("b_plant, k: must be finite, got non-finite entries")
    return a, b, gain


def _period(period, field: str = "period") -> float:
    try:
        value = float(period)
    except (TypeError, ValueError):
        value = math.nan
    if not (np.isfinite(value) and value > 0):
        raise FormationError(f"{field}: must be > 0, got {period!r}")
    return value


def sampled_closed_loop(a_plant, b_plant, k, period) -> np.ndarray:
    """x_{j+1} = (A_d + B_d K) x_j of x' = A_p x + B_p u under u = K x(t_j) held on [t_j, t_j + T).

    A_d = e^{A_p T} and B_d = int_0^T e^{A_p s} ds B_p, read off one matrix exponential
    ``expm([[A_p, B_p], [0, 0]] T) = [[A_d, B_d], [0, I]]``. For the regulation law on
    single integrators (A_p = 0, B_p = I, K = the loop's Jacobian, or BK of (3.27) in zeta
    coordinates) it is I + T K.
    """
    a, b, gain = _plant(a_plant, b_plant, k)
    n, m = b.shape
    big = np.zeros((n + m, n + m))
    big[:n, :n], big[:n, n:] = a, b
    phi = scipy.linalg.expm(big * _period(period))
    return phi[:n, :n] + phi[:n, n:] @ gain


def sampled_spectral_radius(a_plant, b_plant, k, period) -> float:
    """rho(A_d + B_d K) of :func:`sampled_closed_loop`: the sampled loop is stable iff < 1."""
    closed = sampled_closed_loop(a_plant, b_plant, k, period)
    return float(np.max(np.abs(np.linalg.eigvals(closed))))


def sampling_margin(
    a_plant, b_plant, k, *, tol: float = 1e-12, t_max: float | None = None, per_octave: int = 32
) -> float:
    """Largest period T (s) of a stable zero-order-hold loop: the first root of rho(T) = 1.

    rho(T) is :func:`sampled_spectral_radius`. The continuous loop A_p + B_p K must be
    Hurwitz, so that rho(T) = 1 + T max Re(lambda) + O(T^2) < 1 for small T (rho(0) = 1
    exactly). rho is scanned on a geometric grid, ``per_octave`` points per doubling of T,
    from about 1e-2 / ||A_p + B_p K|| (halved until rho < 1 there) to ``t_max`` (default
    1e3 / the smallest |eigenvalue| of A_p + B_p K); each octave's transition matrices
    are the squares of the previous one's (Phi(2T) = Phi(T)^2). The first grid point with
    rho >= 1 and the one before it bracket the root, refined by Brent's method on the
    direct ``expm`` to ``tol`` (s). Returns ``math.inf`` if rho < 1 on the whole grid. An
    unstable window narrower than the grid step (2^(1/per_octave) - 1, 2 % by default,
    relative) could be missed: the set of stable periods need not be an interval, and this
    is the end of its first piece. For single integrators with K Hurwitz it is
    min_i -2 Re(lambda_i) / |lambda_i|^2 (|1 + T lambda| = 1), 2 / max k_i for the
    regulation law (3.24)-(3.27).
    """
    a, b, gain = _plant(a_plant, b_plant, k)
    lam = _hurwitz(a + b @ gain, "a_plant + b_plant @ k")
    if not (np.isfinite(tol) and tol > 0):
        raise FormationError(f"tol: must be > 0, got {tol}")
    if not isinstance(per_octave, int | np.integer) or per_octave < 1:
        raise FormationError(f"per_octave: must be an integer >= 1, got {per_octave!r}")
    lo = 1e-2 / float(np.linalg.norm(a + b @ gain, 2))
    hi = 1e3 / float(np.min(np.abs(lam))) if t_max is None else _period(t_max, "t_max")

    def excess(period: float) -> float:
        return sampled_spectral_radius(a, b, gain, period) - 1.0

    for _ in range(60):  # rho(T) < 1 for T small enough, since A_p + B_p K is Hurwitz
        if excess(lo) < 0:
            break
        lo /= 2
    else:  # pragma: no cover - rounding only
        raise FormationError(f"a_plant, b_plant, k: rho(T) >= 1 down to T = {lo:.3g} s")
    if hi <= lo:
        raise FormationError(f"t_max: must exceed the scan's start {lo:.3g} s, got {t_max}")
    n, m = b.shape
    big = np.zeros((n + m, n + m))
    big[:n, :n], big[:n, n:] = a, b
    periods = lo * 2.0 ** (np.arange(1, per_octave + 1) / per_octave)
    phis = [scipy.linalg.expm(big * period) for period in periods]
    prev = lo
    while True:
        for period, phi in zip(periods, phis, strict=True):
            if period >= hi:  # the last point: the direct exponential at t_max
                return _refine(excess, prev, hi, tol) if excess(hi) >= 0 else math.inf
            if np.max(np.abs(np.linalg.eigvals(phi[:n, :n] + phi[:n, n:] @ gain))) >= 1:
                if excess(period) >= 0:
                    return _refine(excess, prev, period, tol)
            prev = period
        periods, phis = 2 * periods, [phi @ phi for phi in phis]


def _refine(excess, stable: float, unstable: float, tol: float) -> float:
    if excess(stable) >= 0:  # rho within rounding of 1 at both ends
        return stable
    return float(scipy.optimize.brentq(excess, stable, unstable, xtol=tol, rtol=1e-15))


def bisect_margin(
    is_stable: Callable[[float], bool], lo: float, hi: float, resolution: float
) -> tuple[float, float]:
    """The largest stable value of a scalar parameter, by bisection: ``(stable, unstable)``.

    ``is_stable(lo)`` must be true and ``is_stable(hi)`` false (both are checked first);
    the bracket is halved until ``unstable - stable <= resolution``, keeping
    ``is_stable(stable)`` true and ``is_stable(unstable)`` false. It assumes one
    stable-to-unstable switch in [lo, hi] (true of the delay, :func:`delay_margin`);
    with several it returns one of them. Costs about log2((hi - lo) / resolution) + 2 calls.
    """
    values = {"lo": lo, "hi": hi, "resolution": resolution}
    for name, value in values.items():
        if not isinstance(value, int | float | np.floating | np.integer) or not np.isfinite(value):
            raise FormationError(f"{name}: must be a finite number, got {value!r}")
    if not hi > lo:
        raise FormationError(f"hi: must exceed lo = {lo}, got {hi}")
    if not resolution > 0:
        raise FormationError(f"resolution: must be > 0, got {resolution}")
    if not bool(is_stable(lo)):
        raise FormationError(f"lo: must be a stable value, is_stable({lo}) is false")
    if bool(is_stable(hi)):
        raise FormationError(f"hi: must be an unstable value, is_stable({hi}) is true")
    stable, unstable = float(lo), float(hi)
    while unstable - stable > resolution:
        mid = 0.5 * (stable + unstable)
        if bool(is_stable(mid)):
            stable = mid
        else:
            unstable = mid
    return stable, unstable


def growth_rate(t, error, *, tail: float = 0.5, chunks: int = 5) -> float:
    """Exponential growth rate (1/s) of an error time series: > 0 diverging, < 0 decaying.

    ``error`` is ``(M,)`` or ``(M, ...)`` over the times ``t`` ``(M,)`` (increasing);
    e(t) is max |error| over the trailing axes. The last ``tail`` fraction of the run is
    cut into ``chunks`` equal windows; the result is the least-squares slope of
    log(max e over a window) against the windows' mid-times, so oscillation within a
    window does not count; where in a window its maximum falls varies by up to half an
    oscillation period, which biases the slope by about that over the window length.
    Windows should span a few periods of the slowest oscillation
    (e.g. of a periodic reference, which also leaves a bounded, non-decaying forced error
    with a rate near 0: for a loop affine in the state, use the difference of two runs
    from different initial states, which is the homogeneous response). A non-finite error
    in the tail gives ``inf``; an identically zero one ``-inf``.
    """
    times = np.asarray(t, dtype=float)
    values = np.asarray(error, dtype=float)
    if times.ndim != 1 or not np.all(np.diff(times) > 0):
        raise FormationError(f"t: must be 1-D and increasing, got shape {times.shape}")
    if values.ndim < 1 or values.shape[0] != times.size:
        raise FormationError(f"error: expected leading length {times.size}, got {values.shape}")
    if not (0 < tail <= 1):
        raise FormationError(f"tail: must be in (0, 1], got {tail}")
    if not isinstance(chunks, int | np.integer) or chunks < 2:
        raise FormationError(f"chunks: must be an integer >= 2, got {chunks!r}")
    e = np.abs(values.reshape(times.size, -1)).max(axis=1)
    start = times[-1] - tail * (times[-1] - times[0])
    keep = times >= start
    if keep.sum() < 2 * chunks:
        raise FormationError(f"t: {keep.sum()} samples in the tail, need >= {2 * chunks}")
    tt, ee = times[keep], e[keep]
    if not np.all(np.isfinite(ee)):
        return math.inf
    edges = np.linspace(tt[0], tt[-1], chunks + 1)
    which = np.clip(np.searchsorted(edges, tt, side="right") - 1, 0, chunks - 1)
    peaks = np.array([ee[which == c].max(initial=0.0) for c in range(chunks)])
    if not np.any(peaks > 0):
        return -math.inf
    logs = np.log(np.maximum(peaks, np.finfo(float).tiny))
    return float(np.polyfit(0.5 * (edges[:-1] + edges[1:]), logs, 1)[0])


def is_stable_run(t, error, *, threshold: float = 0.0, **kwargs) -> bool:
    """Stability criterion of a simulated run: :func:`growth_rate` < ``threshold`` (1/s).

    ``kwargs`` go to :func:`growth_rate`. A threshold of 0 fits the homogeneous error (no
    forcing); a run with a bounded forced error needs a small positive one, and the
    growth of the critical mode at a margin tau* + d is about d * dRe(s)/dtau, so the run
    must be long enough for that growth to exceed the threshold and the windows' noise.
    """
    return growth_rate(t, error, **kwargs) < threshold
