"""Chapter 5 station keeping: the dither (5.35)-(5.39), f of Assumption 5.4.1, the localiser
(5.11)-(5.26) and its two state forms, the law (5.33)-(5.34), its locality, range sensing with
noise and dropouts, and the invariants of Lemma 5.3.1 at every step.
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from pydantic import ValidationError
from scipy.linalg import expm

from formationkit.control.dither import DitherGain, DitherMatrix, J, check_gain_text, check_rates
from formationkit.errors import FormationError, ScenarioError, SimulationError
from formationkit.estimation.least_squares import LeastSquares
from formationkit.estimation.localisation import RangeLocaliser
from formationkit.estimation.localisation_settings import LocaliserSettings
from formationkit.scenarios import load_scenario, resolve
from formationkit.scenarios.build import build
from formationkit.sim import check_locality, simulate
from formationkit.sim.solvers import RK4, Adaptive


def built(name: str, *overrides: str):
    source, text = resolve(name)
    return build(load_scenario(text, source, list(overrides)), source)


def run(name: str, *overrides: str, **kwargs):
    b = built(name, *overrides)
    args = {**b.run_kwargs, **kwargs}
    args.pop("seed", None)
    return b, simulate(b.loop, b.state0, **args)


# ------------------------------------------------------------------------------------ dither


def test_2d_dither_matrix_is_h_times_j():
    H = DitherMatrix(2, 5.0)
    for t in (0.0, 1.3, 100.0):
        np.testing.assert_array_equal(np.asarray(H(t)), 5.0 * J)


def test_3d_dither_matrix_is_skew_periodic_and_switches_between_h1_and_h2():
    h1, h2, rho = 1.5, -0.7, 0.2
    H = DitherMatrix(3, [h1, h2], rho)
    period = 4 * rho + np.pi / abs(h1) + np.pi / abs(h2)  # T_1 of (5.39)
    assert float(H.period) == pytest.approx(period)
    ts = np.linspace(0.0, 3 * period, 3001)
    mats = np.asarray(jax.vmap(H)(jnp.asarray(ts)))
    np.testing.assert_allclose(mats, -np.swapaxes(mats, -1, -2), atol=0)  # Assumption 5.4.2 ii
    shifted = np.asarray(jax.vmap(H)(jnp.asarray(ts + period)))
    np.testing.assert_allclose(shifted, mats, atol=1e-12)  # (5.36)
    H1 = np.zeros((3, 3))
    H1[1:, 1:] = h1 * J
    H2 = np.zeros((3, 3))
    H2[:2, :2] = h2 * J
    np.testing.assert_allclose(np.asarray(H(rho + 1.0)), H1, atol=1e-15)  # plateau of H_1
    t4 = 3 * rho + np.pi / abs(h1)
    np.testing.assert_allclose(np.asarray(H(t4 + 1.0)), H2, atol=1e-15)  # plateau of H_2
    np.testing.assert_allclose(np.asarray(H(rho / 2)), 0.5 * H1, atol=1e-12)  # g(1/2) = 1/2
    # differentiable, so continuous: no jump at any phase boundary
    eps = 1e-7
    jumps = np.abs(np.asarray(jax.vmap(H)(jnp.asarray(ts + eps))) - mats).max()
    assert jumps < 1e-5


@pytest.mark.parametrize("dim", [2, 3])
def test_sigma_a_keeps_its_norm(dim):
    """Lemma 5.4.2 (i) to integration accuracy; in 2D also the closed form exp(hJt) sigma_a(0)."""
    import diffrax

    H = DitherMatrix(dim, 1.0 if dim == 2 else [1.0, 2.0], 0.1)
    s0 = jnp.array([2.0, 0.0]) if dim == 2 else jnp.array([1.0, -0.5, 0.7])
    ts = jnp.linspace(0.0, 30.0, 301)
    sol = diffrax.diffeqsolve(
        diffrax.ODETerm(lambda t, s, args: H(t) @ s),
        diffrax.Tsit5(),
        0.0,
        30.0,
        0.01,
        s0,
        saveat=diffrax.SaveAt(ts=ts),
        stepsize_controller=diffrax.PIDController(rtol=1e-12, atol=1e-12),
        max_steps=100_000,
    )
    norms = np.linalg.norm(np.asarray(sol.ys), axis=-1)
    assert np.abs(norms - float(jnp.linalg.norm(s0))).max() < 1e-9
    if dim == 2:
        exact = np.stack([expm(1.0 * J * t) @ np.asarray(s0) for t in np.asarray(ts)])
        np.testing.assert_allclose(np.asarray(sol.ys), exact, atol=1e-9)


@pytest.mark.parametrize(
    ("dim", "h", "words"),
    [
        (2, 0.0, ["law.h", "nonzero"]),
        (2, [1.0, 2.0], ["law.h", "one scalar"]),
        (3, 1.0, ["law.h", "[h1, h2]"]),
        (3, [1.0, 0.0], ["law.h", "nonzero"]),
    ],
)
def test_dither_matrix_refuses(dim, h, words):
    with pytest.raises(FormationError) as err:
        DitherMatrix(dim, h)
    for word in words:
        assert word in str(err.value)


def test_a_checked_dither_matrix_still_fits_h_to_the_dimension():
    """checked=True (a law's Params checked h with check_rates, and rho): only whether h fits
    dim is checked."""
    assert eqx.tree_equal(
        DitherMatrix(3, [1.0, 2.0], 0.2, checked=True), DitherMatrix(3, [1.0, 2.0], 0.2)
    )
    with pytest.raises(FormationError, match="one scalar"):
        DitherMatrix(2, [1.0, 2.0], checked=True)
    with pytest.raises(ValueError, match=r"nonzero \(5.37\), got \[1.0, 0.0\]"):
        check_rates([1.0, 0.0])
    with pytest.raises(ValueError, match=r"f\(0\) = 1, must be 0"):
        check_gain_text("tanh(x) + 1")
    assert check_gain_text("atan(x)") == "atan(x)"


def test_dither_gain_meets_assumption_5_4_1():
    f = DitherGain()
    x = jnp.linspace(0.0, 50.0, 501)
    np.testing.assert_allclose(np.asarray(jax.vmap(f)(x)), np.tanh(np.asarray(x)))
    for text in ("x / (1 + x)", "atan(x)", "0.5*tanh(2*x)"):
        DitherGain(text)


@pytest.mark.parametrize(
    ("text", "words"),
    [
        ("2*tanh(x)", ["> x"]),
        ("tanh(x) + 0.1", ["f(0) = 0.1"]),
        ("log(1 + x)", ["not bounded"]),
        ("x", ["not bounded"]),
        ("-tanh(x)", ["not increasing"]),
        ("tanh(y)", ["'y'"]),
    ],
)
def test_dither_gain_refuses_what_breaks_assumption_5_4_1(text, words):
    with pytest.raises(ScenarioError) as err:
        DitherGain(text)
    message = str(err.value)
    assert "law.dither" in message
    for word in words:
        assert word in message, message


# ------------------------------------------------------------------ the localiser's settings


def test_the_localiser_is_built_of_its_settings_checked_once():
    """RangeLocaliser(dim, M, **values) checks them with LocaliserSettings; the law's Params
    are LocaliserSettings, checked by the scenario, and build the same localiser."""
    values = dict(alpha=2.0, rho_min=0.01, rho0=5.0, R=100.0, form="covariance")
    by_values = RangeLocaliser(2, 3, **values)
    assert eqx.tree_equal(by_values, RangeLocaliser(2, 3, LocaliserSettings(**values)))
    law = built("fig5.4").loop.law
    assert issubclass(law.Params, LocaliserSettings)
    source, text = resolve("fig5.4")
    table = load_scenario(text, source).law.params()
    own = {k: v for k, v in table.items() if k in LocaliserSettings.model_fields}
    assert eqx.tree_equal(law.localiser, RangeLocaliser(2, 3, **own))
    with pytest.raises(FormationError, match=r"^localiser\.rho0: must lie in \(rho_min, rho_max\]"):
        RangeLocaliser(2, 3, rho0=200.0)
    with pytest.raises(FormationError, match=r"^localiser\.form: must be one of"):
        RangeLocaliser(2, 3, form="implicit")
    with pytest.raises(FormationError, match=r"^stations: 2D station keeping needs more than 2"):
        RangeLocaliser(2, 2)
    with pytest.raises(ValidationError, match="rho0"):
        LocaliserSettings(rho_min=20.0)


def test_the_law_made_in_python_is_the_built_one_and_checks_what_it_sees():
    """StationKeepingLaw(params, d_star, true_targets): the law a scenario builds; the shapes
    of the guesses against V, M, n and the ball R are refused by the constructor itself."""
    from formationkit.control.station_keeping import StationKeepingLaw

    law = built("fig5.4").loop.law
    source, text = resolve("fig5.4")
    params = StationKeepingLaw.Params(**load_scenario(text, source).law.params())
    made = StationKeepingLaw(params, law.d_star, law.true_targets)
    for name in ("localiser", "d_star", "kappa", "H", "theta_hat0", "sigma_a0"):
        assert eqx.tree_equal(getattr(made, name), getattr(law, name)), name
    with pytest.raises(FormationError, match=r"R = 1 is smaller than") as err:
        StationKeepingLaw(params.model_copy(update={"R": 1.0}), law.d_star, law.true_targets)
    assert err.value.field == "law.R"
    with pytest.raises(FormationError, match=r"needs more than 2 stations, got 2") as err:
        StationKeepingLaw(params, law.d_star[:, :2], law.true_targets)  # the localiser's M > n
    assert err.value.field == "stations"
    two = params.model_copy(update={"station_guess": [[2.0, 3.0], [2.0, 3.0]]})
    with pytest.raises(FormationError, match=r"expected shape \[3, 2\] \(shared\)") as err:
        StationKeepingLaw(two, law.d_star, law.true_targets)
    assert err.value.field == "law.station_guess"


# ------------------------------------------------------------------ least squares, two forms


def _ls_pair(estimator, T=40.0, dt=1e-3):
    """The LS (5.14)-(5.15) on z = theta*^T phi in both state forms, RK4 with one dt.

    As the engine runs it: the bound's mode held through a step, then the clip of
    ``reset`` and the mode decided again from the state.
    """
    theta_star = jnp.array([[[1.0, -2.0], [0.5, 3.0]]])

    def signals(t):
        phi = jnp.array([[0.3 * jnp.sin(t), 0.2 * jnp.cos(2.1 * t) + 0.05]])
        return jnp.einsum("vjn,vn->vj", theta_star, phi), phi

    theta0 = jnp.zeros((1, 2, 2))
    P0 = estimator.initial_covariance(theta0)

    def cov_rate(t, s, held):
        z, phi = signals(t)
        return estimator.rate(s[0], s[1], z, phi, held=held)

    def info_rate(t, s, held):
        z, phi = signals(t)
        return estimator.information_rate(s[0], s[1], z, phi, held=held)

    def cov_jump(t, s):
        s = estimator.reset(*s)
        return s, estimator.bound_hold(s[1], signals(t)[1])

    def info_jump(t, s):
        s = estimator.information_reset(*s)
        return s, estimator.information_bound_hold(s[1], signals(t)[1])

    def rk4(rate, s, t, held):
        k1 = rate(t, s, held)
        add = lambda a, k, c: jax.tree_util.tree_map(lambda x, y: x + c * y, a, k)  # noqa: E731
        k2 = rate(t + dt / 2, add(s, k1, dt / 2), held)
        k3 = rate(t + dt / 2, add(s, k2, dt / 2), held)
        k4 = rate(t + dt, add(s, k3, dt), held)
        return jax.tree_util.tree_map(
            lambda x, a, b, c, d: x + dt / 6 * (a + 2 * b + 2 * c + d), s, k1, k2, k3, k4
        )

    def go(rate, jump, s0, convert):
        def body(carry, k):
            s, held = carry
            s, held = jump((k + 1) * dt, rk4(rate, s, k * dt, held))
            return (s, held), (convert(s), held)

        carry0 = jump(0.0, s0)
        return jax.lax.scan(body, carry0, jnp.arange(int(T / dt)))[1]

    cov = go(cov_rate, cov_jump, (theta0, P0), lambda s: s)
    info = go(
        info_rate,
        info_jump,
        estimator.information_state(theta0, P0),
        lambda s: estimator.from_information(*s),
    )
    return cov, info, theta_star


def test_information_form_is_the_same_estimator():
    """(r, Q) = (P^-1 theta_hat, P^-1) gives the covariance form's theta_hat and P (and bound)."""
    est = LeastSquares(
        mu=1e-3,
        P0=2.0,
        reset_to="none",
        normalised=False,
        forgetting=0.9,
        rho_max=4.0,
        layout="vector",
        weighted_projection=False,
    )
    ((th_c, P_c), held_c), ((th_i, P_i), held_i), theta_star = _ls_pair(est)
    np.testing.assert_array_equal(np.asarray(held_i), np.asarray(held_c))  # the same switches
    assert 0 < float(held_c.mean()) < 1  # the bound was met and left
    np.testing.assert_allclose(np.asarray(th_i), np.asarray(th_c), atol=1e-9)
    np.testing.assert_allclose(np.asarray(P_i), np.asarray(P_c), rtol=1e-9, atol=1e-8)
    lam = np.linalg.eigvalsh(np.asarray(P_c))
    assert lam.max() <= 4.0 * (1 + 1e-12)  # the bound (5.15), kept by the clip
    # phi is persistently exciting: theta_hat approaches theta* (within 5 % of it in 40 s)
    assert np.abs(np.asarray(th_c[-1]) - np.asarray(theta_star)).max() < 0.05 * 3.0


def test_information_form_without_the_bound_matches_to_rounding():
    est = LeastSquares(
        mu=1e-3, P0=2.0, reset_to="none", normalised=False, forgetting=0.9, layout="vector"
    )
    ((th_c, P_c), held), ((th_i, P_i), _), _ = _ls_pair(est)
    assert not np.any(np.asarray(held))  # unbounded: never held
    np.testing.assert_allclose(np.asarray(th_i), np.asarray(th_c), atol=1e-9)
    np.testing.assert_allclose(np.asarray(P_i), np.asarray(P_c), rtol=1e-9, atol=1e-8)


def _bounded(rho_max=4.0, beta=0.9):
    return LeastSquares(
        mu=1e-3,
        P0=rho_max,
        reset_to="none",
        normalised=False,
        forgetting=beta,
        rho_max=rho_max,
        layout="vector",
    )


@pytest.mark.parametrize("form", ["covariance", "information"])
def test_the_bound_holds_while_the_update_would_raise_lambda_max(form):
    """Closed forms of the mode of (5.15) for P = diag(4, p22) at rho_max = 4, phi = (a, 0):
    the update raises the top direction at beta 4 - 16 a^2; held while some direction of
    the top eigenspace is raised."""
    est = _bounded()

    def hold(P, phi):
        if form == "covariance":
            return bool(est.bound_hold(P, phi))
        return bool(est.information_bound_hold(jnp.linalg.inv(P), phi))

    def margin(P, phi, held):
        if form == "covariance":
            return float(est.bound_margin(P, phi, jnp.asarray(held)))
        return float(est.information_bound_margin(jnp.linalg.inv(P), phi, jnp.asarray(held)))

    top = jnp.diag(jnp.array([4.0, 2.0]))
    assert hold(top, jnp.array([0.01, 0.0]))  # forgetting wins: held
    assert not hold(top, jnp.array([3.0, 0.0]))  # data wins: the update lowers lambda_max
    # a repeated top eigenvalue: phi lowers P along phi, but forgetting raises it across phi
    # (by beta rho_max) whatever phi is: held
    for phi in ([3.0, 0.0], [3.0, 3.0], [-1.0, 20.0]):
        assert hold(4.0 * jnp.eye(2), jnp.array(phi))
    # ... and one a hair (within BOUND_TOL) below the other counts as repeated
    assert hold(jnp.diag(jnp.array([4.0, 4.0 * (1 - 1e-10)])), jnp.array([3.0, 0.0]))
    assert not hold(jnp.diag(jnp.array([4.0, 4.0 * (1 - 1e-6)])), jnp.array([3.0, 0.0]))
    assert not hold(jnp.diag(jnp.array([3.9, 2.0])), jnp.array([0.01, 0.0]))  # off the bound
    # held, the margin is the rate at which P' would raise lambda_max, in units of rho_max
    # (covariance: (beta 4 - 16 a^2) / 4; information: Q' = -beta / 4 + a^2 on the bottom
    # eigenvalue 1/4, over 1/4: the same sign, zero at the same a = sqrt(beta) / 2)
    a = 0.2
    expected = (0.9 * 4 - 16 * a**2) / 4 if form == "covariance" else (0.9 / 4 - a**2) * 4
    assert margin(top, jnp.array([a, 0.0]), True) == pytest.approx(expected, rel=1e-12)
    a0 = np.sqrt(0.9) / 2
    for side in (0.999, 1.001):
        value = margin(top, jnp.array([side * a0, 0.0]), True)
        assert (value > 0) == (side < 1)  # zero where the update turns
    # not held: the distance to the bound, relative, zero a hair past it
    # ((rho_max - 3) / rho_max; information: (1/3 - 1/rho_max) / (1/rho_max))
    gap = 0.25 if form == "covariance" else 1 / 3
    assert margin(jnp.diag(jnp.array([3.0, 2.0])), jnp.array([0.0, 0.0]), False) == (
        pytest.approx(gap + 1e-9, rel=1e-9)
    )


# ---------------------------------------------------------------- the law on its scenarios


def test_localiser_system_with_true_estimates_gives_the_target():
    """(5.25)-(5.26) at the true e_i, p_N: A_hat^-1 b_hat = p_A* (Lemma 5.2.1)."""
    b = built("fig5.4")
    law = b.loop.law
    stations = np.array([[2.0, 0.0], [10.0, 0.0], [6.0, 6.0]])
    rows = jnp.asarray(law.localiser.rows_from_positions(stations[None]))
    A, bb = law.localiser.system(rows, law.d_star)
    np.testing.assert_allclose(
        np.linalg.solve(np.asarray(A[0]), np.asarray(bb[0])), [8, 2], atol=1e-9
    )
    np.testing.assert_allclose(np.asarray(law.d_star[0]), [6.3246, 2.8284, 4.4721], atol=1e-4)


def test_lemma_5_3_1_at_every_step():
    """(i) delta' = -alpha delta, (iii) rho_min <= lambda(P) <= rho_max, (iv) in the ball,
    (v) lambda_min(A_hat) >= eps_A, recorded at every step of Case 1's transient."""
    from formationkit.analysis.stations import with_station_truth

    b, tr = run("fig5.4", "simulation.duration=6", "simulation.save_dt=0.001")
    ds = with_station_truth(tr.to_dataset(), b.loop)
    t = ds["time"].values
    assert ds["P_lambda_min"].values.min() >= 0.001 and ds["P_lambda_max"].values.max() <= 100 * (
        1 + 1e-12
    )
    assert ds["P_lambda_max"].values.max() > 99.0  # the bound was met in these 6 s
    assert ds["A_hat_lambda_min"].values.min() >= 0.01 * (1 - 1e-12)
    assert ds["A_hat_lambda_min"].values[0, 0] == pytest.approx(
        0.01
    )  # e_hat_1(0) = e_hat_2(0): lifted
    delta = ds["delta"].values
    assert np.abs(delta[0]).max() > 1.0  # the zero filter start leaves delta(0) != 0
    np.testing.assert_allclose(delta, delta[0] * np.exp(-t)[:, None, None], atol=1e-9)


def test_the_projection_keeps_the_estimates_in_a_small_ball():
    """R = 5 < norm(e_1) = 7.2: the estimates of e_1 press on the sphere and never leave it.
    (Over the 6 s of the test above, R an input of its program: the two share one compile.)"""
    b, tr = run("fig5.4", "simulation.duration=6", "simulation.save_dt=0.001", "law.R=5")
    rows = np.concatenate([tr["e_hat"], tr["p_hat_N"][:, :, None]], axis=2)
    norms = np.linalg.norm(rows, axis=-1)
    assert norms.max() <= 5 * (1 + 1e-9)
    assert norms.max() > 5 * (1 - 1e-6)  # it did reach the sphere


def test_five_vehicles_are_decentralised_and_the_law_holds_no_station():
    """check_locality: each vehicle's command and estimator read only its own rows. And two
    worlds with the stations moved rigidly (the targets with them) build the same law, but for
    the true targets it keeps for the recorded tracking error."""
    b = built("ch5-five-vehicles")
    x0, z0 = b.state0
    z = jax.tree_util.tree_map(
        lambda a: a + 0.01 * jnp.arange(a.size).reshape(a.shape) / a.size, z0
    )
    report = check_locality(b.loop, (x0, z), t=0.7)
    assert report["dependencies"] == {i: [i] for i in range(1, 6)}

    c, s = np.cos(0.4), np.sin(0.4)
    R = np.array([[c, -s], [s, c]])
    stations = np.array([[0, 0], [12, 0], [12, 10], [0, 10]], float) @ R.T + [3.0, -7.0]
    targets = np.array([[6.0, 8.0], [3.147, 5.927], [4.237, 2.573], [7.763, 2.573], [8.853, 5.927]])
    moved = built(
        "ch5-five-vehicles",
        f"world.stations={stations.tolist()}",
        f"law.target_points={(targets @ R.T + [3.0, -7.0]).tolist()}",
    )
    # the true targets p_A*(t) ride along for tracking_error only (StationKeepingLaw.tracking)
    laws = [eqx.tree_at(lambda law: law.true_targets, x.loop.law, None) for x in (b, moved)]
    laws = [eqx.filter(law, eqx.is_array) for law in laws]
    leaves = [jax.tree_util.tree_leaves(law) for law in laws]
    assert jax.tree_util.tree_structure(laws[0]) == jax.tree_util.tree_structure(laws[1])
    for a, bb in zip(*leaves, strict=True):
        np.testing.assert_allclose(np.asarray(a), np.asarray(bb), atol=1e-9)
    assert not np.allclose(np.asarray(b.loop.sensor.stations.positions), stations)


def test_range_noise_and_dropouts_are_drawn_as_stated():
    b = built("fig5.4", "sensing.noise.station_range=0.3", "sensing.dropout.station_range=0.25")
    loop = b.loop
    x0 = b.state0[0]
    noise = loop.noise_of_steps(jax.random.PRNGKey(3), jnp.arange(20000))
    samples = np.asarray(noise["station_range"])
    lost = np.asarray(noise["station_range.dropout"])
    assert samples.shape == lost.shape == (20000, 3)
    assert np.std(samples) == pytest.approx(0.3, rel=0.02)
    assert lost.mean() == pytest.approx(0.25, abs=0.01)
    y = loop.observe(0.0, x0, jax.tree_util.tree_map(lambda a: a[0], noise))
    ranges = np.asarray(y.take("station_range", np.arange(3)))
    assert np.array_equal(np.isnan(ranges), lost[0])


def test_a_run_with_dropouts_holds_the_last_range_and_still_converges():
    b, tr = run(
        "fig5.4", "simulation.duration=40", "sensing.dropout.station_range=0.3", solver=RK4()
    )
    received = tr["range_received"]
    assert 0.6 < received.mean() < 0.8  # about 30 % of the recorded samples were lost
    lost = received == 0
    true = np.linalg.norm(
        tr["position"][:, :, None, :] - np.array([[2, 0], [10, 0], [6, 6]]), axis=-1
    )
    # a held range is a few steps (1 ms each) old: 20 lost in a row has probability 0.3^20
    step_travel = np.linalg.norm(tr["control"], axis=-1)[:, :, None] * 1e-3 * np.ones_like(true)
    error = np.abs(tr["range"][lost] - true[lost])
    assert np.all(error <= 20 * step_travel[lost] + 1e-9)
    assert error.max() > 0  # held values were used
    assert np.all(np.isfinite(tr["position"])) and np.all(np.isfinite(tr["P_lambda_min"]))
    assert tr["tracking_error"][-1, 0] < 0.1


def test_a_step_too_large_for_the_covariance_form_names_time_and_variable():
    """The covariance form's early transient (P phi phi^T about 5e3 /s) at dt = 1e-3 blows up."""
    b = built("fig5.4", "law.form=covariance", "simulation.duration=1")
    with pytest.raises(SimulationError) as err:
        simulate(b.loop, b.state0, 1.0, 1e-3, save_dt=0.1)
    assert err.value.time < 0.05
    assert "of agent 1" in str(err.value)
    assert err.value.variable


def test_located_resets_agree_with_the_fixed_step():
    """rho_min = 0.5 makes P reset (5.16). The adaptive method locates each reset as an event
    and jumps; RK4 (information form) resets at step ends. Both keep lambda_min(P) >= rho_min."""
    b = built("fig5.4", "law.rho_min=0.5", "law.form=covariance", "simulation.duration=10")
    ad = simulate(b.loop, b.state0, 10.0, 1e-4, save_dt=0.1, solver=Adaptive(rtol=1e-9, atol=1e-11))
    resets = ad["resets"][-1, 0]
    assert resets > 0
    # every located jump is a reset or a switch of the bound's mode (5.15), which switched
    assert ad.attrs["located_jumps"] > resets
    assert 0 < ad["bound_held"].mean() < 1
    assert ad["P_lambda_min"].min() >= 0.5 * (1 - 1e-6)
    assert ad["P_lambda_max"].max() <= 100 * (1 + 1e-8)
    fixed = built("fig5.4", "law.rho_min=0.5", "simulation.duration=10")
    rk = simulate(fixed.loop, fixed.state0, 10.0, 2.5e-4, save_dt=0.1)
    assert rk["resets"][-1, 0] == pytest.approx(resets, abs=2)
    assert np.abs(rk["position"] - ad["position"]).max() < 0.05
