"""Distributed formation laws: the :class:`Law` contract and one module per family.

Every law is a final :class:`Law` subclass registered by name
(:mod:`formationkit.registry`); the built-in ones are registered through formationkit's
own entry points, as a plugin package's are. Importing this package imports no law
module: a law's module is imported when its name is first looked up.
"""

from formationkit.control.law import REFERENCES, Law, Tracking
from formationkit.control.problems import FormationProblem, WorldProblem
from formationkit.control.setup import FormationSpec, InitialState, LeaderMotion, LeaderReference

__all__ = [
    "REFERENCES",
    "FormationProblem",
    "FormationSpec",
    "InitialState",
    "Law",
    "LeaderMotion",
    "LeaderReference",
    "Tracking",
    "WorldProblem",
]
