"""Bad input to the chapter-4 scenarios: one line naming the field, exit status 2, nothing written.

Each case changes one value of `fig4.2` or `fig4.5` with ``--set`` in the way the
thesis's assumptions forbid: a beta breaking Assumption 4.2.1, projection bounds
(4.10) that contradict each other, a singular or wrong-signed beta_hat(0), a
beta_hat(0) outside S, an observer no faster than the controller (the thesis asks
for faster observer poles, section 4.3), a non-Hurwitz c, a reset to P0 below mu, or
settings that do not fit the plant.
"""

from __future__ import annotations

import pytest

from tests.test_cli import assert_refused, assert_run_refused, cli

CASES = [
    # (scenario, --set, words the one line must contain)
    ("fig4.2", "plant.beta=[[0.8,0.9,0.3],[0.03,2,0.5],[0.08,0.2,1]]", ["plant.beta", "row 1"]),
    ("fig4.5", "plant.beta=[[0.8,0.5],[0.5,0.4]]", ["plant.beta", "row 2", "Assumption 4.2.1"]),
    ("fig4.5", "plant.beta=[[0.8,0.5],[0.5,1.5],[1,1]]", ["plant.beta"]),
    ("fig4.2", 'plant.alpha=["t","x","1"]', ["plant.alpha[2]", "'x'"]),
    ("fig4.5", "plant.order=3", ["plant.model", "acceleration", "order 3"]),
    (
        "fig4.5",
        "plant.beta=[[[1,0],[0,1]],[[0.8,0.5],[0.5,1.5]],[[0.8,0.5],[-0.5,-1.5]]]",
        ["plant.beta", "agent 3", "beta_22 = -1.5", "law.beta_hat0[2, 2]", "sign"],
    ),
    ("fig4.2", "law.M2=[0.4,0.55,0.28]", ["law.M2", "contradict", "row 1"]),
    ("fig4.5", "law.M2=[0.8,0.6]", ["law.M2", "contradict"]),
    ("fig4.2", "law.M1=[0.7,1.2]", ["law.M1", "3 rows"]),
    ("fig4.2", "law.beta_hat0=[[0,0,0],[0,0,0],[0,0,0]]", ["law.beta_hat0", "[1, 1] = 0"]),
    ("fig4.5", "law.beta_hat0=[[0.75,0.45],[0.02,-1.2]]", ["law.beta_hat0", "[2, 2]", "sign"]),
    (
        "fig4.2",
        "law.beta_hat0=[[0.9,0.9,0.25],[0.9,2.2,0.5],[0.1,0.17,1.1]]",
        ["law.beta_hat0", "[1, 2] = 0.9", "S"],
    ),
    ("fig4.5", "law.beta_hat0=[[0.75,0.45],[0.02]]", ["law.beta_hat0", "square"]),
    ("fig4.2", "law.observer_speedup=1", ["law.observer_speedup", "> 1"]),
    ("fig4.2", "law.observer_speedup=0.2", ["law.observer_speedup"]),
    ("fig4.2", "law.c=[25,-15]", ["law.c[1]", "> 0"]),
    ("fig4.2", "law.c=[25]", ["law.c", "r = 2"]),
    ("fig4.2", "law.c=[10,1,1]", ["law.c", "s^3 + 1 s^2 + 1 s + 10 is not Hurwitz"]),
    ("fig4.2", "law.mu=0", ["law.mu", "> 0"]),
    ("fig4.5", "law.P0=-1", ["law.P0"]),
    ("fig4.5", "law.resetting=sometimes", ["law.resetting", "'none'"]),
    ("fig4.2", "law.filter_bandwidth=nan", ["law.filter_bandwidth"]),
    ("fig4.5", "simulation.method=adaptive", ["simulation.method", "law.resetting = 'none'"]),
    ("ch3-hierarchical", "simulation.method=adaptive", ["simulation.method", "'rk4'"]),
]


@pytest.mark.parametrize("case", CASES, ids=[f"{c[0]}:{c[1].split('=')[0]}" for c in CASES])
def test_bad_chapter4_setting(case, tmp_path, monkeypatch, capsys):
    scenario, setting, words = case
    out = tmp_path / "out"
    code, _, stderr = cli(monkeypatch, capsys, "run", scenario, "--set", setting, "--out", out)
    assert_refused(code, stderr, words, out, source=scenario)


def test_a_reset_to_p0_below_mu_is_refused_on_p0(tmp_path, monkeypatch, capsys):
    """resetting = 'P0' needs P0 >= mu (a reset must not lower P below mu): the Params refuse
    it with the check of LeastSquaresSettings, naming law.P0."""
    settings = ["law.resetting=P0", "law.mu=20"]
    words = ["law.P0", "lambda_min(P0) = 10 < mu = 20", "resetting='P0'"]
    assert_run_refused(monkeypatch, capsys, tmp_path, "fig4.2", settings, words)
