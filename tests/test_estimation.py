"""Estimator components of thesis ch. 4: filters (4.7)-(4.8), projection (4.10), LS (4.9)-(4.11).

References: scipy.signal.lsim for the filters, scipy.optimize for closest points,
Gershgorin/Ostrowski/Varah bounds for the nonsingularity of the projected beta_hat,
and Lemma 4.3.1 for the LS estimator (integrated here by a small RK4 of our own).
"""

from __future__ import annotations

import functools

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.optimize
import scipy.signal
from hypothesis import assume, given, settings
from hypothesis import strategies as st
from pydantic import ValidationError

from formationkit.errors import FormationError
from formationkit.estimation import (
    BallSet,
    BetaRowSet,
    BoxSet,
    LeastSquares,
    LowPassFilter,
    parametric_model,
    regressor_signal,
)
from formationkit.estimation.least_squares_settings import LeastSquaresSettings


def rk4(rate, y0, dt, n_steps, reset=None, record=None):
    """Classical RK4 of ``y' = rate(t, y)`` under one jitted scan; ``reset`` after each step.

    Returns the final state and ``record(t, y_before_reset, y_after_reset)`` stacked per step.
    """
    reset = reset or (lambda t, y: y)
    record = record or (lambda t, pre, y: ())

    def axpy(a, x, y):
        return jax.tree_util.tree_map(lambda xi, yi: yi + a * xi, x, y)

    def step(y, k):
        t = k * dt
        k1 = rate(t, y)
        k2 = rate(t + dt / 2, axpy(dt / 2, k1, y))
        k3 = rate(t + dt / 2, axpy(dt / 2, k2, y))
        k4 = rate(t + dt, axpy(dt, k3, y))
        inc = jax.tree_util.tree_map(lambda a, b, c, d: (a + 2 * b + 2 * c + d) / 6, k1, k2, k3, k4)
        pre = axpy(dt, inc, y)
        new = reset(t + dt, pre)
        return new, record(t + dt, pre, new)

    return jax.jit(lambda y: jax.lax.scan(step, y, jnp.arange(n_steps)))(y0)


LAM = 3.0


def _tf(r, k=0, lam=LAM):
    num = np.zeros(k + 1)
    num[0] = lam**r  # lam^r s^k
    den = np.poly(-lam * np.ones(r))
    return scipy.signal.lti(num, den)


def _signal(t):
    return jnp.sin(3.0 * t) + 0.5 * jnp.cos(7.0 * t) + 0.2


# ------------------------------------------------------------------ filters
@pytest.mark.parametrize("r", [1, 2, 3, 4])
def test_filter_matches_scipy_lsim_for_step_sinusoid_and_all_derivatives(r):
    """Step and sinusoid responses of lambda^r/(s+lambda)^r and of s^k times it, k = 0..r."""
    filt = LowPassFilter(r, LAM)
    dt, n = 1e-3, 4000
    t = np.arange(1, n + 1) * dt
    for signal in (lambda tt: jnp.ones(()), _signal):

        def rate(tt, x, signal=signal):
            return filt.rate(x, signal(tt))

        def record(tt, pre, x, signal=signal):
            w = signal(tt)
            outs = [filt.output(x)] + [filt.derivative_output(x, w, k) for k in range(1, r + 1)]
            return jnp.stack(outs)

        _, out = rk4(rate, filt.init(shape=()), dt, n, record=record)
        out = np.asarray(out)
        tt = np.concatenate([[0.0], t])
        w = np.broadcast_to(np.asarray(signal(jnp.asarray(tt))), tt.shape)
        for k in range(r + 1):
            _, y_ref, _ = scipy.signal.lsim(_tf(r, k), w, tt)
            err = np.max(np.abs(out[:, k] - y_ref[1:]))
            scale = LAM**k  # s^k F amplifies by up to lambda^k
            assert err < 2e-5 * scale, (r, k, err)


def test_filter_output_is_last_section_and_init_at_rest():
    filt = LowPassFilter(3, 2.0)
    x = filt.init(w0=jnp.array([1.5, -2.0]))
    assert x.shape == (2, 3)
    np.testing.assert_array_equal(filt.output(x), [1.5, -2.0])
    np.testing.assert_array_equal(filt.rate(x, jnp.array([1.5, -2.0])), 0.0)
    for k in range(1, 4):
        np.testing.assert_allclose(filt.derivative_output(x, jnp.array([1.5, -2.0]), k), 0.0)


