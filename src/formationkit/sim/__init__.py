"""The closed-loop engine: ClosedLoop, integration and results."""

from formationkit.sim.differentiable import simulate_records
from formationkit.sim.integrate import fixed_step, simulate, simulate_batch
from formationkit.sim.system import ClosedLoop, check_locality
from formationkit.sim.trajectory import Trajectory, estimating_agents, load_dataset, save_dataset

__all__ = [
    "ClosedLoop",
    "Trajectory",
    "check_locality",
    "estimating_agents",
    "fixed_step",
    "load_dataset",
    "save_dataset",
    "simulate",
    "simulate_batch",
    "simulate_records",
]
