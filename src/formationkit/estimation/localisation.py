"""Range-only localisation of stations by a vehicle that knows its own position, thesis section 5.3.

For a vehicle at ``p_A`` measuring ranges ``d_i = ||p_A - p_i||`` to M stations,
``1/2 d/dt (||p_A||^2 - d_i^2) = p_i^T p_A'`` (5.10). Filtering both sides by
``s / (s + alpha)`` gives linear parametric models with a shared regressor

    phi = s/(s+alpha) [p_A]                                   (5.13)
    z_i  = s/(s+alpha) [(||p_A||^2 - d_i^2) / 2] = p_i^T phi  (5.11)-(5.12), (5.22)-(5.23)
    z_iN = s/(s+alpha) [(d_N^2 - d_i^2) / 2]     = e_i^T phi  (5.18)-(5.20)

(read (5.12) with ``p_A^T p_A``, as (5.23) does), exact up to the filter error
``delta_i`` with ``delta_i' = -alpha delta_i`` (Lemma 5.3.1 i). One least-squares
estimator with forgetting (:class:`LeastSquares`, (5.14)-(5.16), (5.21), (5.24))
fits every row: ``"absolute"`` estimates every ``p_i`` (5.14); ``"relative"``
estimates ``e_i = p_i - p_N`` for i < N and ``p_N`` (5.21), (5.24), the thesis's
choice for section 5.4. :meth:`RangeLocaliser.system` gives the regularised
``A_hat``, ``b_hat`` of (5.25)-(5.26).

All arrays carry a leading vehicle axis ``V``; the state is a dict of
``zeta`` ``(V, M, 1)``, ``varphi`` ``(V, n, 1)`` (filter states ``alpha zeta``,
``alpha varphi``) and the estimator's: ``theta_hat`` ``(V, M, n)`` and ``P``
``(V, n, n)`` (``form="covariance"``), or ``r = Q theta_hat`` and ``Q = P^-1``
(``form="information"``, the default: the same estimator without the stiffness
of ``P phi phi^T``, :meth:`LeastSquares.information_rate`), and ``bound_held``
``(V,)``, 1 where the bound (5.15) holds ``P' = 0``.
:meth:`RangeLocaliser.estimates` gives ``(theta_hat, P)`` of either.
"""

from __future__ import annotations

import equinox as eqx
import jax.numpy as jnp
import numpy as np

from formationkit.errors import FormationError
from formationkit.estimation.filters import LowPassFilter
from formationkit.estimation.least_squares import LeastSquares
from formationkit.estimation.localisation_settings import LocaliserSettings
from formationkit.estimation.projection import BallSet
from formationkit.linalg import symmetric_eigvalsh
from formationkit.settings import checked