def _brunovsky_run(r, lam, a, b, u_fun, x0, p_filter_at_rest, T=8.0, dt=1e-3):
    """Chain s^r p = a + b u, the p- and phi-filters; |z - theta*^T phi| per step."""
    filt = LowPassFilter(r, lam)
    m = a.shape[0]
    theta_star = jnp.concatenate([a[:, None], b], axis=1)

    def rate(t, y):
        x, xp, xphi = y  # x (m, r): p, p', ..., p^(r-1)
        u = u_fun(t)
        dx = jnp.concatenate([x[:, 1:], (a + b @ u)[:, None]], axis=1)
        return dx, filt.rate(xp, x[:, 0]), filt.rate(xphi, regressor_signal(u))

    def record(t, pre, y):
        x, xp, xphi = y
        z, phi = parametric_model(filt, xp, x[:, 0], xphi)
        return jnp.max(jnp.abs(z - theta_star @ phi))

    xp0 = filt.init(w0=x0[:, 0]) if p_filter_at_rest else filt.init(shape=(m,))
    y0 = (x0, xp0, filt.init(shape=(m + 1,)))
    _, err = rk4(rate, y0, dt, int(T / dt), record=record)
    return np.asarray(err), dt


@pytest.mark.parametrize("r", [1, 2, 3, 4])
def test_parametric_model_identity_on_brunovsky_chain(r):
    """z = theta*^T phi (4.8) exactly from consistent starts; a decaying transient otherwise."""
    a = jnp.array([0.1, -0.2])
    b = jnp.array([[0.8, 0.5], [0.5, 1.5]])

    def u_fun(t):
        return jnp.array([jnp.sin(t) + 0.3, jnp.cos(2.3 * t)])

    zero = jnp.zeros((2, r))
    err, _ = _brunovsky_run(r, 4.0, a, b, u_fun, zero, False)
    assert err.max() < 1e-9, err.max()
    # p(0) != 0, derivatives 0, p-filter started at rest on p(0): still exact
    x0 = zero.at[:, 0].set(jnp.array([3.0, -5.0]))
    err, _ = _brunovsky_run(r, 4.0, a, b, u_fun, x0, True)
    assert err.max() < 1e-9, err.max()
    if r >= 2:  # a nonzero velocity: transient sum_k c_k t^k exp(-lambda t), k < r
        x1 = x0.at[:, 1].set(jnp.array([1.0, 2.0]))
        err, dt = _brunovsky_run(r, 4.0, a, b, u_fun, x1, True)
        assert err[: int(0.5 / dt)].max() > 0.05
        assert err[-1] < 1e-7 and err[-1] < 1e-6 * err.max()


def test_filter_bad_inputs():
    for order in (0, -1, 1.5, True):
        with pytest.raises(FormationError, match=r"^filter\.order"):
            LowPassFilter(order, 1.0)
    for lam in (0.0, -1.0, float("nan"), float("inf")):
        with pytest.raises(FormationError, match=r"^filter\.bandwidth"):
            LowPassFilter(2, lam)
    with pytest.raises(FormationError, match=r"^k:"):
        LowPassFilter(2, 1.0).derivative_output(jnp.zeros(2), 0.0, 3)


# ------------------------------------------------------------------ projection
finite = st.floats(-1e3, 1e3, allow_nan=False)
hostile = st.one_of(finite, st.floats(-1e200, 1e200, allow_nan=False))


@st.composite
def boxes(draw, n=3):
    lo = np.array(draw(st.lists(finite, min_size=n, max_size=n)))
    width = np.array(draw(st.lists(st.floats(1e-3, 100), min_size=n, max_size=n)))
    return BoxSet(lo, lo + width)


@settings(max_examples=40, deadline=None)
@given(boxes(), st.lists(hostile, min_size=3, max_size=3), st.integers(0, 2**31 - 1))
def test_box_projection_is_the_closest_point(box, x, seed):
    x = jnp.array(x)
    p = box.project(x)
    assert bool(box.contains(p))
    np.testing.assert_array_equal(box.project(p), p)
    lo, hi = np.asarray(box.lower), np.asarray(box.upper)
    ref = scipy.optimize.lsq_linear(
        np.eye(3), np.clip(np.asarray(x), -1e6, 1e6), bounds=(lo, hi), method="bvls"
    )
    if np.all(np.abs(np.asarray(x)) < 1e6):
        np.testing.assert_allclose(p, ref.x, atol=1e-9 * (1 + np.abs(ref.x).max()))
    assert np.all(np.isfinite(p))
    rng = np.random.default_rng(seed)
    q = lo + rng.random((200, 3)) * (hi - lo)  # brute force: no sampled point of the box is closer
    xs = np.asarray(x) / max(1.0, np.abs(np.asarray(x)).max())  # scaled: no overflow in norms
    sc = max(1.0, np.abs(np.asarray(x)).max())
    d = np.linalg.norm(xs - np.asarray(p) / sc)
    assert np.all(np.linalg.norm(xs - q / sc, axis=1) >= d * (1 - 1e-12))


