"""Delay and sampling margins of the regulation law (3.24)-(3.27): closed forms, references."""

from __future__ import annotations

import control
import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.optimize
import scipy.special

import formationkit  # noqa: F401  (float64)
from formationkit.analysis.margins import (
    bisect_margin,
    delay_margin,
    growth_rate,
    is_stable_run,
    position_jacobian,
    regulation_closed_loop,
    sampled_closed_loop,
    sampled_spectral_radius,
    sampling_margin,
    scenario_jacobian,
)
from formationkit.control.regulation import (
    regulation_chain,
    regulation_gain,
    regulation_input_matrix,
)
from formationkit.errors import FormationError
from formationkit.scenarios import load_scenario, resolve
from formationkit.scenarios.build import build

GAINS = [10.0, 6.0, 8.0, 10.0, 12.0]  # section 3.5.2
FIG35 = [(2, 1), (3, 1), (3, 2), (4, 2), (4, 3), (5, 3), (5, 4)]
TAU_FIG36 = np.pi / (2 * 12)  # pi / (2 k_max)
T_FIG36 = 2 / 12  # 2 / k_max
I2, Z2 = np.eye(2), np.zeros((2, 2))


@pytest.fixture(scope="module")
def fig36():
    source, text = resolve("fig3.6")
    return build(load_scenario(text, source), source)


# ----- (3.27) and the implemented loop ------------------------------------------------


def test_closed_loop_is_eq_3_27_block_by_block_and_b_times_k():
    k1, k2, k3, k4, k5 = GAINS
    typed = np.block(  # (3.27) as printed, N = 5
        [
            [-k1 * I2, Z2, Z2, Z2, Z2],
            [-k1 * I2, -k2 * I2, Z2, Z2, Z2],
            [Z2, k2 * I2, -k3 * I2, Z2, Z2],
            [Z2, Z2, k3 * I2, -k4 * I2, Z2],
            [Z2, Z2, Z2, k4 * I2, -k5 * I2],
        ]
    )
    bk = regulation_closed_loop(GAINS)
    np.testing.assert_array_equal(bk, typed)
    chain = regulation_chain(FIG35)  # the project's B (3.20) and K (3.25)
    product = regulation_input_matrix(chain, 5) @ regulation_gain(GAINS)
    np.testing.assert_array_equal(bk, product)
    assert regulation_closed_loop([1, 2, 3], dim=3).shape == (9, 9)


def test_fig36_jacobian_is_similar_to_eq_3_27(fig36):
    loop, (x0, z0) = fig36.loop, fig36.state0
    jac = position_jacobian(loop, fig36.state0)
    assert jac.shape == (10, 10)
    # affine in the positions: the same Jacobian at another time and another state
    moved = ({"position": x0["position"] + jnp.arange(10.0).reshape(5, 2)}, z0)
    np.testing.assert_allclose(position_jacobian(loop, moved, t=3.7), jac, atol=1e-12)
    # eigenvalues -k_i, each twice: J is lower triangular with -k_i on the diagonal
    assert not np.any(np.triu(jac, 1))
    np.testing.assert_array_equal(np.diag(jac), np.repeat(-np.asarray(GAINS), 2))
    bk = regulation_closed_loop(GAINS)
    np.testing.assert_allclose(
        np.sort_complex(np.linalg.eigvals(jac)), np.sort_complex(np.linalg.eigvals(bk)), atol=1e-9
    )

    # zeta = S p + c(t) (3.13), (3.16)-(3.17) from the law itself: S J S^-1 = BK (3.27)
    def zeta(p):
        x = {"position": p}
        return loop.law.zeta(0.0, loop.observe(0.0, x))

    s = np.asarray(jax.jacfwd(zeta)(x0["position"])).reshape(10, 10)
    np.testing.assert_allclose(s @ jac @ np.linalg.inv(s), bk, atol=1e-12)
    np.testing.assert_array_equal(scenario_jacobian("fig3.6"), jac)
    # k_1 = k_4 = 10: -10 has multiplicity 4 but 2 eigenvectors (a Jordan block per axis)
    for m in (jac, bk):
        shifted = m + 10 * np.eye(10)
        assert np.linalg.matrix_rank(shifted) == 8
        assert np.linalg.matrix_rank(shifted @ shifted) == 6


# ----- delay margin --------------------------------------------------------------------


