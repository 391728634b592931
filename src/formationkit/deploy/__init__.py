"""Out of the simulator: a law in a vehicle's own loop, one process per agent, and logs.

:class:`Controller` (:mod:`formationkit.deploy.controller`) is the whole formation's law,
compiled once, NumPy in and out; :class:`AgentController` (:mod:`formationkit.deploy.agent`)
is agent i's share alone, fed only what agent i measures. :mod:`formationkit.deploy.mcap_log`
writes MCAP logs. The controllers import JAX, so they are imported when first asked for.
"""

_LAZY = {
    "AgentController": "formationkit.deploy.agent",
    "Controller": "formationkit.deploy.controller",
}


def __getattr__(name: str):
    if name in _LAZY:
        import importlib

        return getattr(importlib.import_module(_LAZY[name]), name)
    raise AttributeError(f"module 'formationkit.deploy' has no attribute {name!r}")


__all__ = ["AgentController", "Controller"]
