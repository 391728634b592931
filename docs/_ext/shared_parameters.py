"""Griffe extension for the docs site: one type per name in a shared parameter entry.

The docstrings often describe several parameters in one numpydoc entry without a type
(``dim, method:`` then one description). Griffe's numpy parser then gives every name in the
entry the annotation and default of the first, so ``method`` would be shown with ``dim``'s
type. This extension re-parses the few docstrings that have such entries and gives each name
its own annotation and default from the signature. The source files are not changed.

List it after the extensions that change docstrings or signatures (``sphinx_roles``,
``equinox_init``): it parses the docstrings as they stand when it runs.
"""

from __future__ import annotations

import re
from typing import Any

import griffe

# An entry of two or more names and no type: ``    a, b, c:`` (the colon optional).
SHARED = re.compile(r"^[ \t]*(\w+(?:[ \t]*,[ \t]*\w+)+)[ \t]*:?[ \t]*$", re.MULTILINE)
KINDS = {griffe.DocstringSectionKind.parameters, griffe.DocstringSectionKind.other_parameters}


def shared_names(text: str) -> set[str]:
    return {name.strip() for match in SHARED.finditer(text) for name in match[1].split(",")}


def fix(obj: griffe.Object) -> None:
    docstring = obj.docstring
    if docstring is None or not isinstance(obj, griffe.Function | griffe.Class):
        return
    names = shared_names(docstring.value)
    if not names:
        return
    try:
        signature = obj.parameters
    except (AttributeError, KeyError):
        return
    sections = docstring.parse()
    for section in sections:
        if section.kind not in KINDS:
            continue
        for parameter in section.value:
            if parameter.name in names and parameter.name in signature:
                parameter.annotation = signature[parameter.name].annotation
                parameter.value = signature[parameter.name].default
    docstring.parsed = sections  # the cached parse the templates read


def walk(obj: griffe.Object, seen: set[str]) -> None:
    if obj.path in seen:
        return
    seen.add(obj.path)
    fix(obj)
    for member in obj.members.values():
        if not member.is_alias:
            walk(member, seen)


class SharedParameters(griffe.Extension):
    """Fix the shared entries once the whole package is loaded."""

    def on_package(self, *, pkg: griffe.Module, **kwargs: Any) -> None:
        walk(pkg, set())
