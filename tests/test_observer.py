"""Linear law (4.15) and Luenberger observer (4.19): the spectrum of (4.21), closed-loop decay
against expm(A_T t), the DC gain of a constant theta_tilde^T phi_bar, the misprinted plus sign
of the section 4.5 listing, and construction errors.

A_T, A, A_o are written here by hand from the definitions of section 4.3.2 (numpy), not taken
from the module; the module's functions enter only through simulation and jax.jacfwd.
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.linalg

import formationkit  # noqa: F401  (float64)
from formationkit.dynamics.brunovsky import Brunovsky
from formationkit.dynamics.plant import ANY_DERIVATIVE
from formationkit.errors import FormationError
from formationkit.estimation.observer import (
    DEFAULT_OBSERVER_SPEEDUP,
    TrackingObserver,
    controller_gain_from_poles,
    controller_poles,
    hurwitz_gain,
    observer_gain_from_poles,
)
from formationkit.sensing import Sensor
from formationkit.sim import ClosedLoop, simulate
from formationkit.sim.solvers import RK4
from formationkit.variables import Variable
from tests.laws import BareLaw

C_THESIS = [25.0, 15.0]  # c0, c1 of section 4.5
BETA_FIG45 = np.array([[0.8, 0.5], [0.5, 1.5]])


def hand_matrices(c, h):
    """A = A_c - b c^T, A_o = A_c - h c_c^T, A_T of (4.21) in the state [E; E_tilde]."""
    r = len(c)
    a_c = np.diag(np.ones(r - 1), 1)
    b = np.zeros((r, 1))
    b[-1] = 1.0
    c_c = np.zeros((1, r))
    c_c[0, 0] = 1.0
    a = a_c - b @ np.asarray(c, float)[None]
    a_o = a_c - np.asarray(h, float)[:, None] @ c_c
    a_t = np.block([[a, -b @ np.asarray(c, float)[None]], [np.zeros((r, r)), a_o]])
    return a, a_o, a_t, np.vstack([-b, b])[:, 0]


def test_thesis_gains_give_the_stated_polynomial():
    """c1 = 15, c0 = 25: Delta(s) = s^2 + 15 s + 25, roots (-15 -+ sqrt(125)) / 2."""
    obs = TrackingObserver(C_THESIS)
    roots_c, roots_h = obs.poles()
    expected = np.sort([(-15 - np.sqrt(125)) / 2, (-15 + np.sqrt(125)) / 2])
    np.testing.assert_allclose(np.sort(roots_c.real), expected, rtol=1e-12)
    np.testing.assert_allclose(expected, [-13.0902, -1.9098], atol=1e-4)
    # default observer: 5x the controller poles, s^2 + 75 s + 625
    np.testing.assert_allclose(np.sort(roots_h.real), DEFAULT_OBSERVER_SPEEDUP * expected)
    np.testing.assert_allclose(obs.h, [75.0, 625.0], rtol=1e-12)


def test_h_ordering_gives_delta_h():
    """h = [h_{r-1}, ..., h_0]: A_c - h c_c^T has char. polynomial s^r + h_{r-1} s^{r-1} + ..."""
    h = observer_gain_from_poles([-3.0, -4.0, -5.0])
    np.testing.assert_allclose(h, [12.0, 47.0, 60.0])
    _, a_o, _, _ = hand_matrices([1.0, 2.0, 3.0], h)
    np.testing.assert_allclose(np.poly(a_o), [1.0, 12.0, 47.0, 60.0], atol=1e-10)
    np.testing.assert_allclose(controller_gain_from_poles([-1.0, -2.0, -3.0]), [6.0, 11.0, 6.0])


@pytest.mark.parametrize(
    "obs",
    [
        TrackingObserver(C_THESIS),
        TrackingObserver(C_THESIS, [20.0, 96.0]),  # observer poles -8, -12
        TrackingObserver.from_poles([-1.0, -2.0, -3.0]),
        TrackingObserver.from_poles([-1 + 1j, -1 - 1j, -2.0], [-6.0, -7.0, -8.0]),
    ],
)
def test_error_system_spectrum_is_delta_and_delta_h(obs):
    """Jacobian of (E, E_hat)' built from the module's nu and rate = roots of Delta, Delta_h."""
    r = obs.order
    c, h = np.asarray(obs.c), np.asarray(obs.h)

    def field(x):
        E, E_hat = x[:r], x[r:]
        nu = obs.nu(E_hat, 0.0)
        e_r = nu - 0.0  # (4.14) with theta_tilde = 0 and p*^(r) = 0
        dE = jnp.concatenate([E[1:], e_r[None]])
        return jnp.concatenate([dE, obs.rate(E_hat, E[0], nu, 0.0)])

    jac = np.asarray(jax.jacfwd(field)(jnp.zeros(2 * r)))
    expected = np.concatenate([np.roots(np.r_[1.0, c[::-1]]), np.roots(np.r_[1.0, h])])
    np.testing.assert_allclose(
        np.sort_complex(np.linalg.eigvals(jac)), np.sort_complex(expected), atol=1e-7
    )
    # the same system in [E; E_tilde] coordinates is the hand-built A_T of (4.21)
    T = np.block([[np.eye(r), np.zeros((r, r))], [-np.eye(r), np.eye(r)]])
    _, _, a_t, _ = hand_matrices(c, h)
    np.testing.assert_allclose(T @ jac @ np.linalg.inv(T), a_t, atol=1e-10)
    np.testing.assert_allclose(obs.matrices()["A_T"], a_t, atol=1e-12)


class ObserverLaw(BareLaw):
    """(4.6) with estimates alpha_hat, beta_hat, (4.15) and (4.19) per agent and channel.

    p*_ij(t) = offset + amp sin(w t + phase); its k-th derivative in closed form. A plus_sign
    law uses the listing's nu = p*^(r) + c^T E_hat instead of (4.15).
    """

    input = ANY_DERIVATIVE
    variables = {
        "E_hat": Variable(
            ("agent", "axis", "derivative"), "m", "observer estimates E_hat of (4.19)"
        )
    }

    obs: TrackingObserver
    alpha_hat: jax.Array
    beta_hat: jax.Array
    ref: tuple
    plus_sign: bool = eqx.field(static=True)

    def __init__(self, obs, alpha_hat, beta_hat, ref, plus_sign=False):
        self.obs, self.plus_sign = obs, plus_sign
        self.alpha_hat, self.beta_hat = jnp.asarray(alpha_hat), jnp.asarray(beta_hat)
        self.ref = tuple(jnp.broadcast_to(jnp.asarray(v, float), self.alpha_hat.shape) for v in ref)
        self.n_agents = self.alpha_hat.shape[0]

    def p_star(self, t, k):
        offset, amp, w, phase = self.ref
        return (k == 0) * offset + amp * w**k * jnp.sin(w * t + phase + k * jnp.pi / 2)

    def init(self, y0):
        return {"E_hat": jnp.zeros((*y0.own_position.shape, self.obs.order))}

    def _nu(self, t, z):
        p_r = self.p_star(t, self.obs.order)
        if self.plus_sign:
            return p_r + z["E_hat"] @ self.obs.c
        return self.obs.nu(z["E_hat"], p_r)

    def command(self, t, y, z):
        rhs = -self.alpha_hat + self._nu(t, z)
        return jnp.linalg.solve(self.beta_hat, rhs[..., None])[..., 0]  # eq. (4.6)

    def rate(self, t, y, z):
        e = y.own_position - self.p_star(t, 0)
        p_r = self.p_star(t, self.obs.order)
        return {"E_hat": self.obs.rate(z["E_hat"], e, self._nu(t, z), p_r)}

    def record(self, t, y, z):
        return {"E_hat": z["E_hat"]}


def _error_run(obs, t1, dt, alpha, alpha_hat, ref, p_shift, plus_sign=False):
    """Two agents, m = 2, beta = the fig4.5 matrix known exactly; returns t, E, E_tilde."""
    r = obs.order
    plant = Brunovsky(2, r, 2, alpha.tolist(), BETA_FIG45)
    law = ObserverLaw(obs, alpha_hat, np.broadcast_to(BETA_FIG45, (2, 2, 2)), ref, plus_sign)
    names = ["position", "velocity", *(f"x{k}" for k in range(3, r + 1))]
    x0 = {n: np.asarray(law.p_star(0.0, k)) for k, n in enumerate(names)}
    x0["position"] = x0["position"] + p_shift
    loop = ClosedLoop(plant, Sensor(2), law)
    state0 = loop.initial_state(plant.initial_state(x0.pop("position"), x0.pop("velocity"), **x0))
    traj = simulate(loop, state0, t1, dt, solver=RK4(), save_dt=10 * dt)
    t = traj.time
    E = np.stack(
        [traj[n] - np.asarray(jax.vmap(law.p_star, (0, None))(t, k)) for k, n in enumerate(names)],
        axis=-1,
    )
    return t, E, traj["E_hat"] - E


REF = ([1.0, -2.0], [0.5, 1.0], [1.0, 0.7], [0.0, 0.3])
ALPHA = np.array([[0.1, 0.2], [-0.3, 0.05]])


@pytest.mark.parametrize(
    ("obs", "windows"),
    [
        (TrackingObserver(C_THESIS), ((3.0, 7.0), (0.5, 1.5))),
        (TrackingObserver.from_poles([-1.0, -4.0, -6.0]), ((5.0, 9.0), (1.0, 2.5))),
    ],
)
def test_exact_dynamics_decay_at_the_slowest_pole(obs, windows):
    """theta_tilde = 0: [E; E_tilde](t) = expm(A_T t) [E0; E_tilde0]; log-slopes = slowest poles."""
    shift = np.array([[0.4, -0.3], [-0.2, 0.5]])
    t, E, Et = _error_run(obs, 9.0, 1e-3, ALPHA, ALPHA, REF, shift)
    c, h = np.asarray(obs.c), np.asarray(obs.h)
    _, _, a_t, _ = hand_matrices(c, h)
    x0 = np.concatenate([E[0], Et[0]], axis=-1)  # (2, 2, 2r)
    closed = np.stack([scipy.linalg.expm(a_t * s) @ x0[..., None] for s in t])[..., 0]
    np.testing.assert_allclose(np.concatenate([E, Et], -1), closed, rtol=1e-6, atol=1e-6)
    slow_c, slow_h = (float(np.max(p.real)) for p in obs.poles())
    for err, (a, b), rate in ((E, windows[0], slow_c), (Et, windows[1], slow_h)):
        sel = (t >= a) & (t <= b)
        norm = np.linalg.norm(err[sel].reshape(sel.sum(), -1), axis=-1)
        slope = np.polyfit(t[sel], np.log(norm), 1)[0]
        np.testing.assert_allclose(slope, rate, rtol=2e-3)
    assert np.abs(E[-1]).max() < 1e-3 * np.abs(E[0]).max()


def test_constant_disturbance_gives_the_dc_gain():
    """alpha_hat = alpha + d: theta_tilde^T phi_bar = d; steady state = -A_T^{-1} [-b; b] d."""
    obs = TrackingObserver(C_THESIS)
    d = np.array([[0.5, -1.0], [2.0, 0.25]])
    ref = ([1.0, -2.0], [0.0, 0.0], [1.0, 1.0], [0.0, 0.0])  # constant p*
    t, E, Et = _error_run(obs, 16.0, 2e-3, ALPHA, ALPHA + d, ref, np.zeros((2, 2)))
    _, _, a_t, g = hand_matrices(C_THESIS, [75.0, 625.0])
    steady = -np.linalg.solve(a_t, g)  # per unit d
    np.testing.assert_allclose(E[-1], d[..., None] * steady[:2], atol=1e-9)
    np.testing.assert_allclose(Et[-1], d[..., None] * steady[2:], atol=1e-9)
    # r = 2 by hand: E_tilde = [d/h0, h1 d/h0], e = -(d + c^T E_tilde)/c0 = -0.1136 d
    np.testing.assert_allclose(steady, [-0.1136, 0.0, 1 / 625, 75 / 625], atol=1e-12)


def test_listing_plus_sign_is_unstable():
    """nu = p*'' + c1 e_hat' + c0 e: A = A_c + b c^T has s^2 - 15 s - 25, root 16.51 > 0."""
    a_plus = np.diag([1.0], 1) + np.outer([0.0, 1.0], C_THESIS)
    eig = np.linalg.eigvals(a_plus)
    np.testing.assert_allclose(np.max(eig.real), (15 + np.sqrt(325)) / 2, rtol=1e-12)
    assert np.max(eig.real) > 16.5
    obs = TrackingObserver(C_THESIS)
    shift = np.full((2, 2), 1e-3)
    t, E, _ = _error_run(obs, 1.5, 1e-3, ALPHA, ALPHA, REF, shift, plus_sign=True)
    sel = t >= 0.8
    slope = np.polyfit(t[sel], np.log(np.linalg.norm(E[sel].reshape(sel.sum(), -1), axis=-1)), 1)
    np.testing.assert_allclose(slope[0], (15 + np.sqrt(325)) / 2, rtol=2e-3)
    assert np.abs(E[-1]).max() > 1e6 * np.abs(E[0]).max()
    with pytest.raises(FormationError, match=r"^c: Delta\(s\) = s\^2 - 15 s - 25 is not Hurwitz"):
        TrackingObserver([-25.0, -15.0])  # the plus sign written in the form (4.15)


