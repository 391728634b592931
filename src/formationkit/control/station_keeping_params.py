"""The ``[law]`` table of ``station_keeping``: the parameters of (5.33)-(5.35) and its localiser.

The defaults are the values of the thesis's section 5.5 where it gives one; the others are
formationkit's choices, said so in their descriptions. "Shared or per vehicle" means one
value for every vehicle, or a list of one value per vehicle.
"""

from __future__ import annotations

from typing import Annotated

import numpy as np
from pydantic import AfterValidator, Field, ValidationInfo, field_validator

from formationkit.control.dither import DEFAULT_GAIN, check_gain_text, check_rates
from formationkit.estimation.localisation_settings import LocaliserSettings

__all__ = ["StationKeepingParams", "TargetPoints", "TargetDistances", "exactly_one_target"]

_Pos = Annotated[float, Field(gt=0, allow_inf_nan=False)]
_Fin = Annotated[float, Field(allow_inf_nan=False)]

TargetPoints = list[_Fin] | list[list[_Fin]] | None
"""A target p_A*, shared, or one per vehicle."""
TargetDistances = Annotated[
    list[list[Annotated[float, Field(ge=0, allow_inf_nan=False)]]] | None,
    Field(validate_default=True),  # so that giving neither is refused
]
"""The distances d_i* >= 0 of each vehicle to the M stations."""


def exactly_one_target(cls, distances, info: ValidationInfo):
    """A validator of ``target_distances``: exactly one of it and ``target_points`` given."""
    if "target_points" in info.data and (distances is None) == (info.data["target_points"] is None):
        given = "neither" if distances is None else "both"
        raise ValueError(f"give exactly one of target_points and target_distances, got {given}")
    return distances


def _nonzero_vectors(value):
    """``sigma_a0`` as it is if it (or each vector of it) is nonzero."""
    if np.any(np.linalg.norm(np.atleast_2d(np.asarray(value, dtype=float)), axis=-1) == 0):
        raise ValueError(f"must be nonzero (Assumption 5.4.2 iii), got {value}")
    return value


class StationKeepingParams(LocaliserSettings):
    """Station keeping (5.33)-(5.35) on the localiser (5.14)-(5.26); defaults: section 5.5's.

    The localiser's fields are those of
    :class:`~formationkit.estimation.localisation_settings.LocaliserSettings`.
    """

    target_points: TargetPoints = Field(
        None,
        description="The target p_A*, shared or per vehicle (one vector of length dim each); "
        "turned into the distances d_i* = norm(p_A* - p_i) when the scenario is built, so the "
        "law receives only the distances (thesis Case 1: [[8, 2]]). Give exactly one of this "
        "and target_distances.",
    )
    target_distances: TargetDistances = Field(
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
    h: Annotated[_Fin | list[_Fin], AfterValidator(check_rates)] = Field(
        1.0,
        description="2D: H = hJ of (5.37), a float (thesis: H = J; Case 4: 5J). 3D: [h1, h2] "
        "of the switching H(t) of (5.38), which a 3D scenario must give. Nonzero.",
    )
    rho: _Pos = Field(
        0.1,
        description="3D only: the ramp length rho of (5.39). The thesis asks for a small one and "
        "gives no value: formationkit's choice.",
    )
    sigma_a0: Annotated[list[_Fin] | list[list[_Fin]], AfterValidator(_nonzero_vectors)] = Field(
        [2.0, 0.0],
        description="sigma_a(0) of the dither (5.35), nonzero, shared or per vehicle (thesis: "
        "[2, 0]); a 3D scenario must give it.",
    )
    dither: Annotated[str, AfterValidator(check_gain_text)] = Field(
        DEFAULT_GAIN,
        description="f of (5.34), an expression of x, checked against Assumption 5.4.1 (f(0) = "
        "0, f(x) <= x, increasing, bounded; log(1+x) is refused as unbounded). The thesis "
        "names no f: formationkit's choice.",
    )
    p_hat_A0: list[_Fin] | list[list[_Fin]] | None = Field(
        None,
        description="The start of the trajectory generator (5.33), shared or per vehicle. The "
        "thesis leaves it arbitrary; none: formationkit starts it at the vehicle, p_A(0).",
    )

    _one_target = field_validator("target_distances")(exactly_one_target)
