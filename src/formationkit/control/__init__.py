"""Distributed formation laws, one module per family."""

from formationkit.control import (
    adaptive,
    adaptive_cfsfc,
    cfsfc,
    hierarchical,
    range_station_keeping,
    regulation,
    sliding_mode,
    speed_profile,
    station_keeping,
    target_capture,
    virtual_leader,
)
from formationkit.control.regulation import (
    RegulationLaw,
    regulation_chain,
    regulation_gain,
    regulation_input_matrix,
    regulation_output_matrix,
    regulation_state_space,
)

LAWS = {
    "virtual_leader": virtual_leader,
    "cfsfc": cfsfc,
    "hierarchical": hierarchical,
    "sliding_mode": sliding_mode,
    "regulation": regulation,
    "speed_profile": speed_profile,
    "adaptive_virtual_leader": adaptive,
    "adaptive_cfsfc": adaptive_cfsfc,
    "station_keeping": station_keeping,
    "target_capture": target_capture,
    "range_station_keeping": range_station_keeping,
}
"""Law name (as in scenario files) -> module exposing ``PLANT``, ``Params`` and ``build_loop``
(formations), or ``NEEDS = "world"`` and ``build_world`` (vehicles among stations)."""

__all__ = [
    "LAWS",
    "RegulationLaw",
    "regulation_chain",
    "regulation_gain",
    "regulation_input_matrix",
    "regulation_output_matrix",
    "regulation_state_space",
]