@settings(max_examples=40, deadline=None)
@given(
    st.lists(finite, min_size=3, max_size=3),
    st.floats(1e-3, 1e3),
    st.lists(hostile, min_size=3, max_size=3),
)
def test_ball_projection_is_the_closest_point(c, radius, x):
    ball = BallSet(c, radius)
    x = jnp.array(x)
    p = ball.project(x)
    assert np.all(np.isfinite(p))
    assert float(ball.g(p)) <= 1e-12 * (radius + np.abs(c).max())
    np.testing.assert_allclose(ball.project(p), p, rtol=1e-12, atol=1e-9 * radius)
    xs, cs = np.asarray(x), np.asarray(c)
    if np.abs(xs).max() < 1e6:  # scipy on the scaled problem y = c + R w, ||w|| <= 1
        ref = scipy.optimize.minimize(
            lambda w: np.sum((cs + radius * w - xs) ** 2) / radius**2,
            np.zeros(3),
            constraints=[{"type": "ineq", "fun": lambda w: 1.0 - w @ w}],
            method="SLSQP",
            options={"ftol": 1e-15, "maxiter": 1000},
        )
        assume(ref.success)
        y = cs + radius * ref.x
        dist = np.linalg.norm(xs - np.asarray(p))
        assert dist <= np.linalg.norm(xs - y) * (1 + 1e-9) + 1e-9 * radius
        np.testing.assert_allclose(p, y, atol=1e-4 * (radius + dist))


@settings(max_examples=50, deadline=None)
@given(st.integers(0, 2**31 - 1), st.sampled_from(["box", "ball", "ball_P"]))
def test_project_rate_never_points_outward(seed, kind):
    """On the boundary g(theta + h v_pr) <= g(theta) + O(h^2); inside, v is unchanged."""
    rng = np.random.default_rng(seed)
    n = 4
    if kind == "box":
        lo = rng.normal(size=n)
        s = BoxSet(lo, lo + rng.uniform(0.1, 2, n))
    else:
        s = BallSet(rng.normal(size=n), rng.uniform(0.1, 3))
    P = None
    if kind == "ball_P":
        A = rng.normal(size=(n, n))
        P = jnp.asarray(A @ A.T + 0.1 * np.eye(n))
    far = jnp.asarray(rng.normal(size=n) * 10 + 20 * rng.choice([-1, 1], n))
    theta = s.project(far)  # on the boundary
    v = jnp.asarray(rng.normal(size=n) * 10 ** rng.uniform(-2, 3))
    vpr = s.project_rate(theta, v) if P is None else s.project_rate(theta, v, P)
    g0 = float(s.g(theta))
    curv = 0.0 if kind == "box" else 1.0 / float(s.radius)  # g = ||d|| - R: h^2 |v|^2 / (2R)
    # a box's inactive faces must stay inactive: steps shorter than their slack over |v|
    scale = (
        1.0 if kind != "box" else float(jnp.min(s.upper - s.lower)) / (1 + float(jnp.abs(v).max()))
    )
    for h in (1e-3 * scale, 1e-4 * scale, 1e-5 * scale):
        g1 = float(s.g(theta + h * vpr))
        assert g1 <= g0 + curv * h**2 * float(jnp.sum(vpr**2)) + 1e-12, (h, g0, g1)
    if kind != "box":  # the outward component is gone exactly: (theta - c) . v_pr <= 0
        assert float(jnp.dot(theta - s.centre, vpr)) <= 1e-9 * float(jnp.linalg.norm(v))
    # v pointing inward is untouched; interior points untouched
    inward = (
        s.project_rate(theta, -(far - theta))
        if P is None
        else s.project_rate(theta, -(far - theta), P)
    )
    np.testing.assert_allclose(inward, -(far - theta))
    inner = (s.lower + s.upper) / 2 if kind == "box" else s.centre
    out = s.project_rate(inner, v) if P is None else s.project_rate(inner, v, P)
    np.testing.assert_array_equal(out, v)


