"""examples/tune_regulation_gains.py: the cost falls, the effort bound holds, the gains stay > 0."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import numpy as np
import pytest

EXAMPLE = Path(__file__).resolve().parents[1] / "examples" / "tune_regulation_gains.py"


@pytest.fixture(scope="module")
def example():
    spec = importlib.util.spec_from_file_location("tune_regulation_gains", EXAMPLE)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _check(history, steps):
    assert len(history) == steps + 1  # no line search gave up
    costs = [h["cost"] for h in history]
    assert all(b < a for a, b in zip(costs, costs[1:], strict=False))  # every step descends
    assert costs[-1] < 0.95 * costs[0]
    for h in history:
        assert h["effort"] <= h["bound"]
        assert np.all(h["gains"] > 0) and np.all(np.isfinite(h["gains"]))


def test_tune_lowers_the_cost_at_no_more_effort(example):
    history = example.tune(steps=3, duration=5.0)
    _check(history, 3)
    np.testing.assert_allclose(history[0]["gains"], [10, 6, 8, 10, 12])  # the thesis's gains
    assert history[0]["bound"] == history[0]["effort"]  # default bound: their effort


def test_tune_projects_an_infeasible_start_onto_the_bound(example):
    thesis = example.tune(steps=0, duration=5.0)[0]
    bound = 0.9 * thesis["effort"]
    history = example.tune(steps=3, effort_bound=bound, duration=5.0)
    _check(history, 3)
    start = history[0]
    assert start["bound"] == bound
    assert start["effort"] == pytest.approx(bound, rel=1e-9)  # scaled down onto the bound
    ratio = start["gains"] / thesis["gains"]
    np.testing.assert_allclose(ratio, ratio[0], rtol=1e-12)  # by one common factor
    assert ratio[0] < 1


def test_main_prints_the_table_and_the_numbers_hold_under_the_adaptive_engine(example, capsys):
    history = example.main(["--steps", "2", "--duration", "5"])
    out = capsys.readouterr().out
    assert "iter" in out and "k5" in out and "% lower" in out and "Adaptive()" in out
    cost, effort = example.engine_check(history[-1]["gains"], duration=5.0)
    assert cost == pytest.approx(history[-1]["cost"], rel=1e-5)
    assert effort == pytest.approx(history[-1]["effort"], rel=1e-5)
