"""What a part's parameter model says to a reader: one row per field, and the tables of the docs.

Every law, plant and adapter declares its scenario table as a pydantic model (``Params``);
its fields carry their type, default, constraints and ``description``. The parameter
tables of docs/scenario-format.md and of ``formationkit list --law NAME`` are made from
those models alone, so a new part's documentation lives in its own module.
"""

from __future__ import annotations

import json
import types
import typing
from dataclasses import dataclass

import annotated_types as at
from pydantic import BaseModel
from pydantic.fields import FieldInfo
from pydantic_core import PydanticUndefined

__all__ = ["ParameterRow", "markdown_table", "parameter_rows", "type_text"]

_BOUNDS = ((at.Gt, ">", "gt"), (at.Ge, ">=", "ge"), (at.Lt, "<", "lt"), (at.Le, "<=", "le"))
_NAMES = {bool: "bool", int: "int", float: "float", str: "str"}


@dataclass(frozen=True)
class ParameterRow:
    """One field of a parameter model as a reader sees it."""

    name: str
    type: str
    default: str
    meaning: str


def _bounds(metadata) -> list[str]:
    """``["> 0"]``, ``[">= 2", "<= 6"]``, ``["at least 2 entries"]`` ... of constraint metadata."""
    out = []
    for item in metadata:
        for kind, sign, attr in _BOUNDS:
            if isinstance(item, kind):
                out.append(f"{sign} {_number(getattr(item, attr))}")
        if isinstance(item, at.MinLen) and item.min_length == 1:
            out.append("at least one entry")
        elif isinstance(item, at.MinLen) and item.min_length > 1:
            out.append(f"at least {item.min_length} entries")
        if isinstance(item, at.MaxLen):
            out.append(f"at most {item.max_length} entries")
        if isinstance(item, FieldInfo):
            out += _bounds(item.metadata)
    return out


def _constraints(metadata) -> str:
    """`` > 0``, `` >= 2, <= 6``, `` (at least 2 entries)`` ... of constraint metadata."""
    bounds = _bounds(metadata)
    signs = [b for b in bounds if not b.startswith("at ")]
    sizes = [b for b in bounds if b.startswith("at ")]
    text = (" " + ", ".join(signs)) if signs else ""
    return text + (f" ({', '.join(sizes)})" if sizes else "")


def _number(value) -> str:
    return f"{value:g}" if isinstance(value, float) else str(value)


def type_text(annotation, metadata=()) -> str:
    """A type annotation in words: ``list[Annotated[float, Field(gt=0)]]`` is
    ``list of (float > 0)``."""
    origin, args = typing.get_origin(annotation), typing.get_args(annotation)
    if origin is typing.Annotated:
        return type_text(args[0], (*args[1:], *metadata))
    bounds = _constraints(metadata)
    if origin is typing.Literal:
        return " or ".join(json.dumps(a) for a in args)
    if origin in (typing.Union, types.UnionType):
        kept = [a for a in args if a is not type(None)]
        text = " or ".join(type_text(a) for a in kept)
        return f"{text}{bounds}, or none" if len(kept) < len(args) else f"{text}{bounds}"
    if origin in (list, tuple) and args:
        if origin is tuple and not (len(args) == 2 and args[1] is Ellipsis):
            return "(" + ", ".join(type_text(a) for a in args) + ")" + bounds
        inner = type_text(args[0])
        inner = f"({inner})" if " " in inner and not inner.startswith("(") else inner
        return f"list of {inner}{bounds}"
    if isinstance(annotation, type) and issubclass(annotation, BaseModel):
        return f"table ({annotation.__name__})"
    name = _NAMES.get(annotation, getattr(annotation, "__name__", str(annotation)))
    return f"{name}{bounds}"


def _default_text(info: FieldInfo) -> str:
    if info.is_required():
        return "required"
    value = info.default_factory() if info.default_factory is not None else info.default
    if value is PydanticUndefined:
        return "required"
    if value is None:
        return "none"
    if isinstance(value, BaseModel):
        value = value.model_dump()
    try:
        return json.dumps(value)
    except TypeError:
        return str(value)


def parameter_rows(model: type[BaseModel]) -> list[ParameterRow]:
    """The rows of a parameter model: name, type in words, default and description."""
    rows = []
    for name, info in model.model_fields.items():
        rows.append(
            ParameterRow(
                name=info.alias or name,
                type=type_text(info.annotation, info.metadata),
                default=_default_text(info),
                meaning=" ".join((info.description or "").split()),
            )
        )
    return rows


def markdown_table(rows: list[ParameterRow]) -> str:
    """A Markdown table ``| field | type | default | meaning |`` of ``rows``."""
    lines = ["| field | type | default | meaning |", "|---|---|---|---|"]
    for row in rows:
        cells = (f"`{row.name}`", row.type, f"`{row.default}`", row.meaning)
        lines.append("| " + " | ".join(c.replace("|", "\\|") for c in cells) + " |")
    return "\n".join(lines)


def _summary(cls) -> str:
    """The first paragraph of a class's docstring, on one line."""
    text = (cls.__doc__ or "").strip().split("\n\n")[0]
    return " ".join(text.split())


def _names(names) -> str:
    return ", ".join(f"`{n}`" for n in names) or "none"


def law_section(law, level: int = 3) -> str:
    """A registered law as Markdown: what it declares, and the table of its ``[law]`` fields."""
    head = "#" * level
    references = _names(law.references) if law.references else "none (it follows no leader)"
    lines = [
        f"{head} `{law.name}`",
        "",
        _summary(law),
        "",
        f"- commands: {law.input.describe()}; default plant `{law.default_plant}`",
        f"- on: {law.problem.__name__}; measures: {_names(law.measurements)}",
        f"- follows: {references}",
        f"- records: {_names(law.variables)}; figures: {_names(law.figures)}",
        "",
        markdown_table(parameter_rows(law.Params)),
    ]
    return "\n".join(lines)


def plant_section(plant, level: int = 3) -> str:
    """A registered plant as Markdown: its input, its ``[plant]`` fields and its adapters'."""
    head = "#" * level
    example = plant.build(plant.Params(), 1, 2)
    lines = [f"{head} `{plant.name}`", "", _summary(plant), ""]
    lines.append(f"- takes: {example.input.describe()}")
    rows = parameter_rows(plant.Params)
    lines += ["", markdown_table(rows) if rows else "No `[plant]` fields besides `model`."]
    for adapter in example.adapters():
        lines += [
            "",
            f"Adapter `{adapter.name}` (`[plant.adapter]`): {_summary(adapter)}",
            "",
            markdown_table(parameter_rows(adapter.Params)),
        ]
    return "\n".join(lines)


def registered_markdown(part: str) -> str:
    """Markdown of every registered ``part`` (``"laws"``, ``"plants"``, ``"solvers"``), by name."""
    from formationkit.registry import LAWS, PLANTS, SOLVERS

    if part == "laws":
        return "\n\n".join(law_section(law) for law in LAWS.classes())
    if part == "plants":
        return "\n\n".join(plant_section(plant) for plant in PLANTS.classes())
    if part == "solvers":
        lines = ["| `simulation.method` | batches and gradients | what it is |", "|---|---|---|"]
        for solver in SOLVERS.classes():
            batches = "yes" if solver.batches else "no"
            lines.append(f"| `{solver.name}` | {batches} | {_summary(solver)} |")
        return "\n".join(lines)
    raise ValueError(f"part: must be 'laws', 'plants' or 'solvers', got {part!r}")