@st.composite
def beta_sets_and_points(draw):
    m = draw(st.integers(1, 5))
    rng = np.random.default_rng(draw(st.integers(0, 2**31 - 1)))
    signs = rng.choice([-1.0, 1.0], m)
    M1 = 10 ** rng.uniform(-3, 3, m)
    ratio = draw(st.floats(0.0, 0.999999))
    M2 = ratio * M1 / max(m - 1, 1)
    # points of S: off-diagonals uniform or at +-M2, diagonal at M1 or far beyond
    off = rng.uniform(-1, 1, (m, m))
    off = np.where(rng.random((m, m)) < 0.4, np.sign(off), off) * M2[:, None]
    diag = signs * M1 * (1 + np.where(rng.random(m) < 0.5, 0.0, 10 ** rng.uniform(-3, 6, m)))
    beta = np.where(np.eye(m, dtype=bool), np.diag(diag), off)
    return BetaRowSet(signs, M1, M2), beta, rng


_contains = jax.jit(lambda S, b: S.contains(b))
_project = jax.jit(lambda S, b: S.project(b))
_project_rate = jax.jit(lambda S, b, v: S.project_rate(b, v))


@settings(max_examples=30, deadline=None)
@given(beta_sets_and_points())
def test_every_matrix_with_rows_in_beta_set_is_nonsingular(data):
    """Gershgorin: |det| >= prod_j delta_j and sigma_min >= min_j delta_j / sqrt(m) on S."""
    S, beta, rng = data
    assert bool(_contains(S, jnp.asarray(beta)))
    sv = np.linalg.svd(beta, compute_uv=False)
    assert sv[-1] >= float(S.sigma_min_bound()) * (1 - 1e-9)
    assert abs(np.linalg.det(beta)) >= float(S.det_bound()) * (1 - 1e-9)
    assert float(S.det_bound()) > 0
    # hostile points far outside: the projection lands in S, nonsingular, idempotent
    m = beta.shape[0]
    wild = rng.normal(size=(m, m)) * 10 ** rng.uniform(-3, 200, (m, m))
    p = _project(S, jnp.asarray(wild))
    assert bool(_contains(S, p)) and np.all(np.isfinite(p))
    np.testing.assert_array_equal(_project(S, p), p)
    if np.abs(p).max() < 1e6:  # beyond, LAPACK's SVD loses the small singular value
        assert np.linalg.svd(np.asarray(p), compute_uv=False)[-1] >= float(S.sigma_min_bound()) * (
            1 - 1e-9
        )
    # the thesis's v_pr on the projected point: no entry leaves S to first order
    # (steps shorter than the slack of every inactive entry, so only the active ones matter)
    v = jnp.asarray(rng.normal(size=(m, m)))
    vpr = _project_rate(S, p, v)
    lower, upper = (np.asarray(b) for b in S.bounds())
    pn = np.asarray(p)
    slack = np.minimum(pn - lower, upper - pn)
    width = upper - lower  # an inward step must not cross the opposite face either
    gaps = np.concatenate([slack[slack > 1e-9 * (1 + np.abs(pn))], width[width > 0]])
    h = 0.5 * min(gaps.min(), 1.0) / (1 + np.abs(np.asarray(v)).max())
    moved = pn + h * np.asarray(vpr)
    assert np.all(np.asarray(vpr)[pn == upper] <= 0) and np.all(np.asarray(vpr)[pn == lower] >= 0)
    assert bool(_contains(S, jnp.asarray(moved)))
    at_top = (pn == upper) & (lower < upper)
    np.testing.assert_array_equal(_project_rate(S, p, -jnp.abs(v) * at_top), -jnp.abs(v) * at_top)


def test_beta_set_vectorised_over_agents():
    S = BetaRowSet([[1.0, -1.0], [1.0, 1.0]], [[1.0, 2.0], [0.5, 0.5]], [[0.5, 1.0], [0.2, 0.1]])
    beta = jnp.array([[[1.0, 0.5], [1.0, -2.0]], [[0.5, 0.3], [0.0, 0.6]]])
    np.testing.assert_array_equal(S.contains(beta), [True, False])
    p = S.project(beta)
    np.testing.assert_array_equal(p[1], [[0.5, 0.2], [0.0, 0.6]])
    np.testing.assert_allclose(S.det_bound(), [0.5 * 1.0, 0.3 * 0.4])


