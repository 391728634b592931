"""A base for the tests' own small laws, declaring what a law must declare.

The tests build their laws by hand (``ClosedLoop(plant, sensor, Law(...))``), not from
scenario files, so ``build`` is never called; a test law sets ``input`` to what its
plant takes and declares every variable it records.
"""

from __future__ import annotations

import equinox as eqx

from formationkit.control import FormationProblem, Law
from formationkit.dynamics.plant import VELOCITY, NoParams

BUILTIN_KINDS = (
    "own_position",
    "own_velocity",
    "relative_position",
    "distance",
    "neighbour_velocity",
    "station_range",
    "station_range_slope",
)


class BareLaw(Law):
    """Abstract base of the tests' laws: a velocity law reading any kind, recording nothing."""

    name = "test-law"
    Params = NoParams
    problem = FormationProblem
    input = VELOCITY
    default_plant = "single_integrator"
    measurements = BUILTIN_KINDS
    references = ("trajectory",)
    variables = {}
    figures = ()
    n_agents: int = eqx.field(static=True)

    @classmethod
    def build(cls, problem, params, sensor, plant):
        raise NotImplementedError("the tests build their laws by hand")
