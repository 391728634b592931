"""The ``[law]`` table of ``station_keeping``: the parameters of (5.33)-(5.35) and its localiser.

The defaults are the values of the thesis's section 5.5 where it gives one; the others are
formationkit's choices, said so in their descriptions. "Shared or per vehicle" means one
value for every vehicle, or a list of one value per vehicle.
"""

from __future__ import annotations

from typing import Annotated, Literal

from pydantic import BaseModel, ConfigDict, Field

from formationkit.control.dither import DEFAULT_GAIN

__all__ = ["StationKeepingParams"]

_Pos = Annotated[float, Field(gt=0, allow_inf_nan=False)]
_Fin = Annotated[float, Field(allow_inf_nan=False)]


class StationKeepingParams(BaseModel):
    """Station keeping (5.33)-(5.35) on the localiser (5.14)-(5.26); defaults: section 5.5's."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    target_points: list[_Fin] | list[list[_Fin]] | None = Field(
        None,
        description="The target p_A*, shared or per vehicle (one vector of length dim each); "
        "turned into the distances d_i* = norm(p_A* - p_i) when the scenario is built, so the "
        "law receives only the distances (thesis Case 1: [[8, 2]]). Give exactly one of this "
        "and target_distances.",
    )
    target_distances: list[list[_Fin]] | None = Field(
        None,
        description="The distances d_i* (m) directly, one list of M floats >= 0 per vehicle; "
        "distances that no point has are refused, naming the stations (e.g. the triangle "
        "inequality failing for two of them).",
    )
    station_guess: list[list[_Fin]] | list[list[list[_Fin]]] = Field(
        description="The initial guesses p_hat_i(0) of the M stations, shared or per vehicle; "
        "with parametrisation = 'relative' the estimator starts at e_hat_i(0) = p_hat_i(0) - "
        "p_hat_N(0) and p_hat_N(0). Every estimated row must start inside the ball of radius R."
    )
    kappa: _Pos = Field(
        10.0,
        description="kappa of (5.34) (thesis: 10; 50 in Case 3). Assumption 5.4.3 asks kappa > "
        "max abs(h) norm(sigma_a(0)); it is not checked (fig5.10 breaks it, as the thesis's "
        "Case 4 does).",
    )
    h: _Fin | list[_Fin] = Field(
        1.0,
        description="2D: H = hJ of (5.37), a float (thesis: H = J; Case 4: 5J). 3D: [h1, h2] "
        "of the switching H(t) of (5.38), which a 3D scenario must give. Nonzero.",
    )
    rho: _Pos = Field(
        0.1,
        description="3D only: the ramp length rho of (5.39). The thesis asks for a small one and "
        "gives no value: formationkit's choice.",
    )
    sigma_a0: list[_Fin] | list[list[_Fin]] = Field(
        [2.0, 0.0],
        description="sigma_a(0) of the dither (5.35), nonzero, shared or per vehicle (thesis: "
        "[2, 0]); a 3D scenario must give it.",
    )
    dither: str = Field(
        DEFAULT_GAIN,
        description="f of (5.34), an expression of x, checked against Assumption 5.4.1 (f(0) = "
        "0, f(x) <= x, increasing, bounded; log(1+x) is refused as unbounded). The thesis "
        "names no f: formationkit's choice.",
    )
    alpha: _Pos = Field(
        1.0,
        description="The filter pole alpha (1/s) of (5.12)-(5.13), (5.20), (5.23). The thesis "
        "gives no value: formationkit's choice.",
    )
    beta: _Pos = Field(0.9, description="The forgetting factor beta of (5.15) (thesis).")
    rho0: _Pos = Field(
        10.0,
        description="P(0) = rho0 I, and P after a reset (5.16) (thesis); rho_min < rho0 <= "
        "rho_max.",
    )
    rho_min: _Pos = Field(
        0.001, description="P is reset where lambda_min(P) reaches rho_min (5.16) (thesis)."
    )
    rho_max: _Pos = Field(
        100.0,
        description="The bound lambda_max(P) <= rho_max of (5.15) (thesis). At the bound, P' = 0 "
        "while the update would raise lambda_max (in any direction of a repeated top "
        "eigenvalue), and the update applies again once it would lower it: formationkit's "
        "reading of (5.15) as printed (its Filippov solution), recorded as bound_held; RK4 "
        "decides the mode at step ends, the adaptive solver locates its switches.",
    )
    R: _Pos = Field(
        5000.0,
        description="Radius of the projection that keeps every estimated row in norm <= R "
        "(5.14), Assumption 5.3.1 (thesis).",
    )
    eps_A: _Pos = Field(0.01, description="The floor of lambda_min(A_hat) in (5.25) (thesis).")
    parametrisation: Literal["relative", "absolute"] = Field(
        "relative",
        description="'relative': estimate e_i = p_i - p_N and p_N, (5.21) and (5.24), the "
        "localiser that section 5.4 and Theorem 5.4.1 use; 'absolute': estimate every p_i, "
        "(5.14).",
    )
    filter_start: Literal["zero", "rest"] = Field(
        "zero",
        description="The filter states at t = 0: zero, so the filter errors delta_i of "
        "(5.27)-(5.28) start nonzero and decay as exp(-alpha t); or at rest on the first "
        "sample, so the models are exact from t = 0. The thesis does not say: formationkit's "
        "choice.",
    )
    form: Literal["information", "covariance"] = Field(
        "information",
        description="The estimator's state: Q = P^-1 and r = Q theta_hat (the same estimator, "
        "without the stiffness of P phi phi^T early in a run), or theta_hat and P as printed "
        "in (5.14)-(5.15). formationkit's choice.",
    )
    p_hat_A0: list[_Fin] | list[list[_Fin]] | None = Field(
        None,
        description="The start of the trajectory generator (5.33), shared or per vehicle. The "
        "thesis leaves it arbitrary; none: formationkit starts it at the vehicle, p_A(0).",
    )
    resetting: bool = Field(True, description="The covariance reset of (5.16); false turns it off.")