def test_projection_bad_inputs():
    with pytest.raises(FormationError, match=r"^box\.lower: must be <= box\.upper"):
        BoxSet([0.0, 2.0], [1.0, 1.0])
    with pytest.raises(FormationError, match=r"^box\.upper: must not be NaN"):
        BoxSet([0.0], [float("nan")])
    with pytest.raises(FormationError, match=r"^ball\.radius"):
        BallSet([0.0, 0.0], 0.0)
    with pytest.raises(FormationError, match=r"^ball\.radius"):
        BallSet([0.0, 0.0], -1.0)
    with pytest.raises(FormationError, match=r"^ball\.centre"):
        BallSet([0.0, float("inf")], 1.0)
    with pytest.raises(
        FormationError, match=r"^beta_set\.M2: projection bounds contradict each other"
    ):
        BetaRowSet([1, 1, 1], [1.0, 1.0, 1.0], [0.5, 0.4, 0.4])  # (m-1) M2 = 1 = M1
    with pytest.raises(FormationError, match=r"^beta_set\.signs"):
        BetaRowSet([1, 0], [1.0, 1.0], [0.1, 0.1])
    with pytest.raises(FormationError, match=r"^beta_set\.M1"):
        BetaRowSet([1, 1], [1.0, 0.0], [0.1, 0.0])
    with pytest.raises(FormationError, match=r"^beta_set\.M2: must be >= 0"):
        BetaRowSet([1, 1], [1.0, 1.0], [-0.1, 0.1])


# ------------------------------------------------------------------ least squares
ALPHA = jnp.array([0.1, 0.2])  # constant alpha: theta* is constant (Lemma 4.3.1 (iv))
BETA = jnp.array([[0.8, 0.5], [0.5, 1.5]])  # the thesis's adaptive-CFSFC beta (section 4.5)
THETA_STAR = jnp.concatenate([ALPHA[:, None], BETA], axis=1)
THETA0 = jnp.array([[0.15, 0.75, 0.45], [0.27, 0.02, 1.2]])  # the thesis's initial estimates


MU, P0_TEST = 3.0, 10.0  # the reset floor keeps the gain up: exponential convergence


def u_pe(t):
    return jnp.array([jnp.sin(t) + jnp.sin(2.7 * t), jnp.cos(1.9 * t) + 0.5 * jnp.sin(0.6 * t)])


def u_const(t):
    return jnp.array([1.0, -0.5])


def _ls_run(est, u_fun, theta0, T, dt=2e-3, r=2, lam=5.0, theta_star=THETA_STAR):
    """Plant s^r p = a + b u, filters (4.8) and the estimator (4.9)-(4.11), RK4 with resets."""
    y0 = est.init(theta0)  # checked, outside the trace
    final, rec = _ls_scan(est, y0, theta_star, u_fun, int(round(T / dt)), dt, r, lam)
    return final, {k: np.asarray(v) for k, v in rec.items()}, dt


@functools.partial(jax.jit, static_argnums=(3, 4, 5, 6, 7))
def _ls_scan(est, est0, theta_star, u_fun, n_steps, dt, r, lam):
    filt = LowPassFilter(r, lam)
    m = theta_star.shape[-2]
    a, b = theta_star[:, 0], theta_star[:, 1:]

    def signals(y):
        x, xp, xphi, _, _ = y
        return parametric_model(filt, xp, x[:, 0], xphi)

    def rate(t, y):
        x, xp, xphi, th, P = y
        u = u_fun(t)
        z, phi = signals(y)
        dth, dP = est.rate(th, P, z, phi)
        dx = jnp.concatenate([x[:, 1:], (a + b @ u)[:, None]], axis=1)
        return dx, filt.rate(xp, x[:, 0]), filt.rate(xphi, regressor_signal(u)), dth, dP

    def reset(t, y):
        th, P = est.reset(y[3], y[4])
        return y[:3] + (th, P)

    def record(t, pre, y):
        z, phi = signals(y)
        th, P = y[3], y[4]
        _, dP = est.rate(th, P, z, phi)
        beta = th[:, 1:]
        return {
            "err": jnp.max(jnp.abs(th - theta_star)),
            "tphi": jnp.max(jnp.abs((th - theta_star) @ phi)),
            "lam_pre": jnp.linalg.eigvalsh(0.5 * (pre[4] + pre[4].T))[0],
            "lam": jnp.linalg.eigvalsh(P)[0],
            "asym": jnp.max(jnp.abs(P - P.T)),
            "dP_max_eig": jnp.linalg.eigvalsh(dP)[-1],
            "dP_scale": jnp.max(jnp.abs(dP)),
            "absdet": jnp.abs(jnp.linalg.det(beta)),
            "smin": jnp.linalg.svd(beta, compute_uv=False)[-1],
            "finite": jnp.all(jnp.isfinite(th)) & jnp.all(jnp.isfinite(P)),
            "beta": beta,
            "inside": _inside(est.projection, th),
            "ball_g": est.projection.g(th).max()
            if isinstance(est.projection, BallSet)
            else jnp.zeros(()),
            "g": est.projection.g(beta).max()
            if isinstance(est.projection, BetaRowSet)
            else jnp.zeros(()),
        }

    zeros = jnp.zeros((m, r))
    y0 = (zeros, filt.init(shape=(m,)), filt.init(shape=(m + 1,))) + tuple(est0)
    return rk4(rate, y0, dt, n_steps, reset=reset, record=record)


