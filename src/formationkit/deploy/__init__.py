"""Out of the simulator: a law in a vehicle's own loop, one process per agent, and logs.

:mod:`formationkit.deploy.controller` holds :class:`Controller` (the whole formation's law,
compiled once, NumPy in and out) and :class:`AgentController` (agent i's share alone, fed only
what agent i measures).
"""

from formationkit.deploy.agent import AgentController
from formationkit.deploy.controller import Controller

__all__ = ["AgentController", "Controller"]
