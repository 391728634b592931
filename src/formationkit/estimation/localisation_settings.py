"""The settings of :class:`~formationkit.estimation.localisation.RangeLocaliser`, in one place.

:class:`LocaliserSettings` holds every setting of the localiser of section 5.3 with its
default (the thesis's section 5.5 where it gives one) and its constraints, alone and
against the others (``rho_min < rho0 <= rho_max``). ``station_keeping``'s ``Params`` are
LocaliserSettings (they add the law's own fields), so a scenario's values are checked
once, by them, and the localiser built of them checks nothing again.
"""

from __future__ import annotations

from typing import Annotated, Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationInfo, field_validator

from formationkit.estimation.least_squares_settings import LeastSquaresSettings

_Pos = Annotated[float, Field(gt=0, allow_inf_nan=False)]


class LocaliserSettings(BaseModel):
    """The filters (5.12)-(5.13), the least squares (5.14)-(5.16) and ``A_hat`` (5.25)."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    alpha: _Pos = Field(
        1.0,
        description="The filter pole alpha (1/s) of (5.12)-(5.13), (5.20), (5.23). The thesis "
        "gives no value: formationkit's choice.",
    )
    beta: _Pos = Field(0.9, description="The forgetting factor beta of (5.15) (thesis).")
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
    rho0: _Pos = Field(
        10.0,
        validate_default=True,  # checked against the fields before it
        description="P(0) = rho0 I, and P after a reset (5.16) (thesis); rho_min < rho0 <= "
        "rho_max.",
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
    resetting: bool = Field(True, description="The covariance reset of (5.16); false turns it off.")

    @field_validator("rho0")
    @classmethod
    def _between_the_bounds(cls, rho0, info: ValidationInfo):
        low, top = info.data.get("rho_min"), info.data.get("rho_max")
        if low is not None and top is not None and not low < rho0 <= top:
            raise ValueError(f"must lie in (rho_min, rho_max] = ({low:g}, {top:g}], got {rho0:g}")
        return rho0

    def least_squares(self) -> LeastSquaresSettings:
        """The settings of the least squares (5.14)-(5.16): forgetting beta, the bound rho_max,
        the reset to rho0 I at rho_min; unnormalised, the orthogonal projection printed under
        (5.16), rows that are vectors. Within the bounds these settings are checked to lie in,
        they are LeastSquaresSettings too, and are not checked again."""
        return LeastSquaresSettings.model_construct(
            mu=self.rho_min,
            P0=self.rho0,
            reset_to="P0" if self.resetting else "none",
            normalised=False,  # (5.14): P (z - z_hat) phi, no normalisation
            forgetting=self.beta,
            rho_max=self.rho_max,
            weighted_projection=False,  # the operator printed under (5.16)
            layout="vector",
        )