def _inside(proj, th):
    if proj is None:
        return jnp.array(True)
    if isinstance(proj, BetaRowSet):
        return proj.contains(th[..., 1:])
    return jnp.all(proj.contains(th))


def test_ls_with_ball_projection_stays_in_ball():
    """P-weighted ball projection: around theta* convergence is kept; a ball excluding theta*
    is left neither in a step nor in the limit (the estimate rests on its boundary)."""
    est = LeastSquares(mu=MU, P0=1e3, projection=BallSet(THETA_STAR, 0.6))
    _, rec, dt = _ls_run(est, u_pe, THETA0, T=20.0)
    assert rec["inside"].all()
    assert rec["err"][-1] < 1e-2
    est = LeastSquares(mu=MU, P0=1e3, projection=BallSet(THETA0, 0.2))
    _, rec2, dt = _ls_run(est, u_pe, THETA0, T=20.0)
    touching = float(np.mean(rec2["ball_g"] >= -1e-9))
    print(f"ball: final err {rec['err'][-1]:.2e}; excluding ball: on its boundary {touching:.1%}")
    assert rec2["inside"].all()
    assert touching > 0.5 and rec2["ball_g"][-1] >= -1e-9


@functools.cache
def _pe_run():
    """The PE run shared by the convergence and covariance tests (40 s, mu = 3, P0 = 10 I)."""
    _, rec, dt = _ls_run(LeastSquares(mu=MU, P0=P0_TEST), u_pe, THETA0, T=40.0)
    return rec, dt


def test_ls_converges_to_theta_star_under_persistent_excitation():
    """Lemma 4.3.1 (iv): u = sinusoids of distinct frequencies, theta_hat -> theta*."""
    rec, dt = _pe_run()
    err = rec["err"]
    t = dt * np.arange(1, err.size + 1)
    t_1e3 = t[np.argmax(err < 1e-3)] if np.any(err < 1e-3) else np.inf
    print(
        f"PE: err(0)={float(jnp.max(jnp.abs(THETA0 - THETA_STAR))):.3g}, final {err[-1]:.2e}, "
        f"t(err<1e-3)={t_1e3:.2f} s, resets {int(np.sum(rec['lam'] > rec['lam_pre'] + 1e-15))}"
    )
    assert err[-1] < 1e-4
    assert np.all(err[t >= t_1e3] < 1e-3)  # stays below once reached
    assert t_1e3 < 30.0
    assert rec["tphi"][-1] < 1e-4


def test_ls_without_excitation_fits_the_output_but_not_the_parameters():
    """Constant u: phi stays parallel to [1, u0]; theta_tilde^T phi -> 0, theta_hat -/-> theta*."""
    est = LeastSquares(mu=MU, P0=P0_TEST)
    final, rec, dt = _ls_run(est, u_const, THETA0, T=30.0)
    print(
        f"no PE: |theta_tilde^T phi| final {rec['tphi'][-1]:.2e}, "
        f"|theta_tilde| final {rec['err'][-1]:.3g}"
    )
    assert rec["tphi"][-1] < 1e-6
    assert rec["err"][-1] > 1e-2
    assert abs(rec["err"][-1] - rec["err"][-1000]) < 1e-6  # the estimate has settled elsewhere


def test_ls_covariance_stays_spd_decreasing_and_reset():
    """P symmetric positive definite, P' <= 0, lambda_min(P) >= mu after every reset."""
    mu = MU
    rec, dt = _pe_run()
    assert rec["asym"].max() < 1e-12
    assert rec["lam"].min() >= mu * (1 - 1e-12)
    assert np.all(rec["dP_max_eig"] <= 1e-12 * (1 + rec["dP_scale"]))
    resets = int(np.sum(rec["lam"] > rec["lam_pre"] + 1e-15))
    assert resets >= 3
    # within a step P dips below mu I by at most one step's decrease (the documented slack)
    slack = mu - rec["lam_pre"].min()
    print(f"resets {resets}, worst pre-reset lambda_min {rec['lam_pre'].min():.6f} (mu = {mu})")
    assert 0 < slack <= 1.01 * dt * rec["dP_scale"].max() * 3


