"""The thesis's claims as checks on results: the claim, what was measured, whether it held.

A claim that does not hold is reported, never tuned away. The checks live in one
module per thesis chapter (:mod:`~formationkit.analysis.claims_ch3` ...
:mod:`~formationkit.analysis.claims_ch6`), which share
:mod:`~formationkit.analysis.claims_base`; this module assembles them into
:data:`CLAIMS`, one check per built-in scenario. Claim texts avoid the character
``|`` (a Markdown table separator in the report): norms are written ``norm(x)`` and
absolute values ``abs(x)``.
"""

from __future__ import annotations

from collections.abc import Callable

from formationkit.analysis.claims_base import Claim, below_from, scenario_of, settle_time
from formationkit.analysis.claims_ch3 import CLAIMS_CH3, chattering_bands
from formationkit.analysis.claims_ch4 import CLAIMS_CH4
from formationkit.analysis.claims_ch5 import CLAIMS_CH5
from formationkit.analysis.claims_ch6 import CLAIMS_CH6
from formationkit.analysis.claims_vehicles import CLAIMS_VEHICLES

__all__ = [
    "CLAIMS",
    "Claim",
    "below_from",
    "chattering_bands",
    "check_claims",
    "scenario_of",
    "settle_time",
]

CLAIMS: dict[str, Callable] = {
    **CLAIMS_CH3,
    **CLAIMS_VEHICLES,
    **CLAIMS_CH4,
    **CLAIMS_CH5,
    **CLAIMS_CH6,
}
"""Built-in scenario name -> its check ``(ds, transient) -> list[Claim]``, chapter by chapter."""


def check_claims(name: str, ds, transient: float) -> list[Claim]:
    """The claims of built-in scenario ``name`` checked on its result (``[]`` if it has none)."""
    check = CLAIMS.get(name)
    return check(ds, transient) if check else []
