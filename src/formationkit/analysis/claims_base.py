"""What every chapter's claim checks share: the :class:`Claim` record and a few helpers.

The chapter modules (``claims_ch3`` ... ``claims_ch6``) import from here only, and
:mod:`formationkit.analysis.claims` assembles their checks into one table, so the
imports go one way: ``claims_base`` <- ``claims_chN`` <- ``claims``.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass(frozen=True)
class Claim:
    """One checked claim: where the thesis makes it, what it says, what was measured.

    ``thesis_value`` is what the thesis says the number or outcome is (at most 60
    characters, no ``|``), "(beyond the thesis)" for formationkit's own checks. It is
    keyword-only, so a positional construction ``Claim(scenario, where, claim,
    measured, holds)`` still works.
    """

    scenario: str
    where: str
    claim: str
    thesis_value: str = field(default="", kw_only=True)
    measured: str
    holds: bool


def law_params(sc):
    """The validated ``Params`` of scenario ``sc``'s law (its registered class's model)."""
    from formationkit.scenarios.build import law_params as params_of

    return params_of(sc, str(sc.name))[1]


def scenario_of(ds):
    """The validated scenario of a result and its law's ``Params``: ``(scenario, params)``.

    Read from the scenario text the result keeps (attribute ``scenario``), its name
    (``scenario_name``) and its ``--set`` overrides (``overrides``, joined by ``"; "``).
    """
    from formationkit.scenarios import load_scenario

    overrides = [o for o in str(ds.attrs.get("overrides", "")).split("; ") if o]
    sc = load_scenario(str(ds.attrs["scenario"]), str(ds.attrs.get("scenario_name")), overrides)
    return sc, law_params(sc)


def settle_time(t, err, level: float) -> float:
    """First record time after which ``err`` stays below ``level`` (``inf`` if it ends above)."""
    above = np.flatnonzero(np.asarray(err) >= level)
    if above.size == 0:
        return float(t[0])
    return float("inf") if above[-1] == len(t) - 1 else float(t[above[-1] + 1])


def below_from(t, err, level: float) -> str:
    """``"below <level> from t = <settle> s"``, or ``"not below <level> at the end"``."""
    settle = settle_time(t, err, level)
    if np.isinf(settle):
        return f"not below {level:g} at the end"
    return f"below {level:g} from t = {settle:.4g} s"


def _projection(ds, params) -> tuple[bool, float]:
    """Whether beta_hat lay in S (4.10) at every record, and the smallest abs(det beta_hat).

    Over the agents whose input applies the estimates (not the adaptive CFSFC leader).
    """
    from formationkit.estimation.projection import BetaRowSet
    from formationkit.sim import estimating_agents

    ds = estimating_agents(ds)
    beta_hat = ds["theta_hat"].values[..., 1:]
    signs = np.sign(np.diag(np.asarray(params.beta_hat0, float)))
    inside = bool(np.all(np.asarray(BetaRowSet(signs, params.M1, params.M2).contains(beta_hat))))
    return inside, float(np.abs(ds["det_beta_hat"].values).min())


def projection_claim(name, ds, params) -> Claim:
    """Lemma 4.3.1 (ii): beta_hat of ``ds`` in S (4.10) and nonsingular at every record."""
    inside, min_det = _projection(ds, params)
    return Claim(
        scenario=name,
        where="Lemma 4.3.1 (ii), Remark 4.3.2, (4.10)",
        claim="projection keeps beta_hat in S, hence nonsingular, at every step",
        thesis_value="beta_hat in S, nonsingular, for all t",
        measured=f"beta_hat in S at every record: {inside}; min abs(det beta_hat) = {min_det:.4g}",
        holds=bool(inside and min_det > 0),
    )