def test_ls_reset_to_P0_and_mu():
    P0 = jnp.diag(jnp.array([3.0, 2.0, 1.0]))
    th = THETA0
    low = jnp.diag(jnp.array([1.0, 1.0, 0.01]))
    _, P = LeastSquares(mu=0.1, P0=P0, reset_to="P0").reset(th, low)
    np.testing.assert_array_equal(P, P0)
    _, P = LeastSquares(mu=0.1, P0=P0).reset(th, low)
    np.testing.assert_array_equal(P, 0.1 * jnp.eye(3))
    _, P = LeastSquares(mu=0.001, P0=P0).reset(th, low)  # above mu: untouched
    np.testing.assert_array_equal(P, low)
    # resetting off: P is untouched however small; theta_hat is still projected
    off = LeastSquares(mu=0.1, P0=P0, projection=BoxSet(-0.1, 0.1), reset_to="none")
    assert not off.resets and LeastSquares().resets
    theta, P = off.reset(th, low)
    np.testing.assert_array_equal(P, low)
    np.testing.assert_array_equal(theta, np.clip(th, -0.1, 0.1))


def test_ls_is_vectorised_over_agents():
    est = LeastSquares(mu=0.1, P0=2.0, projection=BetaRowSet([1, 1], [0.5, 1.0], [0.45, 0.9]))
    rng = np.random.default_rng(0)
    th = jnp.asarray(THETA0[None] + 0.05 * rng.normal(size=(4, 2, 3)))
    A = rng.normal(size=(4, 3, 3))
    P = jnp.asarray(A @ np.swapaxes(A, 1, 2) + np.eye(3))
    z, phi = jnp.asarray(rng.normal(size=(4, 2))), jnp.asarray(rng.normal(size=(4, 3)))
    dth, dP = est.rate(th, P, z, phi)
    for i in range(4):
        dth_i, dP_i = est.rate(th[i], P[i], z[i], phi[i])
        np.testing.assert_allclose(dth[i], dth_i, rtol=1e-14)
        np.testing.assert_allclose(dP[i], dP_i, rtol=1e-14)
        # the unprojected rate by hand: P eps_j phi, -P phi phi^T P / psi^2
        psi2 = 1 + float(phi[i] @ phi[i])
        eps = (np.asarray(z[i]) - np.asarray(th[i]) @ np.asarray(phi[i])) / psi2
        Pphi = np.asarray(P[i]) @ np.asarray(phi[i])
        np.testing.assert_allclose(
            LeastSquares(mu=0.1, P0=2.0).rate(th[i], P[i], z[i], phi[i])[0],
            np.outer(eps, Pphi),
            rtol=1e-12,
        )
        np.testing.assert_allclose(dP_i, -np.outer(Pphi, Pphi) / psi2, rtol=1e-12)
    np.testing.assert_allclose(
        est.prediction_error(th, z, phi) * (1 + jnp.sum(phi**2, -1))[:, None],
        z - jnp.einsum("ajk,ak->aj", th, phi),
        rtol=1e-13,
    )


@settings(max_examples=8, deadline=None)
@given(
    M1=st.floats(0.05, 0.7),
    ratio=st.floats(0.05, 0.99),
    corner=st.tuples(st.sampled_from([-1.0, 1.0]), st.sampled_from([-1.0, 1.0])),
    diag_far=st.floats(0.0, 50.0),
    logP0=st.floats(0.0, 3.5),
)
def test_ls_with_beta_projection_keeps_beta_hat_in_S_and_nonsingular(
    M1, ratio, corner, diag_far, logP0
):
    """Hostile starts (corners of S, far diagonals) and large P0: beta_hat in S at every step."""
    S = BetaRowSet([1.0, 1.0], [M1, M1], [ratio * M1, ratio * M1])
    M2 = ratio * M1
    theta0 = jnp.array([[-5.0, M1 + diag_far, corner[0] * M2], [7.0, corner[1] * M2, M1]])
    est = LeastSquares(mu=0.05, P0=10.0**logP0, projection=S)
    _, rec, _ = _ls_run(est, u_pe, theta0, T=3.0, dt=2.5e-4)
    assert rec["finite"].all()
    assert bool(jnp.all(S.contains(jnp.asarray(rec["beta"])))) and rec["inside"].all()
    print(f"hostile: min|det| {rec['absdet'].min():.4g} >= bound {float(S.det_bound()):.4g}")
    det_bound = float(S.det_bound())  # (M1 - M2)^2 for m = 2
    assert rec["absdet"].min() >= det_bound * (1 - 1e-9)
    assert rec["smin"].min() >= float(S.sigma_min_bound()) * (1 - 1e-9)
    assert np.mean(rec["g"] == 0.0) > 0.05  # the projection was active on a boundary