def test_delay_margin_of_fig36_is_pi_over_2_kmax(fig36):
    jac = position_jacobian(fig36.loop, fig36.state0)
    assert delay_margin(jac) == pytest.approx(TAU_FIG36, rel=1e-14)
    assert delay_margin(regulation_closed_loop(GAINS)) == pytest.approx(np.pi / 24, rel=1e-14)
    assert delay_margin(np.diag([-0.5, -2.0])) == pytest.approx(np.pi / 4, rel=1e-14)


def test_delay_margin_equals_python_control_phase_margin_over_crossover():
    # mode -k: x' = -k x(t - tau) is k e^{-s tau} / s in unity negative feedback
    taus = []
    for k in GAINS:
        _, pm, _, wcp = control.margin(control.tf([k], [1.0, 0.0]))
        taus.append(np.deg2rad(pm) / wcp)
    assert min(taus) == pytest.approx(delay_margin(regulation_closed_loop(GAINS)), rel=1e-9)


def _lambert_margin(lam: complex) -> float:
    """Delay at which the rightmost root of s = lam e^{-s tau} (Lambert W branches) has Re 0."""

    def rightmost(tau):
        return max((scipy.special.lambertw(lam * tau, b) / tau).real for b in range(-6, 7))

    return scipy.optimize.brentq(rightmost, 1e-9, np.pi / abs(lam), xtol=1e-14)


def _rotation_block(lam: complex) -> np.ndarray:
    return np.array([[lam.real, -lam.imag], [lam.imag, lam.real]])


def test_delay_margin_of_complex_eigenvalues_matches_lambert_w():
    rng = np.random.default_rng(3)
    for lams in ([-3 + 4j, -0.5 + 0.1j], [-1 + 10j, -7 + 0j], [-2 + 2j, -0.2 + 3j]):
        blocks = [_rotation_block(lam) if lam.imag else np.array([[lam.real]]) for lam in lams]
        d = np.zeros((sum(len(b) for b in blocks),) * 2)
        i = 0
        for b in blocks:
            d[i : i + len(b), i : i + len(b)] = b
            i += len(b)
        q = rng.normal(size=d.shape)
        a = q @ d @ np.linalg.inv(q)  # full, non-triangular
        expected = min(_lambert_margin(lam) for lam in lams)
        assert delay_margin(a) == pytest.approx(expected, rel=1e-8)
    # hand value: lam = -1 + i: |lam| = sqrt 2, arg(-lam) = -pi/4 -> (pi/4) / sqrt 2
    assert delay_margin(_rotation_block(-1 + 1j)) == pytest.approx(np.pi / 4 / np.sqrt(2))


def test_delay_margin_of_complex_mode_matches_pade_closed_loop_in_python_control():
    lam = -3 + 4j
    a = _rotation_block(lam)
    tau = delay_margin(a)

    def rightmost_pole(delay):
        num, den = control.pade(delay, 10)
        pade = control.tf2ss(control.tf(num, den))
        delays = control.append(pade, pade)  # each measurement delayed
        plant = control.ss(np.zeros((2, 2)), np.eye(2), np.eye(2), np.zeros((2, 2)))
        loop = control.feedback(plant, control.ss([], [], [], a) * delays, sign=+1)
        return float(np.max(loop.poles().real))

    assert rightmost_pole(0.98 * tau) < 0 < rightmost_pole(1.02 * tau)


def test_defective_matrix_has_the_margin_of_its_eigenvalues():
    jordan = np.array([[-2.0, 1.0], [0.0, -2.0]])
    assert delay_margin(jordan) == np.pi / 4
    q = np.array([[1.0, 2.0], [3.0, 1.0]])
    mixed = q @ jordan @ np.linalg.inv(q)  # not triangular: eigenvalues to ~sqrt(eps)
    assert delay_margin(mixed) == pytest.approx(np.pi / 4, rel=1e-6)
    for factor, sign in ((0.98, -1), (1.02, 1)):
        t, x = simulate_delay(mixed, factor * np.pi / 4, 150.0, [1.0, 0.0])
        assert np.sign(growth_rate(t, x)) == sign


