"""The public API is listed once, in each package's ``__all__``, and pinned here.

A name added to or taken from the public API changes this test on purpose; every listed
name exists, and no public name is listed by two packages.
"""

from __future__ import annotations

import importlib

import pytest

PUBLIC = {
    "formationkit": [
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
    ],
    "formationkit.control": [
        "FormationProblem",
        "FormationSpec",
        "InitialState",
        "Law",
        "LeaderMotion",
        "LeaderReference",
        "REFERENCES",
        "Tracking",
        "WorldProblem",
    ],
    "formationkit.dynamics": [
        "ACCELERATION",
        "ANY_DERIVATIVE",
        "AdaptedPlant",
        "DoubleIntegrator",
        "Input",
        "NearIdentityUnicycle",
        "Plant",
        "SingleIntegrator",
        "UNICYCLE",
        "Unicycle",
        "VELOCITY",
        "VelocityTrackingDoubleIntegrator",
        "derivative",
    ],
    "formationkit.sim": [
        "RK4",
        "Adaptive",
        "ClosedLoop",
        "Euler",
        "Exponential",
        "FixedStep",
        "Solver",
        "Trajectory",
        "check_locality",
        "estimating_agents",
        "fixed_step",
        "load_dataset",
        "save_dataset",
        "simulate",
        "simulate_batch",
        "simulate_records",
    ],
    "formationkit.scenarios": [
        "Scenario",
        "apply_overrides",
        "builtin_names",
        "compose",
        "load_scenario",
        "parse_toml",
        "resolve",
        "validate",
    ],
}


@pytest.mark.parametrize("name", sorted(PUBLIC))
def test_all_is_pinned_and_every_name_exists(name):
    module = importlib.import_module(name)
    assert sorted(module.__all__) == sorted(PUBLIC[name])
    for attr in module.__all__:
        assert hasattr(module, attr), f"{name}.{attr}"


def test_no_name_is_public_in_two_packages():
    seen: dict[str, str] = {}
    for package, names in PUBLIC.items():
        for name in names:
            assert name not in seen, f"{name} is public in {seen.get(name)} and {package}"
            seen[name] = package
