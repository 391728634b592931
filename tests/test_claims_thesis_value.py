"""Every Claim states the thesis's value: statically at each construction, and on a run.

The web report shows each claim as where, claim, the thesis's value, measured, holds.
A new ``Claim(...)`` without a ``thesis_value`` keyword fails here.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

import formationkit.analysis as analysis
from formationkit.analysis import check_claims

ANALYSIS = Path(analysis.__file__).parent
MODULES = [
    "claims_base.py",
    "claims_ch3.py",
    "claims_ch4.py",
    "claims_ch5.py",
    "claims_ch6.py",
    "claims_vehicles.py",
    "experiments_ch5.py",
    "experiments_ch6.py",
    "experiments_deploy.py",
    "experiments_quad.py",
    "experiments_quad_adaptive.py",
]
FIELDS = {"scenario", "where", "claim", "thesis_value", "measured", "holds"}
MAX_LEN = 60


def _constants(tree: ast.Module) -> dict[str, ast.expr]:
    """The module-level ``NAME = <expr>`` assignments."""
    out = {}
    for node in tree.body:
        if isinstance(node, ast.Assign) and len(node.targets) == 1:
            target = node.targets[0]
            if isinstance(target, ast.Name):
                out[target.id] = node.value
    return out


def _literal_texts(node: ast.expr, constants: dict[str, ast.expr]) -> list[str]:
    """The literal text(s) a thesis_value expression can take, or AssertionError.

    Accepted: a string constant, or a module-level name bound to one; an f-string with some
    literal text; ``a if c else b`` of accepted forms; ``TABLE[key]`` for a module-level dict
    literal of string constants.
    """
    if isinstance(node, ast.Constant) and isinstance(node.value, str):
        return [node.value]
    if isinstance(node, ast.Name) and isinstance(constants.get(node.id), ast.Constant):
        return _literal_texts(constants[node.id], constants)
    if isinstance(node, ast.JoinedStr):
        text = "".join(
            v.value for v in node.values if isinstance(v, ast.Constant) and isinstance(v.value, str)
        )
        assert text.strip(), f"f-string without literal text: {ast.unparse(node)}"
        return [text]
    if isinstance(node, ast.IfExp):
        return _literal_texts(node.body, constants) + _literal_texts(node.orelse, constants)
    if isinstance(node, ast.Subscript) and isinstance(node.value, ast.Name):
        table = constants.get(node.value.id)
        assert isinstance(table, ast.Dict), f"{node.value.id} is not a module-level dict literal"
        texts = []
        for value in table.values:
            assert isinstance(value, ast.Constant) and isinstance(value.value, str), value
            texts.append(value.value)
        return texts
    raise AssertionError(f"thesis_value is not a string constant: {ast.unparse(node)}")


def _claim_calls():
    for name in MODULES:
        tree = ast.parse((ANALYSIS / name).read_text(), filename=name)
        constants = _constants(tree)
        for node in ast.walk(tree):
            if isinstance(node, ast.Call) and getattr(node.func, "id", None) == "Claim":
                yield name, node, constants


CALLS = list(_claim_calls())


def test_the_claim_modules_construct_claims():
    assert {name for name, _, _ in CALLS} == set(MODULES)
    assert len(CALLS) >= 60


@pytest.mark.parametrize(
    ("module", "call", "constants"), CALLS, ids=[f"{m}:{c.lineno}" for m, c, _ in CALLS]
)
def test_every_claim_construction_passes_a_thesis_value(module, call, constants):
    assert not call.args, f"{module}:{call.lineno}: pass Claim's fields by keyword"
    keywords = {k.arg: k.value for k in call.keywords}
    assert set(keywords) == FIELDS, f"{module}:{call.lineno}: {sorted(keywords)}"
    for text in _literal_texts(keywords["thesis_value"], constants):
        assert text.strip(), f"{module}:{call.lineno}: empty thesis_value"
        assert "|" not in text, f"{module}:{call.lineno}: {text!r} would break the table"
        assert len(text) <= MAX_LEN, f"{module}:{call.lineno}: {text!r} is too long"


def test_the_lemma_3_6_2_table_covers_every_claim_of_the_check():
    from formationkit.analysis.claims_ch3 import _LEMMA_3_6_2_VALUES
    from formationkit.analysis.speed import check_lemma_3_6_2

    tree = ast.parse(Path(check_lemma_3_6_2.__code__.co_filename).read_text())
    labels = {
        node.args[0].value
        for node in ast.walk(tree)
        if isinstance(node, ast.Call)
        and getattr(node.func, "id", None) == "ClaimCheck"
        and isinstance(node.args[0], ast.Constant)
    }
    assert labels == set(_LEMMA_3_6_2_VALUES)


def test_a_positional_claim_still_works_with_an_empty_thesis_value():
    from formationkit.analysis import Claim

    c = Claim("s", "w", "c", "m", True)
    assert (c.claim, c.thesis_value, c.measured, c.holds) == ("c", "", "m", True)


def test_checked_claims_of_a_short_run_carry_the_thesis_value():
    from formationkit.runner import run_scenario

    result = run_scenario("fig3.6", None, ["simulation.duration=20"])
    claims = check_claims("fig3.6", result.dataset, 10.0)
    assert len(claims) == 3
    for c in claims:
        assert c.thesis_value.strip(), c
        assert len(c.thesis_value) <= MAX_LEN and "|" not in c.thesis_value, c