def simulate_delay(a, tau, duration, x0, per_delay=200):
    """x'(t) = A x(t - tau), x = x0 on [-tau, 0], trapezoid on a grid of tau / per_delay.

    The rate over the next delay needs only the last delay of the state, so one block of
    ``per_delay`` steps is a cumulative sum (method of steps).
    """
    a = np.asarray(a, dtype=float)
    h = tau / per_delay
    hist = np.tile(np.asarray(x0, dtype=float), (per_delay + 1, 1))  # x_{n-m} .. x_n
    out = [hist[-1:]]
    for _ in range(int(np.ceil(duration / tau))):
        f = hist @ a.T
        new = hist[-1] + np.cumsum(0.5 * h * (f[:-1] + f[1:]), axis=0)
        out.append(new)
        hist = np.vstack([hist[-1:], new])
    x = np.vstack(out)
    return h * np.arange(len(x)), x


def test_simulated_delay_equation_is_stable_just_below_the_margin_only():
    bk = regulation_closed_loop(GAINS)
    x0 = np.linspace(1.0, -1.0, 10)
    for factor, sign in ((0.99, -1), (1.01, 1)):
        t, x = simulate_delay(bk, factor * TAU_FIG36, 60.0, x0)
        assert np.sign(growth_rate(t, x)) == sign
    # the growth rate is that of the rightmost characteristic root (Lambert W, k = 12)
    t, x = simulate_delay(bk, 1.01 * TAU_FIG36, 60.0, x0)
    tau = 1.01 * TAU_FIG36
    root = (scipy.special.lambertw(-12 * tau, 0) / tau).real
    assert growth_rate(t, x) == pytest.approx(root, rel=2e-2)


def test_bisection_of_simulated_delay_equation_recovers_the_margin():
    bk = regulation_closed_loop(GAINS)
    x0 = np.linspace(1.0, -1.0, 10)

    def stable(tau):
        return is_stable_run(*simulate_delay(bk, tau, 60.0, x0))

    lo, hi = bisect_margin(stable, 0.05, 0.3, 1e-4)
    assert hi - lo <= 1e-4
    assert lo - 1e-6 <= TAU_FIG36 <= hi + 1e-6


# ----- sampling margin -----------------------------------------------------------------


def test_sampling_margin_of_single_integrators_is_2_over_kmax(fig36):
    jac = position_jacobian(fig36.loop, fig36.state0)
    zero, eye = np.zeros((10, 10)), np.eye(10)
    assert sampling_margin(zero, eye, jac) == pytest.approx(T_FIG36, abs=1e-11)
    assert sampling_margin(zero, eye, regulation_closed_loop(GAINS)) == pytest.approx(
        T_FIG36, abs=1e-11
    )
    for period in (0.05, 0.1, 0.16, 0.2):  # I + T J: eigenvalues 1 - T k_i
        expected = np.max(np.abs(1 - period * np.asarray(GAINS)))
        assert sampled_spectral_radius(zero, eye, jac, period) == pytest.approx(expected)
    np.testing.assert_allclose(sampled_closed_loop(zero, eye, jac, 0.1), eye + 0.1 * jac)
    # a complex mode: |1 + T lam| = 1 at T = -2 Re(lam) / |lam|^2
    lam = -3 + 4j
    assert sampling_margin(np.zeros((2, 2)), np.eye(2), _rotation_block(lam)) == pytest.approx(
        6 / 25, abs=1e-11
    )


def test_sampling_margin_of_a_stable_scalar_plant():
    # x' = -x + u, u = k x_j: z = e^{-T} + k (1 - e^{-T})
    assert sampling_margin([[-1.0]], [1.0], [[-3.0]]) == pytest.approx(np.log(2), abs=1e-11)
    assert sampling_margin([[-1.0]], [1.0], [[-0.1]]) == np.inf  # z in (-0.1, 1) for all T
    assert sampling_margin([[-1.0]], [1.0], [[-3.0]], t_max=0.5) == np.inf
    assert sampling_margin([[-1.0]], [1.0], [[-3.0]], per_octave=3) == pytest.approx(np.log(2))


DOUBLE = np.array([[0.0, 1.0], [0.0, 0.0]]), np.array([0.0, 1.0])


