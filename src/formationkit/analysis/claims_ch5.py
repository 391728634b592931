"""Thesis chapter 5 claims (Lemmas 5.3.1, 5.4.2, Theorem 5.4.1, section 5.5) checked on results.

Theorem 5.4.1 claims ``p_A -> p_A*``; a run of finite length can show the time
after which ``norm(p_A - p_A*)`` stays below ``LEVEL`` and its value at the
end. The noisy cases claim a neighbourhood: its size over the last 50 s is
measured and called a close neighbourhood below ``NEIGHBOURHOOD``.
"""

from __future__ import annotations

import numpy as np

from formationkit.analysis.claims_base import Claim, scenario_of, settle_time

LEVEL = 0.05
"""The level of the convergence time (m), the one the sweep's settling times use."""
NEIGHBOURHOOD = 0.5
"""Below this max error over the last 50 s (m), a noisy run is in a close neighbourhood."""


def _last(t, seconds: float = 50.0):
    return t >= t[-1] - seconds


def _convergence(name, ds) -> list[Claim]:
    t = ds["time"].values
    err = ds["tracking_error"].values.max(axis=1)
    settle = settle_time(t, err, LEVEL)
    resets = ds["resets"].values.max(axis=1)
    last_reset = t[np.argmax(resets == resets[-1])] if resets[-1] > 0 else 0.0
    e_err = ds["e_error"].values.reshape(t.size, -1).max(axis=1)
    pn_err = ds["p_N_error"].values.max(axis=1)
    return [
        Claim(
            scenario=name,
            where="Thm 5.4.1 (ii)",
            claim="p_A converges to p_A* (global asymptotic convergence)",
            thesis_value="p_A -> p_A* asymptotically (global)",
            measured=f"norm(p_A - p_A*): {err[0]:.4g} at t = 0, {err[-1]:.4g} at t = {t[-1]:g} s, "
            f"max {err[_last(t)].max():.4g} over the last 50 s; "
            + (
                f"below {LEVEL:g} from t = {settle:.4g} s"
                if np.isfinite(settle)
                else f"not staying below {LEVEL:g} by t = {t[-1]:g} s"
            ),
            holds=bool(np.isfinite(settle)),
        ),
        Claim(
            scenario=name,
            where="Thm 5.4.1 (assumption)",
            claim="covariance resetting stops after some t_rm",
            thesis_value="no resetting after some t_rm (assumed)",
            measured=f"{int(resets[-1])} resets (5.16), the last before t = {last_reset:.4g} s",
            holds=bool(resets[-1] == 0 or last_reset < 0.5 * t[-1]),
        ),
        Claim(
            scenario=name,
            where="Lemma 5.3.1 (vi)",
            claim="with a persistently exciting phi, e_hat_i -> e_i and p_hat_N -> p_N",
            thesis_value="e_hat_i -> e_i, p_hat_N -> p_N exponentially",
            measured=f"max norm(e_i - e_hat_i): {e_err[0]:.4g} at t = 0, {e_err[-1]:.4g} at the "
            f"end; norm(p_N - p_hat_N): {pn_err[0]:.4g}, {pn_err[-1]:.4g} at the end",
            holds=bool(e_err[-1] < LEVEL and pn_err[-1] < LEVEL),
        ),
    ]


