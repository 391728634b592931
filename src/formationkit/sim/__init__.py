"""The closed-loop engine: ClosedLoop, integration and results."""

from formationkit.sim.differentiable import simulate_records
from formationkit.sim.integrate import simulate, simulate_batch
from formationkit.sim.scan import fixed_step
from formationkit.sim.solvers import RK4, Adaptive, Euler, Exponential, FixedStep, Solver
from formationkit.sim.system import ClosedLoop, check_locality
from formationkit.sim.trajectory import Trajectory, estimating_agents, load_dataset, save_dataset

__all__ = [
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
]
