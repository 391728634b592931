"""The deployment experiments of make reproduce (analysis/experiments_deploy.py): each runs,
writes its figures and returns claims of the report's structure; fig3.6's measured margins agree
with those of (3.27)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from formationkit.analysis import experiments_deploy as ed
from formationkit.analysis.claims_base import Claim


def _check(claims, scenario: str, count: int) -> None:
    assert len(claims) == count
    for c in claims:
        assert isinstance(c, Claim) and c.scenario == scenario
        assert c.where and c.claim and c.measured and isinstance(c.holds, bool)
        assert c.thesis_value.strip() and len(c.thesis_value) <= 60 and "|" not in c.thesis_value


def test_the_four_experiments_are_make_reproduces():
    from formationkit.reproduce import EXPERIMENTS

    runs = {e.name: e.run for e in EXPERIMENTS}
    assert runs["ch3-margins"] is ed.margins and runs["ch3-loss"] is ed.loss
    assert runs["ch5-ch6-faults"] is ed.faults and runs["ch3-failure"] is ed.failure


def test_the_bisection_widens_a_wrong_bracket_and_counts_its_runs():
    calls = []

    def stable(steps):
        calls.append(steps)
        return steps <= 37

    assert ed._bisect(stable, 37, 38) == (37, 38) and calls == [37, 38]  # the bracket holds
    assert ed._bisect(stable, 30, 31) == (37, 38)  # a stable upper end widens upwards
    assert ed._bisect(stable, 40, 41) == (37, 38)  # an unstable lower end widens downwards
    assert ed._bisect(lambda steps: False, 3, 4) == (0, 1)  # unstable at one step


def test_fig36_margins_agree_with_the_exact_margins_of_3_27(tmp_path):
    """Delay margin pi/24 = 0.1309 s and sampling margin 1/6 s of (3.27): the measured brackets
    [0.130, 0.131] s and [0.166, 0.167] s, at 1-ms steps."""
    claims = ed.margins(tmp_path, laws=ed.MARGIN_LAWS[:1])
    _check(claims, "ch3-margins", 2)
    assert all(c.holds for c in claims), [c.measured for c in claims]
    folder = tmp_path / "ch3-margins"
    assert (folder / "delay-and-sampling-margins.png").stat().st_size > 0
    csv = (folder / "margins.csv").read_text().splitlines()
    assert csv[1].startswith("fig3.6,0.130-0.131,0.1309,0.166-0.167,0.1667,1,gap,")
    assert "| fig3.6 |" in (folder / "margins.md").read_text()


def test_the_exact_margins_of_the_linear_loops():
    delay, period = ed.linear_margins("fig3.6")
    assert delay == pytest.approx(np.pi / 24) and period == pytest.approx(1 / 6)
    delay, period = ed.linear_margins("ch3-virtual-leader")  # -k I, k = 1
    assert delay == pytest.approx(np.pi / 2) and period == pytest.approx(2.0)
    assert ed.linear_margins("ch3-cfsfc") is None


def test_a_margin_search_from_a_wrong_bracket_finds_the_same_margin(tmp_path):
    law = dataclasses.replace(ed.MARGIN_LAWS[0], grids={"period": (0.001, 163, 164)})
    row = ed.measure_margin(law, "period")
    assert (row["stable"], row["unstable"]) == (0.166, 0.167)
    assert row["runs"] > 2


def test_message_loss_of_the_virtual_leader(tmp_path):
    claims = ed.loss(tmp_path, laws=("virtual-leader",))
    _check(claims, "ch3-loss", 1)
    assert claims[0].holds, claims[0].measured  # the error rises with loss and burst length
    folder = tmp_path / "ch3-loss"
    assert (folder / "error-against-message-loss.png").stat().st_size > 0
    assert (folder / "ch3-loss-virtual-leader" / "summary.csv").is_file()
    assert (folder / "ch3-burst-virtual-leader" / "summary.csv").is_file()


def test_agent_3_failing_takes_its_followers_along(tmp_path):
    claims = ed.failure(tmp_path)
    _check(claims, "ch3-failure", 3)
    assert [c.claim.split(":")[0] for c in claims] == ["stop", "freeze", "vanish"]
    assert all(c.holds for c in claims), [c.measured for c in claims]
    assert (tmp_path / "ch3-failure" / "agent-3-failing-at-10-s.png").stat().st_size > 0
