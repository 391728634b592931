"""formationkit: formation graphs, distributed formation laws and a JAX closed-loop simulator.

Importing the package turns on 64-bit floats in JAX: the thesis's claims are
checked to tolerances that 32-bit arithmetic cannot meet. It does so without importing
JAX (which takes about a second), so that commands that do not compute start at once:
if JAX is imported already its flag is set, otherwise ``JAX_ENABLE_X64`` is set for the
import to come (and for the processes this one starts). For the same reason, before SciPy
is imported it sets ``SCIPY_ARRAY_API=1``, SciPy's switch for arrays of other libraries
than NumPy, which the ``crazyflie`` plant needs (:mod:`formationkit.dynamics.crazyflie`).

It also raises XLA:CPU's ``xla_cpu_small_while_loop_byte_threshold`` to
:data:`SMALL_LOOP_BYTES` (in ``XLA_FLAGS``, read when JAX starts its CPU backend, at its first
computation). XLA:CPU runs a program as a sequence of kernels ("thunks"), a loop's body a
kernel at a time per step, except for a loop whose body moves fewer bytes than that threshold
(1024 by default), which it compiles whole into one kernel. A formationkit run is a loop of
many small steps, for which the kernel-by-kernel dispatch is most of the time; compiled whole,
fig5.8's 2e5 RK4 steps take 0.19 s, not 3.3 s, and ch5-five-vehicles' adaptive run 0.27 s
(benchmarks/results-ch5.md). Results change by rounding (the order of some sums; the
chapter-5 records of tests/test_builtin_results.py moved by up to 2.2e-9).
``XLA_FLAGS`` that already set ``xla_backend_extra_options`` are left as they are, and a
process whose JAX computed before formationkit was imported keeps XLA's default.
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

SMALL_LOOP_BYTES = 1_000_000_000
"""XLA:CPU's ``xla_cpu_small_while_loop_byte_threshold`` set on import: every loop whose body
XLA can compile whole is compiled whole (a loop with a LAPACK call, for one, cannot)."""
SMALL_LOOP_FLAG = (
    f"--xla_backend_extra_options=xla_cpu_small_while_loop_byte_threshold={SMALL_LOOP_BYTES}"
)
"""What importing formationkit adds to ``XLA_FLAGS`` (a benchmark of an older commit's child
process takes it out, so that the commit runs as it shipped)."""
if "xla_backend_extra_options" not in os.environ.get("XLA_FLAGS", ""):
    os.environ["XLA_FLAGS"] = f"{os.environ.get('XLA_FLAGS', '')} {SMALL_LOOP_FLAG}".strip()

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
