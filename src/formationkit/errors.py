"""Exceptions raised by formationkit.

Every input error is a :class:`FormationError`, a ``ValueError``, so callers
that only know ``ValueError`` still catch it. Messages are one line and name the
offending field or agent and its value.
"""

from __future__ import annotations


class FormationError(ValueError):
    """Base class of every formationkit input or run error.

    Parameters
    ----------
    message:
        What is wrong, naming the value.
    field:
        Dotted path of the offending field as a scenario file spells it
        (``"law.gains[2]"``), if known; the message then reads ``"field: message"``.
        Callers read it from :attr:`field`, never from the message.
    """

    def __init__(self, message: str = "", *, field: str | None = None):
        self.field = field
        self.detail = message
        super().__init__(f"{field}: {message}" if field else message)


class GraphError(FormationError):
    """A formation graph does not have the structure a function needs."""


class ScenarioError(FormationError):
    """A scenario file or a ``--set`` override is malformed.

    Parameters
    ----------
    message:
        What is wrong, naming the field and the value.
    source:
        The file (or other origin) the scenario came from, if known.
    field:
        Dotted path of the offending field, if known.
    """

    def __init__(self, message: str, *, source: str | None = None, field: str | None = None):
        self.source = source
        self.field = field
        self.detail = message
        prefix = ""
        if source:
            prefix += f"{source}: "
        if field:
            prefix += f"{field}: "
        ValueError.__init__(self, prefix + message)


class SimulationError(FormationError):
    """A simulation produced a non-finite state; names the time and variable."""

    def __init__(self, message: str, *, time: float | None = None, variable: str | None = None):
        self.time = time
        self.variable = variable
        super().__init__(message)