def _invariants(name, ds, params, noisy: bool) -> list[Claim]:
    t = ds["time"].values
    p_min, p_max = float(ds["P_lambda_min"].values.min()), float(ds["P_lambda_max"].values.max())
    a_min = float(ds["A_hat_lambda_min"].values.min())
    est = float(np.linalg.norm(ds["station_estimate"].values, axis=-1).max())
    sigma = np.linalg.norm(ds["sigma_a"].values, axis=-1)
    sigma_dev = float(np.abs(sigma - sigma[0]).max())
    claims = [
        Claim(
            scenario=name,
            where="Lemma 5.3.1 (iii), (5.15)-(5.16)",
            claim="rho_min I <= P <= rho_max I at all times",
            thesis_value="rho_min I <= P <= rho_max I for all t",
            measured=f"lambda(P) within [{p_min:.4g}, {p_max:.6g}] at every record; "
            f"rho_min = {params.rho_min:g}, rho_max = {params.rho_max:g}",
            holds=bool(
                p_min >= params.rho_min * (1 - 1e-9) and p_max <= params.rho_max * (1 + 1e-9)
            ),
        ),
        Claim(
            scenario=name,
            where="Lemma 5.3.1 (iv), (5.14)",
            claim="the projection keeps every estimate in the ball of radius R",
            thesis_value="norm(estimate) <= R for all t",
            measured=f"max norm(p_hat_i) = {est:.4g}, R = {params.R:g}",
            holds=bool(est <= params.R * (1 + 1e-9)),
        ),
        Claim(
            scenario=name,
            where="Lemma 5.3.1 (v), (5.25)",
            claim="A_hat is positive definite with lambda_min(A_hat) >= eps_A",
            thesis_value="lambda_min(A_hat) >= eps_A",
            measured=f"min lambda_min(A_hat) = {a_min:.6g}, eps_A = {params.eps_A:g}",
            holds=bool(a_min >= params.eps_A * (1 - 1e-9)),
        ),
        Claim(
            scenario=name,
            where="Lemma 5.4.2 (i)",
            claim="norm(sigma_a(t)) = norm(sigma_a(0)) for all t",
            thesis_value="norm(sigma_a) constant for all t",
            measured=f"max abs(norm(sigma_a(t)) - norm(sigma_a(0))) = {sigma_dev:.3g} over "
            f"{t[-1]:g} s",
            holds=bool(sigma_dev < 1e-6),
        ),
    ]
    if not noisy:
        alpha = float(params.alpha)
        delta = ds["delta"].values  # (T, V, M)
        bound = np.abs(delta[0]) * np.exp(-alpha * t)[:, None, None]
        gap = float(np.abs(np.abs(delta) - bound).max())
        claims.append(
            Claim(
                scenario=name,
                where="Lemma 5.3.1 (i)",
                claim="delta_i' = -alpha delta_i: the filter errors decay exponentially",
                thesis_value="delta_i -> 0 exponentially, rate alpha",
                measured=f"max abs(delta_i(0)) = {np.abs(delta[0]).max():.4g}; max over t of "
                f"abs(abs(delta_i(t)) - abs(delta_i(0)) exp(-alpha t)) = {gap:.3g} "
                f"(alpha = {alpha:g})",
                holds=bool(gap < 1e-6 * max(1.0, float(np.abs(delta[0]).max()))),
            )
        )
    return claims


def _noise(name, ds, sd: float) -> Claim:
    t = ds["time"].values
    err = ds["tracking_error"].values.max(axis=1)
    last = err[_last(t)]
    return Claim(
        scenario=name,
        where="Sec. 5.5, Cases 5-6",
        claim="with range noise the vehicle converges to a close neighbourhood of p_A*",
        thesis_value="within a close neighbourhood of p_A*",
        measured=f"range noise standard deviation {sd:.4g}: over the last 50 s norm(p_A - p_A*) "
        f"has max {last.max():.4g}, mean {last.mean():.4g}; at the end {err[-1]:.4g}",
        holds=bool(last.max() < NEIGHBOURHOOD),
    )


def _case_claims(name: str):
    def check(ds, transient: float) -> list[Claim]:
        sc, params = scenario_of(ds)
        sd = float(sc.sensing.noise.model_dump().get("station_range", 0.0))
        claims = [] if sd > 0 else _convergence(name, ds)
        if sd > 0:
            claims.append(_noise(name, ds, sd))
        claims += _invariants(name, ds, params, noisy=sd > 0)
        if name == "fig5.10":
            bar = float(np.max(np.abs(np.atleast_1d(params.h)))) * float(
                np.linalg.norm(params.sigma_a0)
            )
            claims.insert(
                0,
                Claim(
                    scenario=name,
                    where="Assumption 5.4.3",
                    claim="kappa > sigma_bar_a (needed by Thm 5.4.1)",
                    thesis_value="kappa > sigma_bar_a (assumed)",
                    measured=f"kappa = {params.kappa:g}, sigma_bar_a = max abs(h) "
                    f"norm(sigma_a(0)) = {bar:g}: the assumption fails; see the convergence row "
                    "for what happens",
                    holds=bool(params.kappa > bar),
                ),
            )
        if name in ("fig5.14", "ch5-case6-clean", "ch5-case6-sd"):
            e_err = ds["e_error"].values.reshape(ds.sizes["time"], -1).max(axis=1)
            claims.append(
                Claim(
                    scenario=name,
                    where="Sec. 5.5, Case 6",
                    claim="with almost collinear stations e_hat_i does not converge to e_i",
                    thesis_value="e_hat_i does not converge to e_i",
                    measured=f"max norm(e_i - e_hat_i) at the end: {e_err[-1]:.4g}",
                    holds=bool(e_err[-1] >= LEVEL),
                )
            )
        return claims

    return check


CHAPTER5 = (
    "fig5.4",
    "fig5.6",
    "fig5.8",
    "fig5.10",
    "fig5.12",
    "fig5.14",
    "ch5-case6-clean",
    "ch5-case5-sd",
    "ch5-case6-sd",
    "ch5-3d",
    "ch5-five-vehicles",
)
CLAIMS_CH5 = {name: _case_claims(name) for name in CHAPTER5}
