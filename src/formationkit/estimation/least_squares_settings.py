"""The settings of :class:`~formationkit.estimation.least_squares.LeastSquares`, in one place.

:class:`LeastSquaresSettings` holds every setting with its default and its constraints,
alone (its field types, which a law's ``Params`` reuse for the settings it exposes) and
against the others (``rho_max > mu``; ``lambda_min(P0) >= mu`` with ``reset_to="P0"``,
:func:`check_reset_level`, also run by the laws' ``Params``; ``lambda_max(P0) <= rho_max``).
``LeastSquares(mu=..., ...)`` checks its values through it (a bad one is a
:class:`~formationkit.errors.FormationError` naming ``estimator.<setting>``);
``LeastSquares(settings=...)`` takes settings checked already and checks nothing again.
"""

from __future__ import annotations

from typing import Annotated, Literal, get_args

import numpy as np
from pydantic import (
    AfterValidator,
    BaseModel,
    BeforeValidator,
    ConfigDict,
    Discriminator,
    Field,
    Tag,
    ValidationInfo,
    field_validator,
)

Positive = Annotated[float, Field(gt=0, allow_inf_nan=False)]
"""A finite number > 0."""
ResetLevel = Positive
"""``mu``, the reset level of (4.9) (rho_min of (5.16))."""
ScalarCovariance = Positive
"""A scalar ``P0``, meaning ``P0 I``."""
ResetTarget = Literal["mu", "P0", "none"]
"""What ``P`` is reset to where ``lambda_min(P) < mu``: ``mu I``, ``P0``, or no reset."""
RESET_TARGETS = get_args(ResetTarget)
"""The values of ``reset_to``."""


def _plain(value):
    """An array as a float (0-d) or nested lists, for the field types; others as they are."""
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        return value
    return float(arr) if arr.ndim == 0 else arr.tolist()


def _positive_definite(rows):
    p0 = np.asarray(rows, dtype=float)
    if p0.ndim != 2 or p0.shape[0] != p0.shape[1]:
        raise ValueError(f"must be a scalar or a square matrix, got shape {p0.shape}")
    if not np.allclose(p0, p0.T, rtol=1e-12, atol=0.0):
        raise ValueError("must be symmetric")
    lam_min = float(np.linalg.eigvalsh(p0)[0])
    if lam_min <= 0:
        raise ValueError(f"must be positive definite, lambda_min = {lam_min:.3g}")
    return rows


Matrix = Annotated[
    list[list[Annotated[float, Field(allow_inf_nan=False)]]], AfterValidator(_positive_definite)
]
"""A symmetric positive definite matrix, as nested lists."""
Covariance = Annotated[
    Annotated[ScalarCovariance, Tag("scalar")] | Annotated[Matrix, Tag("matrix")],
    Discriminator(lambda v: "scalar" if np.ndim(v) == 0 else "matrix"),
    BeforeValidator(_plain),
]
"""``P0``: a scalar > 0 (meaning ``P0 I``) or an SPD ``(k, k)`` matrix."""


def eigenvalue_range(P0) -> tuple[float, float]:
    """``(lambda_min, lambda_max)`` of ``P0`` (a scalar is ``P0 I``)."""
    p0 = np.asarray(P0, dtype=float)
    if p0.ndim == 0:
        return float(p0), float(p0)
    lam = np.linalg.eigvalsh(p0)
    return float(lam[0]), float(lam[-1])


def check_reset_level(P0, mu, reset_to, name: str = "reset_to") -> None:
    """ValueError unless ``lambda_min(P0) >= mu`` when ``P`` is reset to ``P0`` (else a reset
    would lower ``P`` below the level that triggers it); ``name`` is ``reset_to``'s own."""
    lam_min = eigenvalue_range(P0)[0]
    if reset_to == "P0" and lam_min < mu:
        raise ValueError(f"lambda_min(P0) = {lam_min:.3g} < mu = {float(mu)} with {name}='P0'")


class LeastSquaresSettings(BaseModel):
    """The settings of :class:`~formationkit.estimation.least_squares.LeastSquares`.

    Fields are checked alone and in order, each against those before it.
    """

    model_config = ConfigDict(extra="forbid", frozen=True)

    mu: ResetLevel = Field(
        0.01,
        description="Reset level mu > 0 of (4.9): P is reset where lambda_min(P) < mu (the "
        "thesis gives no value in ch. 4); rho_min of (5.16).",
    )
    reset_to: ResetTarget = Field(
        "mu",
        description="'mu': P = mu I (the thesis's rule of (4.9)); 'P0': P = P0 (the usual rule "
        "of [82], (5.16)); 'none': no resetting, a smooth ODE an adaptive solver can run.",
    )
    rho_max: Annotated[float, Field(gt=0)] = Field(
        np.inf,
        validate_default=True,  # checked against the fields before it
        description="Upper bound of lambda_max(P) in (5.15), > mu (inf: unbounded).",
    )
    P0: Covariance = Field(
        10.0,
        validate_default=True,  # checked against the fields before it
        description="Initial covariance: a scalar > 0 (P0 I) or an SPD (m+1, m+1) matrix; "
        "lambda_min(P0) >= mu with reset_to = 'P0', lambda_max(P0) <= rho_max.",
    )
    forgetting: Annotated[float, Field(ge=0, allow_inf_nan=False)] = Field(
        0.0, description="The forgetting factor beta >= 0 of (5.15) (0: none, (4.9))."
    )
    normalised: bool = Field(
        True, description="psi^2 = 1 + phi^T phi (True, (4.9)) or psi^2 = 1 (False, (5.14))."
    )
    weighted_projection: bool = Field(
        True,
        description="A BallSet projects with the covariance P (True, [82]) or orthogonally "
        "(False, the operator printed under (5.16)).",
    )
    layout: Literal["alpha_beta", "vector"] = Field(
        "alpha_beta",
        description="'alpha_beta': rows [alpha_hat_j, beta_hat_j^T] of chapter 4, beta_hat(0) "
        "checked nonsingular; 'vector': rows are parameter vectors (stations, chapter 5).",
    )

    @field_validator("rho_max")
    @classmethod
    def _above_mu(cls, rho_max, info: ValidationInfo):
        mu = info.data.get("mu")
        if mu is not None and not rho_max > mu:
            raise ValueError(f"must be > mu = {float(mu)}, got {rho_max!r}")
        return rho_max

    @field_validator("P0")
    @classmethod
    def _within_levels(cls, P0, info: ValidationInfo):
        data = info.data
        if "mu" in data and "reset_to" in data:
            check_reset_level(P0, data["mu"], data["reset_to"])
        lam_max, top = eigenvalue_range(P0)[1], data.get("rho_max")
        if top is not None and lam_max > top:
            raise ValueError(f"lambda_max(P0) = {lam_max:.6g} > rho_max = {float(top):.6g}")
        return P0