def test_vectorised_over_channels_and_gains():
    obs = TrackingObserver(C_THESIS)
    E_hat = jnp.asarray(np.random.default_rng(0).normal(size=(3, 2, 2)))
    nu = obs.nu(E_hat, 1.0)
    np.testing.assert_allclose(nu, 1.0 - 25 * E_hat[..., 0] - 15 * E_hat[..., 1])
    assert obs.rate(E_hat, jnp.zeros((3, 2)), nu, 1.0).shape == (3, 2, 2)
    cs = jnp.asarray([[25.0, 15.0], [4.0, 4.0]])
    batched = jax.vmap(lambda c: eqx.tree_at(lambda o: o.c, obs, c).nu(E_hat, 0.0))(cs)
    np.testing.assert_allclose(batched[1], -4 * E_hat.sum(-1))


@pytest.mark.parametrize(
    ("args", "kwargs", "message"),
    [
        (([25.0, -15.0],), {}, r"^c: Delta\(s\) = s\^2 - 15 s \+ 25 is not Hurwitz"),
        (([25.0, 15.0], [-75.0, 625.0]), {}, r"^h: Delta_h\(s\) = s\^2 - 75 s \+ 625 is not"),
        (([25.0, 15.0], [3.0, 2.0]), {}, r"^h: observer poles are not faster .* -1 >= -1.9098"),
        (([25.0, 15.0], [75.0]), {}, r"^h: expected 2 gains \(order r = 2\), got 1"),
        (([25.0, np.inf],), {}, r"^c: every gain must be finite"),
        (([[25.0, 15.0]],), {}, r"^c: expected a 1-D array"),
    ],
)
def test_construction_errors(args, kwargs, message):
    with pytest.raises(FormationError, match=message) as info:
        TrackingObserver(*args, **kwargs)
    assert "\n" not in str(info.value)


