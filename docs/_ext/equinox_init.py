"""Griffe extension for the docs site: the ``__init__`` of equinox Modules, from their fields.

An ``eqx.Module`` is a dataclass made when the class is created, so griffe's static analysis
finds no ``__init__``: the API pages would show such classes without a signature, and a
class's documented parameters could not be checked against one. This extension gives every
equinox Module (direct or through a base class of the package) without its own ``__init__``
the one equinox generates: its annotated fields in definition order, base classes first,
defaults from ``= value`` or ``eqx.field(default=...)``, fields with ``init=False`` left out.
The source files are not changed.
"""

from __future__ import annotations

from typing import Any

import griffe

MODULE = {"equinox.Module", "equinox._module.Module"}
FIELD = {"equinox.field", "equinox._module.field"}
POSITIONAL = griffe.ParameterKind.positional_or_keyword


def is_equinox_module(cls: griffe.Class) -> bool:
    """Whether ``cls`` derives from ``eqx.Module``, directly or through the package's classes."""
    try:
        mro = [cls, *cls.mro()]
    except ValueError:  # an inconsistent hierarchy: leave the class alone
        return False
    return any(
        isinstance(base, griffe.Expr) and base.canonical_path in MODULE
        for klass in mro
        for base in klass.bases
    )


def field_arguments(attribute: griffe.Attribute) -> dict[str, Any] | None:
    """The keyword arguments of ``eqx.field(...)`` as the attribute's value, else None."""
    value = attribute.value
    if isinstance(value, griffe.ExprCall) and value.function.canonical_path in FIELD:
        return {
            arg.name: arg.value for arg in value.arguments if isinstance(arg, griffe.ExprKeyword)
        }
    return None


def own_parameters(cls: griffe.Class) -> list[griffe.Parameter]:
    """The ``__init__`` parameters the fields declared in ``cls`` itself contribute."""
    out = []
    for member in cls.members.values():
        if member.is_alias or not member.is_attribute or member.annotation is None:
            continue
        labels = member.labels
        if "property" in labels or (
            "class-attribute" in labels and "instance-attribute" not in labels
        ):
            continue  # a property or a ClassVar: not a field
        args = field_arguments(member)
        if args is not None and str(args.get("init")) == "False":
            continue
        if args is None:
            default = member.value
        elif "default_factory" in args:
            default = griffe.ExprCall(function=args["default_factory"], arguments=[])
        else:
            default = args.get("default")
        out.append(
            griffe.Parameter(
                member.name,
                annotation=member.annotation,
                kind=POSITIONAL,
                default=default,
                docstring=member.docstring,
            )
        )
    return out


def set_init(cls: griffe.Class, generated: set[str]) -> None:
    chain = [*reversed(cls.mro()), cls]
    if any(
        f"{klass.path}.__init__" not in generated and "__init__" in klass.members for klass in chain
    ):
        return  # a hand-written __init__ (here or inherited) wins, as in equinox
    fields: dict[str, griffe.Parameter] = {}
    for klass in chain:
        for parameter in own_parameters(klass):
            fields[parameter.name] = parameter  # an override keeps the base's place
    self = griffe.Parameter("self", kind=POSITIONAL)
    init = griffe.Function(
        "__init__",
        lineno=0,
        endlineno=0,
        parent=cls,
        parameters=griffe.Parameters(self, *fields.values()),
        returns="None",
    )
    cls.set_member("__init__", init)
    generated.add(init.path)


def walk(obj: griffe.Object, seen: set[str], generated: set[str]) -> None:
    if obj.path in seen:
        return
    seen.add(obj.path)
    if isinstance(obj, griffe.Class) and is_equinox_module(obj):
        set_init(obj, generated)
    for member in obj.members.values():
        if not member.is_alias and (member.is_module or member.is_class):
            walk(member, seen, generated)


class EquinoxInit(griffe.Extension):
    """Add the generated ``__init__`` once the whole package is loaded (bases across modules)."""

    def on_package(self, *, pkg: griffe.Module, **kwargs: Any) -> None:
        walk(pkg, set(), set())
