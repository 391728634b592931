"""formationkit: formation graphs, distributed formation laws and a JAX closed-loop simulator.

Importing the package turns on 64-bit floats in JAX: the thesis's claims are
checked to tolerances that 32-bit arithmetic cannot meet. It does so without importing
JAX (which takes about a second), so that commands that do not compute start at once:
if JAX is imported already its flag is set, otherwise ``JAX_ENABLE_X64`` is set for the
import to come (and for the processes this one starts). For the same reason, before SciPy
is imported it sets ``SCIPY_ARRAY_API=1``, SciPy's switch for arrays of other libraries
than NumPy, which the ``crazyflie`` plant needs (:mod:`formationkit.dynamics.crazyflie`).
"""

from __future__ import annotations

import os
import sys

if "jax" in sys.modules:
    sys.modules["jax"].config.update("jax_enable_x64", True)
else:
    os.environ["JAX_ENABLE_X64"] = "True"
if "scipy" not in sys.modules:
    # The crazyflie plant (the quad extra, crazyflow) runs SciPy's rotations on JAX arrays,
    # which SciPy allows only when SCIPY_ARRAY_API=1 was set before SciPy was first imported.
    os.environ.setdefault("SCIPY_ARRAY_API", "1")

from formationkit.errors import (  # noqa: E402
    FormationError,
    GraphError,
    ScenarioError,
    SimulationError,
)
from formationkit.registry import (  # noqa: E402
    load_plugin,
    register_law,
    register_measurement,
    register_plant,
    register_solver,
)

__version__ = "0.1.0"

_LAZY = {"Controller": "formationkit.deploy", "AgentController": "formationkit.deploy"}
"""Names re-exported here whose modules import JAX: imported when first asked for."""


def __getattr__(name: str):
    if name in _LAZY:
        import importlib

        return getattr(importlib.import_module(_LAZY[name]), name)
    raise AttributeError(f"module 'formationkit' has no attribute {name!r}")


__all__ = [
    "AgentController",
    "Controller",
    "FormationError",
    "GraphError",
    "ScenarioError",
    "SimulationError",
    "__version__",
    "load_plugin",
    "register_law",
    "register_measurement",
    "register_plant",
    "register_solver",
]