def test_slow_observer_allowed_on_request_and_pole_errors():
    obs = TrackingObserver(C_THESIS, [3.0, 2.0], allow_slow_observer=True)  # poles -1, -2
    np.testing.assert_allclose(np.sort(obs.poles()[1].real), [-2.0, -1.0])
    with pytest.raises(FormationError, match=r"^controller_poles: every pole must have Re < 0"):
        TrackingObserver.from_poles([1.0, -2.0])
    with pytest.raises(FormationError, match=r"^observer_poles: complex poles must come in"):
        TrackingObserver.from_poles([-1.0, -2.0], [-5 + 1j, -6.0])
    with pytest.raises(FormationError, match=r"^observer_poles: expected 2 poles"):
        TrackingObserver.from_poles([-1.0, -2.0], [-5.0, -6.0, -7.0])


def test_a_checked_observer_is_the_same_observer():
    """A law whose Params checked c (Hurwitz) and the observer speedup (> 1) builds its
    observer with checked=True: the same gains, nothing checked again."""
    poles = controller_poles(C_THESIS)
    checked = TrackingObserver.from_poles(poles, 5.0 * poles, checked=True)
    assert eqx.tree_equal(checked, TrackingObserver.from_poles(poles, 5.0 * poles))
    assert eqx.tree_equal(
        TrackingObserver(C_THESIS, checked=True), TrackingObserver(C_THESIS)
    )  # the default h, 5x the poles
    with pytest.raises(ValueError, match=r"^Delta\(s\) = s\^2 - 15 s \+ 25 is not Hurwitz"):
        hurwitz_gain([25.0, -15.0])  # the check of a law's Params, as a pydantic validator
    assert hurwitz_gain(C_THESIS) == C_THESIS
