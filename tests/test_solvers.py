"""Solver objects: the built-ins registered through entry points, a user's own solver run
from a scenario file by name, and what a scenario's ``simulation.method`` refuses."""

from __future__ import annotations

from typing import ClassVar

import jax
import numpy as np
import pytest

import formationkit as fk
from formationkit.errors import FormationError, ScenarioError
from formationkit.registry import SOLVERS
from formationkit.scenarios import load_scenario, resolve
from formationkit.scenarios.build import build
from formationkit.sim import RK4, Adaptive, Euler, FixedStep, simulate, simulate_records


class Midpoint(FixedStep):
    """The explicit midpoint rule, second order: a user's solver."""

    name: ClassVar[str] = "midpoint_user"

    def step(self, rate, t, state, dt):
        k1 = rate(t, state)
        mid = jax.tree_util.tree_map(lambda x, k: x + dt / 2 * k, state, k1)
        k2 = rate(t + dt / 2, mid)
        return jax.tree_util.tree_map(lambda x, k: x + dt * k, state, k2)


@pytest.fixture(scope="module")
def midpoint():
    fk.register_solver(Midpoint)
    yield Midpoint
    SOLVERS.unregister(Midpoint.name)


def _built(*overrides: str):
    source, text = resolve("fig3.6")
    return build(load_scenario(text, source, ["simulation.duration=4", *overrides]), source)


def test_builtin_solvers_are_registered_through_entry_points():
    assert {"euler", "rk4", "adaptive"} <= set(SOLVERS.names())
    assert SOLVERS.get("rk4") is RK4 and SOLVERS.get("euler") is Euler
    assert SOLVERS.get("adaptive") is Adaptive
    assert _built().run_kwargs["solver"] == RK4()
    adaptive = _built("simulation.method=adaptive", "simulation.rtol=1e-9").run_kwargs["solver"]
    assert adaptive == Adaptive(rtol=1e-9, atol=1e-10)


def test_a_users_solver_runs_from_a_scenario_with_its_order(midpoint):
    """fig3.6 under the user's midpoint rule: its error against a fine RK4 run falls by about
    2^2 = 4 when dt halves, and the result says which solver made it."""
    errors = []
    for dt in (0.02, 0.01):
        b = _built(
            "simulation.method=midpoint_user", f"simulation.dt={dt}", "simulation.save_dt=0.1"
        )
        assert isinstance(b.run_kwargs["solver"], Midpoint)
        run = simulate(b.loop, b.state0, **{k: v for k, v in b.run_kwargs.items() if k != "seed"})
        assert run.attrs["integrator"] == "midpoint_user"
        fine = simulate(b.loop, b.state0, 4.0, 0.001, save_dt=0.1, solver=RK4())
        errors.append(float(np.abs(run["position"] - fine["position"]).max()))
    ratio = errors[0] / errors[1]
    print("midpoint errors", errors, "ratio", ratio)
    assert 3.5 < ratio < 4.5, (errors, ratio)
    # a fixed-step solver of the user's also runs the traced (differentiable) engine
    b = _built("simulation.method=midpoint_user", "simulation.save_dt=0.1")
    rec = simulate_records(
        b.loop, b.state0, 4.0, b.run_kwargs["dt"], save_dt=0.1, solver=Midpoint()
    )
    run = simulate(b.loop, b.state0, 4.0, b.run_kwargs["dt"], save_dt=0.1, solver=Midpoint())
    np.testing.assert_allclose(np.asarray(rec["position"]), run["position"], rtol=0, atol=1e-12)


def test_an_unknown_method_is_refused_naming_the_field_and_the_known_names():
    with pytest.raises(ScenarioError) as info:
        _built("simulation.method=midpoint")
    err = info.value
    assert err.field == "simulation.method"
    assert "unknown solver 'midpoint'" in str(err) and "'rk4'" in str(err)
    assert "\n" not in str(err)


def test_the_adaptive_solver_refuses_a_noisy_loop_on_simulation_method():
    with pytest.raises(ScenarioError) as info:
        _built("simulation.method=adaptive", "sensing.noise.relative_position=0.1")
    assert info.value.field == "simulation.method" and "noise-free" in str(info.value)


def test_registration_refuses_an_abstract_solver():
    class NoStep(FixedStep):
        name: ClassVar[str] = "no_step"

    with pytest.raises(FormationError, match="abstract.*step"):
        fk.register_solver(NoStep)
    with pytest.raises(FormationError, match="not a subclass"):
        fk.register_solver(int)