def test_ls_bad_inputs():
    for mu in (0.0, -1.0, float("nan")):
        with pytest.raises(FormationError, match=r"^estimator\.mu"):
            LeastSquares(mu=mu)
    with pytest.raises(FormationError, match=r"^estimator\.P0: must be positive definite"):
        LeastSquares(P0=jnp.diag(jnp.array([1.0, -1.0, 1.0])))
    with pytest.raises(FormationError, match=r"^estimator\.P0: must be symmetric"):
        LeastSquares(P0=jnp.array([[1.0, 0.5], [0.0, 1.0]]))
    with pytest.raises(FormationError, match=r"^estimator\.P0: must be > 0"):
        LeastSquares(P0=0.0)
    with pytest.raises(FormationError, match=r"^estimator\.P0: lambda_min"):
        LeastSquares(mu=1.0, P0=0.5, reset_to="P0")
    with pytest.raises(FormationError, match=r"^estimator\.reset_to"):
        LeastSquares(reset_to="zero")
    with pytest.raises(FormationError, match=r"^estimator\.projection"):
        LeastSquares(projection="box")
    with pytest.raises(FormationError, match=r"^estimator\.theta_hat0: beta_hat\(0\) is singular"):
        LeastSquares().init(jnp.array([[0.0, 1.0, 2.0], [0.0, 2.0, 4.0]]))
    S = BetaRowSet([1.0, 1.0], [0.5, 0.5], [0.4, 0.4])
    with pytest.raises(
        FormationError,
        match=r"^estimator\.theta_hat0: beta_hat\(0\): entry \[1, 2\] = 0.45 is outside "
        r"\[-0.4, 0.4\]",
    ):
        LeastSquares(projection=S).init(THETA0)  # beta_hat_21 = 0.02 fine, beta_hat_12 = 0.45 > 0.4
    with pytest.raises(FormationError, match=r"^estimator\.theta_hat0: shape"):
        LeastSquares().init(jnp.zeros((2, 2)))
    with pytest.raises(FormationError, match=r"^estimator\.P0: shape"):
        LeastSquares(P0=jnp.eye(4)).init(THETA0)


def test_ls_settings_are_checked_in_one_place():
    """LeastSquares(**values) checks them with LeastSquaresSettings, which a law's Params
    reuse; settings checked already (settings=, a law's) are not checked again and build the
    same estimator."""
    values = dict(mu=0.1, P0=2.0, reset_to="P0", forgetting=0.5, rho_max=4.0)
    settings_ = LeastSquaresSettings(**values)
    assert eqx.tree_equal(LeastSquares(**values), LeastSquares(settings=settings_))
    with pytest.raises(ValidationError):
        LeastSquaresSettings(mu=0.0)
    with pytest.raises(FormationError, match=r"^estimator: give the settings or their values"):
        LeastSquares(settings=settings_, mu=1.0)
    with pytest.raises(FormationError, match=r"^estimator\.rho_max: must be > mu = 1.0"):
        LeastSquares(mu=1.0, rho_max=0.5)
    with pytest.raises(FormationError, match=r"^estimator\.P0: lambda_max\(P0\) = 5 > rho_max"):
        LeastSquares(P0=5.0, rho_max=4.0)
    with pytest.raises(FormationError, match=r"^estimator\.forgetting: must be >= 0"):
        LeastSquares(forgetting=-0.1)
    with pytest.raises(FormationError, match=r"^estimator\.resetto: unknown field"):
        LeastSquares(resetto="P0")


def test_checked_components_check_only_how_their_values_fit():
    """checked=True: the caller (a law's Params) checked each value; what relates them to
    one another or to the other arguments is still checked, once."""
    with pytest.raises(FormationError, match=r"^beta_set\.M2: projection bounds contradict"):
        BetaRowSet([1, 1, 1], [1.0, 1.0, 1.0], [0.5, 0.4, 0.4], checked=True)
    with pytest.raises(FormationError, match=r"^beta_set\.M1: .* must both fit the 3 rows"):
        BetaRowSet([1, 1, 1], [1.0, 1.0], [0.1, 0.1], checked=True)
    assert eqx.tree_equal(
        BetaRowSet([1, -1], [0.7, 1.0], [0.5, 0.6], checked=True),
        BetaRowSet([1, -1], [0.7, 1.0], [0.5, 0.6]),
    )
    assert eqx.tree_equal(BallSet([0.0, 0.0], 3.0, checked=True), BallSet([0.0, 0.0], 3.0))
    assert eqx.tree_equal(LowPassFilter(2, 5.0, checked=True), LowPassFilter(2, 5.0))
    with pytest.raises(FormationError, match=r"^filter\.order"):
        LowPassFilter(0, 5.0, checked=True)  # the order is not a checked value
