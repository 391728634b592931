"""Scenarios: the TOML schema, the builder, and the built-in thesis scenarios."""

from __future__ import annotations

import re
from importlib import resources
from pathlib import Path

from formationkit.errors import ScenarioError
from formationkit.scenarios.schema import (
    Scenario,
    apply_overrides,
    load_scenario,
    parse_toml,
    validate,
)


def builtin_names() -> list[str]:
    """Names of the built-in thesis scenarios (``scenarios/thesis/*.toml``), numbers in order.

    Digits sort as numbers, so ``fig5.4`` comes before ``fig5.10`` (the thesis's order).
    """
    folder = resources.files("formationkit.scenarios") / "thesis"
    names = (p.name[: -len(".toml")] for p in folder.iterdir() if p.name.endswith(".toml"))
    return sorted(names, key=natural_key)


def natural_key(name: str) -> list:
    """Sort key in which runs of digits compare as numbers (``fig5.4`` before ``fig5.10``)."""
    return [int(part) if part.isdigit() else part for part in re.split(r"(\d+)", name)]


def resolve(name_or_file: str) -> tuple[str, str]:
    """``(source, text)`` of a built-in scenario name or a TOML file path."""
    if name_or_file in builtin_names():
        text = (
            resources.files("formationkit.scenarios") / "thesis" / f"{name_or_file}.toml"
        ).read_text()
        return name_or_file, text
    from formationkit.scenarios.schema import read_text

    path = Path(name_or_file)
    if not path.exists() and path.suffix != ".toml":
        raise ScenarioError(
            f"not a built-in scenario ({', '.join(builtin_names())}) nor a file",
            source=name_or_file,
        )
    return str(path), read_text(path)


def compose(law, problem, params, plant=None, **sensing):
    """:func:`formationkit.scenarios.build.compose`: a law's loop on a problem, from Python."""
    from formationkit.scenarios.build import compose as compose_loop

    return compose_loop(law, problem, params, plant, **sensing)


__all__ = [
    "Scenario",
    "apply_overrides",
    "builtin_names",
    "compose",
    "load_scenario",
    "parse_toml",
    "resolve",
    "validate",
]
