"""Agent models, vectorised over agents (thesis section 2.1.4), and the plant contract."""

from formationkit.dynamics.integrators import (
    DoubleIntegrator,
    SingleIntegrator,
    VelocityTrackingDoubleIntegrator,
)
from formationkit.dynamics.plant import (
    ACCELERATION,
    ANY_DERIVATIVE,
    UNICYCLE,
    VELOCITY,
    AdaptedPlant,
    Input,
    Plant,
    derivative,
)
from formationkit.dynamics.unicycle import NearIdentityUnicycle, Unicycle

__all__ = [
    "ACCELERATION",
    "ANY_DERIVATIVE",
    "UNICYCLE",
    "VELOCITY",
    "AdaptedPlant",
    "DoubleIntegrator",
    "Input",
    "NearIdentityUnicycle",
    "Plant",
    "SingleIntegrator",
    "Unicycle",
    "VelocityTrackingDoubleIntegrator",
    "derivative",
]
