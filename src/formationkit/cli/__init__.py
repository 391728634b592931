"""The formationkit CLI: list, run, graph, compare, sweep, reproduce, report, show, animate, ...

A user's mistake (a malformed scenario, an unknown ``--set`` key, a graph a law
cannot use, an output place that cannot be written) prints one line on stderr and exits
with status 2; a run that blows up exits with status 1. Neither prints a traceback or
leaves a file. The commands live in :mod:`formationkit.cli.inspect` (list, graph, show),
:mod:`formationkit.cli.runs` (run, sweep, reproduce, report, animate),
:mod:`formationkit.cli.compare`, :mod:`formationkit.cli.export` (export) and
:mod:`formationkit.cli.deploy` (deploy); each imports what it computes with only when it runs,
so ``--help`` answers at once.
"""

from __future__ import annotations

import sys

import typer

from formationkit.cli import (  # noqa: F401  (each registers its commands)
    compare,
    deploy,
    export,
    inspect,
    runs,
)
from formationkit.cli.app import app
from formationkit.compilation_cache import enable_compilation_cache
from formationkit.errors import FormationError, SimulationError

__all__ = ["app", "main"]


def main() -> None:
    """Entry point: user mistakes become one line on stderr, never a traceback.

    The persistent compilation cache is turned on first
    (:func:`formationkit.compilation_cache.enable_compilation_cache`).
    """
    enable_compilation_cache()
    try:
        app(standalone_mode=False)
    except SimulationError as err:
        print(f"formationkit: {err}", file=sys.stderr)
        sys.exit(1)
    except FormationError as err:
        print(f"formationkit: {err}", file=sys.stderr)
        sys.exit(2)
    except RecursionError:  # a last guard: the file readers refuse deep nesting themselves
        print("formationkit: the input is nested too deeply to read", file=sys.stderr)
        sys.exit(2)
    except typer.Exit as err:
        sys.exit(err.exit_code)
    except typer.Abort:
        sys.exit(1)
    except Exception as err:
        # Usage errors (unknown option, missing argument) are click's ClickException,
        # which newer typer releases vendor: recognised by its interface, not its module.
        if callable(getattr(err, "show", None)) and isinstance(
            getattr(err, "exit_code", None), int
        ):
            err.show()
            sys.exit(err.exit_code)
        raise
