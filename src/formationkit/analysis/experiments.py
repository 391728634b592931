"""The experiments beyond one built-in scenario that ``formationkit reproduce`` runs.

Each :class:`Experiment` names its folder, what of the thesis (Guler 2015) it reproduces or
goes beyond, the choices it makes where the thesis is silent, and the function that runs it
and returns its claims (in the ``experiments_*`` modules of :mod:`formationkit.analysis`).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

from formationkit.analysis.experiments_ch5 import drift, false_minima
from formationkit.analysis.experiments_ch6 import capture_times
from formationkit.analysis.experiments_deploy import failure, faults, loss, margins
from formationkit.analysis.experiments_quad import regulation_gains
from formationkit.analysis.experiments_quad_adaptive import adaptive_mass


@dataclass(frozen=True)
class Experiment:
    """An experiment beyond one scenario: its folder, what it reproduces, and its function.

    ``run(out)`` writes under ``out/name/`` and returns its claims.
    """

    name: str
    run: Callable
    description: str
    thesis_figures: list[str] = field(default_factory=list)
    equations: list[str] = field(default_factory=list)
    choices: list[str] = field(default_factory=list)
    order: tuple = ()
    plants: tuple[str, ...] = ()
    """The registered plants it flies besides the integrators (it is skipped where one is
    :meth:`~formationkit.dynamics.Plant.unavailable`)."""


EXPERIMENTS = (
    Experiment(
        "ch3-quadrotor-gains",
        regulation_gains,
        "Beyond the thesis: fig3.6's regulation law (3.24) on single integrators and on "
        "Crazyflie quadrotors (crazyflow's physics and firmware) over a common scale of the "
        "thesis's gains, and the Crazyflies' gains tuned by gradient through the physics",
        equations=["(3.24)-(3.26)"],
        choices=[
            "Gains s k for 12 scales s from 0.05 to 1 (k the thesis's), one vmapped batch a "
            "plant; 50 s, rms distance error after 10 s; a Crazyflie below 0.2 m has crashed.",
            "Tuning: J = integral of ||zeta||^2 over 10 s, effort E = integral of ||u||^2 at "
            "most the grid's best's, 5 steps of formationkit.analysis.tuning from the grid's "
            "best (least J among the scales that fly).",
        ],
        order=(3, (99,)),
        plants=("crazyflie",),
    ),
    Experiment(
        "ch3-loss",
        loss,
        "Beyond the thesis: the rms distance error of the regulation, virtual-leader, CFSFC and "
        "hierarchical laws against independent message loss and against the mean burst length "
        "of Gilbert-Elliott loss at a stationary loss of 0.3",
        equations=["(3.24)", "(3.2)", "(3.5)", "(3.6)-(3.7)"],
        choices=[
            "Every law sampled every 10 ms (dt 10 ms); a lost message is held. The sweeps "
            "scenarios/sweeps/ch3-loss-*.toml (4 seeds) and ch3-burst-*.toml (3 seeds).",
        ],
        order=(3, (99,)),
    ),
    Experiment(
        "ch4-crazyflie-mass",
        adaptive_mass,
        "Beyond the thesis: chapter 4's adaptive virtual-leader law on Crazyflies "
        "(ch4-crazyflies) with no payload, 20 % and 40 % of the identified mass, against the "
        "same law with its estimates held at the firmware's model and at the unloaded drone's "
        "estimates, and with the thesis's c",
        equations=["(4.6)", "(4.9)-(4.11)", "(4.15)", "(4.22)"],
        choices=[
            "True mass 1, 1.2 and 1.4 x crazyflow's identified 0.0434 kg (the firmware keeps "
            "its own), one vmapped batch a law; 40 s, errors after 20 s.",
            "Held estimates: P(0) = 1e-12 I and no resetting, so (4.9) moves them by < 1e-9.",
        ],
        order=(4, (99,)),
        plants=("crazyflie",),
    ),
    Experiment(
        "ch5-ch6-faults",
        faults,
        "Beyond the thesis: station keeping (fig5.4) and range-only target capture (fig6.4) "
        "against range dropouts and outliers",
        equations=["(5.33)-(5.35)", "(6.15)-(6.16)"],
        choices=[
            "fig5.4 for 30 s at a 2-ms period (rms error over 15-30 s, 2 seeds); fig6.4 for 60 s "
            "at 10 ms (capture time, 3 seeds). The sweeps scenarios/sweeps/ch5-faults-*.toml and "
            "ch6-faults-*.toml.",
        ],
        order=(5, (99,)),
    ),
    Experiment(
        "ch3-margins",
        margins,
        "Beyond the thesis: the delay margin and the largest sampling period of the regulation "
        "law (3.24) on fig3.6, measured on [deployment] runs beside the exact margins of (3.27), "
        "and those of the virtual-leader (3.2), CFSFC (3.5) and hierarchical (3.6)-(3.7) laws",
        equations=["(3.24)", "(3.27)", "(3.2)", "(3.5)", "(3.6)-(3.7)"],
        choices=[
            "Each margin starts from the one-step bracket a full bisection found and checks both "
            "ends (2 runs); an end that fails widens the bracket and the search bisects.",
            "Stable: the gap of two runs from two starts decays (linear loops), the distance "
            "error decays from 0.01 m off the shape (CFSFC), the formation comes to rest "
            "(hierarchical, whose dead zone stops it in finite time).",
            "Steps of 1 ms (fig3.6), 15 ms (virtual leader), 2 and 5 ms (CFSFC), 2 ms "
            "(hierarchical): 0.6-2 % of each margin; a delay runs with the law sampled every step.",
        ],
        order=(3, (99,)),
    ),
    Experiment(
        "ch5-false-minima",
        false_minima,
        "Section 5.2: where the convex law (5.6) and the gradient law of (5.9) end, from a "
        "40 x 40 grid of starts, for Case 1's target (inside the stations' triangle) and "
        "Case 2's (outside)",
        equations=["(5.6)", "(5.9)"],
        choices=[
            "Starts on a 40 x 40 grid over [-20, 30]^2; (5.9) runs with equal weights and with "
            "the unequal weights (0.1, 10, 2), under which the outside target has a false minimum.",
            "A critical point is classified by scipy's minimiser and a finite-difference Hessian.",
        ],
        order=(5, (5, 2)),
    ),
    Experiment(
        "ch6-capture",
        capture_times,
        "Proposition 6.2.1: the phase portrait of (6.12) (Fig. 6.3) for the gains of (6.22), and "
        "the capture time of fig6.4 over 72 initial headings (filtered and true range rate) and "
        "over the filter pole alpha",
        thesis_figures=["6.3"],
        equations=["(6.12)", "(6.15)-(6.16)"],
        choices=["The thesis gives no initial heading: 72 headings 5 degrees apart are swept."],
        order=(6, (6, 3)),
    ),
    Experiment(
        "ch5-drift",
        drift,
        "Remark 5.1.1, beyond the thesis: Case 1 with stations drifting at constant speed, the "
        "rms error of norm(p_A - p_A*) over the second half of the run against the speed",
        equations=["(5.1)"],
        choices=["The sweep scenarios/sweeps/ch5-drift.toml: speeds 0 to 0.2 m/s, one direction."],
        order=(5, (99,)),
    ),
    Experiment(
        "ch3-failure",
        failure,
        "Beyond the thesis: agent 3 of fig3.6 failing at t = 10 s (stop, freeze, vanish): what "
        "its followers 4 and 5 and the rest of the formation do under (3.24)",
        equations=["(3.24)", "(3.17)"],
        choices=["(3.24) sampled every 10 ms, 30 s; Remark 3.5.1's switch to A_{i-2} is not run."],
        order=(3, (99,)),
    ),
)
"""Experiments beyond the built-in scenarios, listed longest first (about 90 s down to 4 s on
a 2-core machine): the order :func:`reproduce_all` starts them in, before the scenarios, when
its folder holds no earlier run."""
