"""formationkit: formation graphs, distributed formation laws and a JAX closed-loop simulator.

Importing the package turns on 64-bit floats in JAX: the thesis's claims are
checked to tolerances that 32-bit arithmetic cannot meet.
"""

from __future__ import annotations

import jax

jax.config.update("jax_enable_x64", True)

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

__all__ = [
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