@pytest.mark.parametrize(
    ("kp", "kd", "expected"),
    [
        # Jury on z^2 - (2 - kd T - kp T^2 / 2) z + (1 - kd T + kp T^2 / 2): stable iff
        # T < 2 / kd (z = -1), T < 2 kd / kp (|z| = 1) and 2 - kd T + kp T^2 / 2 > 0
        (2.0, 1.0, 1.0),  # 2 kd / kp = 1 < 2 / kd = 2: a complex pair leaves at T = 1
        (1.0, 3.0, 2.0 / 3.0),  # 2 / kd = 2/3 < (kd - sqrt(kd^2 - 4 kp)) / kp = 0.76 < 6
    ],
)
def test_sampling_margin_of_a_double_integrator_matches_the_jury_closed_form(kp, kd, expected):
    a, b = DOUBLE
    k = [-kp, -kd]
    assert sampling_margin(a, b, k) == pytest.approx(expected, abs=1e-11)
    period = 0.3
    hand = np.array(
        [[1 - kp * period**2 / 2, period - kd * period**2 / 2], [-kp * period, 1 - kd * period]]
    )
    np.testing.assert_allclose(sampled_closed_loop(a, b, k, period), hand, atol=1e-14)
    assert sampled_spectral_radius(a, b, k, expected) == pytest.approx(1.0, abs=1e-9)


def simulate_sampled(a, b, k, period, duration, x0, substeps=8):
    """x' = A x + B u with u = K x(t_j) held over each period, RK4 between the samples."""
    a, b, k = np.asarray(a), np.asarray(b).reshape(len(a), -1), np.atleast_2d(k)
    h = period / substeps
    x = np.asarray(x0, dtype=float)
    out = [x]
    for _ in range(int(np.ceil(duration / period))):
        u = b @ (k @ x)

        def f(y, u=u):
            return a @ y + u

        for _ in range(substeps):
            s1 = f(x)
            s2 = f(x + 0.5 * h * s1)
            s3 = f(x + 0.5 * h * s2)
            x = x + h / 6 * (s1 + 2 * s2 + 2 * s3 + f(x + h * s3))
        out.append(x)
    return period * np.arange(len(out)), np.array(out)


def test_bisection_of_simulated_sampled_double_integrator_recovers_the_margin():
    a, b = DOUBLE
    k = [-1.0, -3.0]

    def stable(period):
        return is_stable_run(*simulate_sampled(a, b, k, period, 200.0, [1.0, 0.0]))

    lo, hi = bisect_margin(stable, 0.3, 1.0, 1e-4)
    assert lo <= 2 / 3 <= hi
    # the complex crossing (kp = 2, kd = 1, T* = 1): decay below, growth above
    for factor, sign in ((0.97, -1), (1.03, 1)):
        t, x = simulate_sampled(a, b, [-2.0, -1.0], factor, 400.0, [1.0, 0.0])
        assert np.sign(growth_rate(t, x, chunks=4)) == sign


def test_bisection_of_the_implemented_loop_under_zero_order_hold(fig36):
    """fig3.6's loop evaluated at t_j = j T, its command held: the plant integrates exactly."""
    loop, (x0, z0) = fig36.loop, fig36.state0
    command = jax.jit(lambda t, p: loop.rate_with(t, ({"position": p}, z0), {})[0]["position"])
    bump = jnp.asarray(np.linspace(0.5, -0.5, 10).reshape(5, 2))

    def run(period, p, duration=30.0):
        out = [np.asarray(p)]
        for j in range(int(np.ceil(duration / period))):
            p = p + period * command(j * period, p)  # single integrators: exact over [t_j, t_j+T)
            out.append(np.asarray(p))
        return period * np.arange(len(out)), np.array(out)

    def stable(period):
        t, p = run(period, x0["position"])
        _, q = run(period, x0["position"] + bump)
        return is_stable_run(t, q - p)

    lo, hi = bisect_margin(stable, 0.1, 0.2, 1e-4)
    assert lo <= T_FIG36 <= hi


# ----- bisection and growth rate -------------------------------------------------------


def test_bisect_margin_brackets_a_known_threshold_and_refuses_bad_brackets():
    calls = []

    def stable(value):
        calls.append(value)
        return value < np.sqrt(2)

    lo, hi = bisect_margin(stable, 0.0, 4.0, 1e-6)
    assert lo < np.sqrt(2) <= hi and hi - lo <= 1e-6
    assert len(calls) == 2 + int(np.ceil(np.log2(4.0 / 1e-6)))
    with pytest.raises(FormationError, match=r"^lo: must be a stable value, is_stable\(2.0\)"):
        bisect_margin(stable, 2.0, 4.0, 1e-3)
    with pytest.raises(FormationError, match=r"^hi: must be an unstable value, is_stable\(1.0\)"):
        bisect_margin(stable, 0.0, 1.0, 1e-3)
    with pytest.raises(FormationError, match=r"^hi: must exceed lo = 3.0, got 1.0$"):
        bisect_margin(stable, 3.0, 1.0, 1e-3)
    with pytest.raises(FormationError, match=r"^resolution: must be > 0, got 0.0$"):
        bisect_margin(stable, 0.0, 4.0, 0.0)
    with pytest.raises(FormationError, match=r"^lo: must be a finite number, got nan$"):
        bisect_margin(stable, float("nan"), 4.0, 1e-3)


