"""Griffe extension for the docs site: Sphinx cross-reference roles in docstrings as links.

The docstrings write cross-references as reST roles (``:func:`simulate```, ``:class:`~a.B```),
which Markdown would show verbatim. When griffe has loaded the package, each role becomes an
optional autoref: a link to the object's API entry when the site documents it, plain code
otherwise (optional autorefs never warn, so ``mkdocs build --strict`` is unaffected). A leading
``~`` shows only the last dotted component, as in Sphinx. The source files are not changed.
"""

from __future__ import annotations

import re
from typing import Any

import griffe

# The name may be wrapped across lines (``a.b.\n    C``); the whitespace is dropped.
ROLE = re.compile(
    r":(?:py:)?(?:mod|class|func|meth|attr|data|exc|obj):"
    r"`(~?)([\w.]+(?:\s*\n\s*[\w.]+)*)(\(\))?`"
)


def target_path(obj: griffe.Object, name: str) -> str:
    """Canonical dotted path of ``name`` as seen from ``obj`` (``name`` itself if unknown).

    Canonical, so a name re-exported by a package (``formationkit.sim.simulate``) links to the
    entry of the module that defines it, the one the API pages render.
    """
    root = obj.package
    head, _, rest = name.partition(".")
    try:
        path = name if head == root.name else obj.resolve(head) + (f".{rest}" if rest else "")
        top, _, inner = path.partition(".")
        if top != root.name or not inner:
            return path
        return root[inner].canonical_path
    except (griffe.NameResolutionError, griffe.AliasResolutionError, KeyError):
        return name


def rewrite(obj: griffe.Object, text: str) -> str:
    """``text`` with every role replaced by an optional autoref."""

    def link(match: re.Match) -> str:
        tilde, name, call = match.groups()
        name = re.sub(r"\s+", "", name)
        shown = (name.rsplit(".", 1)[-1] if tilde else name) + (call or "")
        identifier = target_path(obj, name)
        return f'<autoref identifier="{identifier}" optional><code>{shown}</code></autoref>'

    return ROLE.sub(link, text)


def walk(obj: griffe.Object, seen: set[str]) -> None:
    if obj.path in seen:
        return
    seen.add(obj.path)
    if obj.docstring is not None:
        obj.docstring.value = rewrite(obj, obj.docstring.value)
    for member in obj.members.values():
        if not member.is_alias:
            walk(member, seen)


class SphinxRoles(griffe.Extension):
    """Rewrite the roles once the whole package is loaded, so names across modules resolve."""

    def on_package(self, *, pkg: griffe.Module, **kwargs: Any) -> None:
        walk(pkg, set())
