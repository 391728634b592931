"""MkDocs hook: the tables of registered laws, plants and solvers, made from their declarations.

A page line ``<!-- registered: laws -->`` (or ``plants``, ``solvers``) is replaced by
:func:`formationkit.parameters.registered_markdown`: each law's summary, input, measurements,
references, records and figures, and the table of its parameter model's fields. A new law's
documentation so lives in its own module.
"""

from __future__ import annotations

import re

from formationkit.parameters import registered_markdown

MARKER = re.compile(r"^<!-- registered: (\w+) -->$", re.MULTILINE)


def on_page_markdown(markdown: str, page, config, files) -> str:
    """Replace every marker line by the Markdown of the parts it names."""
    return MARKER.sub(lambda m: registered_markdown(m.group(1)), markdown)