def test_growth_rate_of_known_signals():
    t = np.linspace(0.0, 40.0, 8001)
    # window maxima land up to a half period (0.6 s) from the windows' ends: a ~1 % bias
    assert growth_rate(t, np.exp(0.3 * t) * np.cos(5 * t)) == pytest.approx(0.3, rel=2e-2)
    two = np.stack([np.exp(-0.5 * t) * np.sin(3 * t), 0.1 * np.exp(-2 * t)], axis=1)
    assert growth_rate(t, two) == pytest.approx(-0.5, rel=4e-2)  # half period 1 s
    assert abs(growth_rate(t, np.cos(2 * t) + 0.1 * np.exp(-t))) < 1e-2  # bounded, forced
    assert growth_rate(t, np.where(t > 30, np.nan, 1.0)) == np.inf
    assert growth_rate(t, np.zeros_like(t)) == -np.inf
    assert is_stable_run(t, np.exp(-0.1 * t)) and not is_stable_run(t, np.exp(0.01 * t))
    with pytest.raises(FormationError, match=r"^t: must be 1-D and increasing"):
        growth_rate(t[::-1], t)
    with pytest.raises(FormationError, match=r"^error: expected leading length 8001, got \(3,\)$"):
        growth_rate(t, np.ones(3))
    with pytest.raises(FormationError, match=r"^tail: must be in \(0, 1\], got 0$"):
        growth_rate(t, t, tail=0)
    with pytest.raises(FormationError, match=r"^chunks: must be an integer >= 2, got 1$"):
        growth_rate(t, t, chunks=1)


# ----- bad input -----------------------------------------------------------------------


def test_bad_input_is_refused_in_one_line_naming_the_argument():
    cases = [
        (lambda: delay_margin(np.ones((2, 3))), r"^a: must be a non-empty square matrix"),
        (lambda: delay_margin(np.diag([-1.0, 0.5])), r"^a: must be Hurwitz, got .* = 0\.5$"),
        (lambda: delay_margin(np.zeros((2, 2))), r"^a: must be Hurwitz, got .* = 0$"),
        (lambda: delay_margin([[np.nan]]), r"^a: must be finite"),
        (
            lambda: sampled_closed_loop([[0.0]], [1.0], [[-1.0]], 0.0),
            r"^period: must be > 0, got 0\.0$",
        ),
        (
            lambda: sampled_spectral_radius([[0.0]], [1.0], [[-1.0]], -0.1),
            r"^period: must be > 0, got -0\.1$",
        ),
        (
            lambda: sampling_margin(np.zeros((2, 2)), np.eye(2), np.eye(2)),
            r"^a_plant \+ b_plant @ k: must be Hurwitz, got .* = 1$",
        ),
        (
            lambda: sampling_margin(np.zeros((2, 2)), np.eye(3), -np.eye(2)),
            r"^b_plant: expected shape \(2, m\), got \(3, 3\)$",
        ),
        (
            lambda: sampling_margin(np.zeros((2, 2)), np.eye(2), -np.eye(3)),
            r"^k: expected shape \(2, 2\), got \(3, 3\)$",
        ),
        (
            lambda: sampling_margin([[-1.0]], [1.0], [[-3.0]], t_max=-1.0),
            r"^t_max: must be > 0, got -1\.0$",
        ),
        (lambda: regulation_closed_loop([10, -1, 3]), r"^gains\[2\]: must be > 0 \(3\.26\)"),
        (lambda: regulation_closed_loop([10, 6], dim=0), r"^dim: must be a positive integer"),
        (
            lambda: position_jacobian(None, ({"position": 0, "velocity": 0}, {})),
            r"^state: the plant state must be only 'position', got \['position', 'velocity'\]$",
        ),
    ]
    for call, pattern in cases:
        with pytest.raises(FormationError, match=pattern) as info:
            call()
        assert "\n" not in str(info.value)
