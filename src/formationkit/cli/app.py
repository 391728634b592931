"""The ``formationkit`` Typer app, the --plugin option's help and the plugin loader."""

from __future__ import annotations

from pathlib import Path

import typer

app = typer.Typer(
    add_completion=False, no_args_is_help=True, help="Formation control after Guler 2015."
)

PLUGIN_HELP = (
    "A Python file that registers laws, plants, measurement kinds or solvers (repeatable); "
    "it is imported, so its code runs. Scenario files only name registered parts."
)


def load_plugins(paths: list[Path]) -> None:
    """Import each ``--plugin`` file (:func:`formationkit.registry.load_plugin`)."""
    if paths:
        from formationkit.registry import load_plugins

        load_plugins(paths)