class RangeLocaliser(eqx.Module):
    """Filtered models (5.11)-(5.13), (5.19)-(5.23); the LS localiser (5.14)-(5.16), (5.21), (5.24).

    Parameters
    ----------
    dim, n_stations:
        n (2 or 3) and M > n.
    settings:
        A :class:`~formationkit.estimation.localisation_settings.LocaliserSettings` checked
        already (a scenario's ``station_keeping`` ``Params`` are one): not checked again.
    **values:
        Or the settings by name (``alpha``, ``beta``, ``rho_min``, ``rho_max``, ``rho0``,
        ``R``, ``eps_A``, ``parametrisation``, ``filter_start``, ``form``, ``resetting``: the
        fields of LocaliserSettings, with their meanings and defaults), checked here.

    Raises
    ------
    FormationError
        ``stations`` for M <= n; a setting, naming ``localiser.<name>`` and the value.
    """

    estimator: LeastSquares
    filt: LowPassFilter
    eps_A: object
    dim: int = eqx.field(static=True)
    n_stations: int = eqx.field(static=True)
    parametrisation: str = eqx.field(static=True, default="relative")
    filter_start: str = eqx.field(static=True, default="zero")
    form: str = eqx.field(static=True, default="information")

    def __init__(
        self, dim: int, n_stations: int, settings: LocaliserSettings | None = None, **values
    ):
        if n_stations <= dim:
            raise FormationError(
                f"{dim}D station keeping needs more than {dim} stations, got {n_stations}",
                field="stations",
            )
        if settings is None:
            settings = checked(LocaliserSettings, values, "localiser")
        elif values:
            raise FormationError(
                f"give the settings or their values, not both (got {sorted(values)})",
                field="localiser",
            )
        projection = BallSet(np.zeros(dim), settings.R, checked=True)
        self.estimator = LeastSquares(projection, settings=settings.least_squares())
        self.filt = LowPassFilter(1, settings.alpha, checked=True)
        self.eps_A = np.asarray(float(settings.eps_A))
        self.dim = int(dim)
        self.n_stations = int(n_stations)
        self.parametrisation = settings.parametrisation
        self.filter_start = settings.filter_start
        self.form = settings.form

    # ------------------------------------------------------------------ signals
    def signals(self, p, ranges):
        """The unfiltered left sides ``w`` ``(V, M)`` of (5.10), (5.17)-(5.18).

        ``"relative"``: ``w_i = (d_N^2 - d_i^2) / 2`` for i < N and
        ``w_N = (||p_A||^2 - d_N^2) / 2``; ``"absolute"``: ``w_i = (||p_A||^2 - d_i^2) / 2``.
        """
        d2 = ranges**2
        own = 0.5 * (jnp.sum(p * p, axis=-1)[:, None] - d2)  # (5.10): (||p_A||^2 - d_i^2) / 2
        if self.parametrisation == "absolute":
            return own
        pairs = 0.5 * (d2[:, -1:] - d2[:, :-1])  # (5.18): (d_N^2 - d_i^2) / 2
        return jnp.concatenate([pairs, own[:, -1:]], axis=-1)

    def init(self, p0, ranges0, theta_hat0):
        """Initial state from the first position ``(V, n)``, ranges ``(V, M)`` and estimates.

        ``theta_hat0`` ``(V, M, n)`` holds the rows this localiser estimates
        (:meth:`rows_from_positions` turns station guesses into them), already
        checked (:meth:`check_estimates`); traceable, so initial states can be vmapped.
        """
        theta = jnp.asarray(theta_hat0, dtype=jnp.float64)
        P = self.estimator.initial_covariance(theta)
        w = self.signals(p0, ranges0)
        if self.filter_start == "rest":
            zeta, varphi = self.filt.init(w), self.filt.init(p0)
        else:
            zeta = self.filt.init(shape=w.shape)
            varphi = self.filt.init(shape=p0.shape)
        state = {"zeta": zeta, "varphi": varphi, **self._pack(theta, P)}
        return {**state, "bound_held": self._hold(state, p0).astype(jnp.float64)}

    def check_estimates(self, theta_hat0) -> None:
        """Refuse initial estimates of the wrong shape, not finite, or outside the ball R (5.14)."""
        self.estimator.init(theta_hat0)

    def _pack(self, theta, P) -> dict:
        if self.form == "covariance":
            return {"theta_hat": theta, "P": P}
        r, Q = self.estimator.information_state(theta, P)
        return {"r": r, "Q": Q}

    def estimates(self, state):
        """``(theta_hat (V, M, n), P (V, n, n))`` of the state, in either form."""
        if self.form == "covariance":
            return state["theta_hat"], state["P"]
        return self.estimator.from_information(state["r"], state["Q"])

    def rows_from_positions(self, station_guess):
        """``theta_hat`` rows from guesses of every station ``(V, M, n)``: e_i = p_i - p_N, p_N."""
        g = np.asarray(station_guess, dtype=float)
        if self.parametrisation == "absolute":
            return g
        return np.concatenate([g[:, :-1] - g[:, -1:], g[:, -1:]], axis=1)

    def model(self, state, p, ranges):
        """The filtered models ``(z (V, M), phi (V, n))`` of (5.12)-(5.13), (5.20), (5.23)."""
        return self._model(state, p, self.signals(p, ranges))

    def _model(self, state, p, w):
        z = self.filt.washout(state["zeta"], w)  # z = zeta'
        return z, self._regressor(state, p)

    def rate(self, state, p, ranges, received=None):
        """d(state)/dt: the filters and the LS update (5.14)-(5.15) / (5.21), (5.24).

        ``received`` ``(V, M)`` booleans (default all True): a station whose range
        did not arrive contributes no update to the rows that use it.
        """
        w = self.signals(p, ranges)
        z, phi = self._model(state, p, w)
        update = None
        if received is not None:
            update = received
            if self.parametrisation == "relative":  # row i < N uses d_i and d_N
                update = received & received[:, -1:]
        filters = {
            "zeta": self.filt.rate(state["zeta"], w),
            "varphi": self.filt.rate(state["varphi"], p),
        }
        held = state["bound_held"] > 0.5
        filters["bound_held"] = jnp.zeros_like(state["bound_held"])
        if self.form == "covariance":
            dtheta, dP = self.estimator.rate(state["theta_hat"], state["P"], z, phi, update, held)
            return {**filters, "theta_hat": dtheta, "P": dP}
        dr, dQ = self.estimator.information_rate(state["r"], state["Q"], z, phi, update, held)
        return {**filters, "r": dr, "Q": dQ}

    def _regressor(self, state, p):
        return self.filt.washout(state["varphi"], p)  # phi = varphi'

    def _hold(self, state, p):
        """Where the bound (5.15) holds ``P' = 0`` in this state, ``(V,)`` booleans."""
        phi = self._regressor(state, p)
        if self.form == "covariance":
            return self.estimator.bound_hold(state["P"], phi)
        return self.estimator.information_bound_hold(state["Q"], phi)

    def reset(self, state, p, due=None, switch=None):
        """The jumps: P clipped to rho_max, reset to rho0 I at lambda_min = rho_min (5.16)
        (or for the vehicles ``due``, ``(V,)``, if given), estimates projected into the
        ball R, and the mode of the bound (5.15) set.

        After each fixed step (``switch=None``: the mode is decided from the state,
        :meth:`LeastSquares.bound_hold`), and at a located event, where ``switch``
        ``(V,)`` flips the mode of the vehicles whose bound switched.
        """
        if self.form == "covariance":
            theta, P = self.estimator.reset(state["theta_hat"], state["P"], due)
            new = {**state, "theta_hat": theta, "P": P}
        else:
            r, Q = self.estimator.information_reset(state["r"], state["Q"], due)
            new = {**state, "r": r, "Q": Q}
        if switch is None:
            held = self._hold(new, p)
        else:
            held = (state["bound_held"] > 0.5) ^ switch
            if due is not None:
                held = held & ~due  # a reset P = rho0 I is off the bound
        return {**new, "bound_held": held.astype(state["bound_held"].dtype)}

    def reset_margin(self, state):
        """``(lambda_min(P) - rho_min) / rho_min`` per vehicle ``(V,)``: the reset of (5.16)
        is due at 0 (+inf when resetting is off)."""
        if not self.estimator.resets:
            return jnp.full(state["zeta"].shape[:1], jnp.inf)
        if self.form == "covariance":
            margin = self.estimator.reset_margin(state["P"])
        else:
            margin = self.estimator.information_margin(state["Q"])
        return margin / self.estimator.mu

    def bound_margin(self, state, p):
        """The event function of the mode of the bound (5.15) per vehicle ``(V,)``: zero where
        it switches (:meth:`LeastSquares.bound_margin`)."""
        held = state["bound_held"] > 0.5
        phi = self._regressor(state, p)
        if self.form == "covariance":
            return self.estimator.bound_margin(state["P"], phi, held)
        return self.estimator.information_bound_margin(state["Q"], phi, held)

    # ---------------------------------------------------------------- estimates
    def relative_estimates(self, theta_hat):
        """``(e_hat (V, M-1, n), p_hat_N (V, n))`` from the estimated rows."""
        if self.parametrisation == "absolute":
            return theta_hat[:, :-1] - theta_hat[:, -1:], theta_hat[:, -1]
        return theta_hat[:, :-1], theta_hat[:, -1]

    def station_estimates(self, theta_hat):
        """Every ``p_hat_i`` ``(V, M, n)``: ``p_hat_N + e_hat_i`` and ``p_hat_N``."""
        if self.parametrisation == "absolute":
            return theta_hat
        p_n = theta_hat[:, -1:]
        return jnp.concatenate([theta_hat[:, :-1] + p_n, p_n], axis=1)

    def system(self, theta_hat, d_star):
        """``(A_hat, b_hat)`` of (5.25)-(5.26), ``(V, n, n)`` and ``(V, n)``.

        ``Z_hat_i = e_hat_i^T xi_hat_i
        = e_hat_i^T p_hat_N + (||e_hat_i||^2 + d_N*^2 - d_i*^2) / 2``,
        the product ``a_hat_i ||e_hat_i||^2`` written out so that no ``e_hat_i = 0``
        divides; ``A_hat = E_hat E_hat^T`` raised to ``lambda_min >= eps_A``.
        """
        e_hat, p_n = self.relative_estimates(theta_hat)
        a_num = 0.5 * (jnp.sum(e_hat**2, -1) + d_star[:, -1:] ** 2 - d_star[:, :-1] ** 2)
        z_hat = jnp.einsum("vin,vn->vi", e_hat, p_n) + a_num  # Z_hat_i = e_hat_i^T xi_hat_i
        EEt = jnp.einsum("vin,vim->vnm", e_hat, e_hat)  # E_hat E_hat^T
        lam = symmetric_eigvalsh(EEt)[:, 0]
        lift = jnp.maximum(self.eps_A - lam, 0.0)  # eq. (5.25)
        A_hat = EEt + lift[:, None, None] * jnp.eye(self.dim)
        b_hat = jnp.einsum("vin,vi->vn", e_hat, z_hat)  # eq. (5.26): b_hat = E_hat Z_hat
        return A_hat, b_hat
