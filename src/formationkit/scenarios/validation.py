"""Validating a file's tables: strict types, and one line that names the mistake.

A value is taken as the file wrote it: a number field takes numbers (``true`` is not 1, the
string ``"1.0"`` is not 1.0), an integer field integers. The tables are validated as the JSON
a TOML file is (pydantic's strict JSON mode, where an array may fill a tuple), so a file's
arrays and a Python caller's lists behave the same.

When a table is wrong in several places the message leads with an unknown field, names the
field it was probably meant to be (``law.gain: unknown field (did you mean 'gains'?)``) and
says which required fields are then missing: a misspelling is reported as a misspelling, not
only as a missing field.
"""

from __future__ import annotations

import difflib
import json
from typing import Any, get_args

from pydantic import BaseModel, ValidationError

from formationkit.errors import FormationError

__all__ = ["error_message", "field_path", "strict_validate", "validation_error"]

_TAGS = {"str", "float", "int", "constrained-str", "tuple", "list", "function-after"}
"""Path parts pydantic adds for a union's alternatives and validators, not fields."""


def field_path(loc: tuple) -> str:
    """``("law", "gains", 2)`` -> ``"law.gains[2]"``."""
    out = ""
    for part in loc:
        if isinstance(part, int):
            out += f"[{part}]"
        else:
            out += ("." if out else "") + str(part)
    return out


_BOUNDS = {
    "greater_than": (">", "gt"),
    "less_than": ("<", "lt"),
    "greater_than_equal": (">=", "ge"),
    "less_than_equal": ("<=", "le"),
}
"""pydantic's bound errors: the sign and the key of the bound in the error's context."""


def error_message(err: dict) -> str:
    """One pydantic error as the scenario format words it, naming the value."""
    kind = err.get("type", "")
    got = err.get("input")
    if kind == "extra_forbidden":
        return "unknown field"
    if kind == "missing":
        return "required field is missing"
    if kind in _BOUNDS:
        sign, key = _BOUNDS[kind]
        return f"must be {sign} {err['ctx'][key]:g}, got {got}"
    if kind == "finite_number":
        return f"must be a finite number, got {got}"
    if kind == "literal_error":
        return f"must be one of {err['ctx']['expected']}, got {got!r}"
    if kind in ("float_type", "float_parsing"):
        return f"must be a number, got {got!r}"
    if kind in ("int_type", "int_parsing", "int_from_float"):
        return f"must be an integer, got {got!r}"
    if kind == "bool_type":
        return f"must be true or false, got {got!r}"
    if kind == "string_type":
        return f"must be a string, got {got!r}"
    if kind == "value_error":
        return str(err["ctx"]["error"])  # a validator's own message, naming the value
    return f"{err.get('msg', 'invalid').rstrip('.')}, got {got!r}"


def _plain(loc: tuple) -> tuple:
    """``loc`` without the parts pydantic adds for unions and validators."""

    def tag(part) -> bool:
        return isinstance(part, str) and (
            "[" in part or part in _TAGS or part.startswith("constrained-")
        )

    return tuple(p for p in loc if not tag(p))


def _sub_model(annotation):
    for candidate in (annotation, *get_args(annotation)):
        if isinstance(candidate, type) and issubclass(candidate, BaseModel):
            return candidate
        inner = _sub_model(candidate) if get_args(candidate) else None
        if inner is not None:
            return inner
    return None


def _fields_at(model: type[BaseModel], loc: tuple) -> list[str]:
    """The field names of the (sub)model holding the last part of ``loc``."""
    current: Any = model
    for part in loc[:-1]:
        if isinstance(part, int):
            continue
        fields = getattr(current, "model_fields", None)
        if fields is None or part not in fields:
            return []
        current = _sub_model(fields[part].annotation)
    return list(getattr(current, "model_fields", {}))


def validation_error(
    exc: ValidationError, model: type[BaseModel], prefix: tuple = ()
) -> FormationError:
    """The FormationError of a failed validation of ``model``: field and one-line message.

    An unknown field comes first, with the closest field name of its table and the
    required fields then missing; otherwise the first error. ``prefix`` is the table's
    place in the file (``("law",)`` for a law's Params).
    """
    errors = [dict(e, loc=_plain(e["loc"])) for e in exc.errors()]
    unknown = [e for e in errors if e["type"] == "extra_forbidden"]
    if not unknown:
        # a union (a number or a list) fails once per alternative at one place: say what is
        # wrong with the value for the alternative of its own type, not that it is another type
        here = errors[0]["loc"]
        same = [e for e in errors if e["loc"][: len(here)] == here]
        first = min(
            same,
            key=lambda e: (e["type"].endswith("_type"), -len(e["loc"]), e["type"] == "list_type"),
        )
        return FormationError(error_message(first), field=field_path((*prefix, *first["loc"])))
    loc = unknown[0]["loc"]
    message = "unknown field"
    close = difflib.get_close_matches(str(loc[-1]), _fields_at(model, loc), n=1, cutoff=0.6)
    if close:
        message += f" (did you mean {close[0]!r}?)"
    missing = [
        field_path((*prefix, *e["loc"]))
        for e in errors
        if e["type"] == "missing" and e["loc"][:-1] == loc[:-1]
    ]
    if missing:
        message += f"; then missing: {', '.join(missing)}"
    return FormationError(message, field=field_path((*prefix, *loc)))


def _json_ready(value, path: tuple = ()):
    """Refuse what JSON cannot hold (TOML dates and times), naming where it is."""
    if isinstance(value, dict):
        for key, item in value.items():
            _json_ready(item, (*path, key))
    elif isinstance(value, list | tuple):
        for k, item in enumerate(value):
            _json_ready(item, (*path, k))
    elif not (value is None or isinstance(value, str | bool | int | float)):
        raise FormationError(
            f"must be a number, a string, a boolean, an array or a table, got {value!r}",
            field=field_path(path) or None,
        )


def strict_validate(model: type[BaseModel], data: dict, prefix: tuple = ()):
    """``model`` validated from ``data`` with strict types; FormationError naming the field."""
    _json_ready(data, prefix)
    try:
        text = json.dumps(data, allow_nan=True)
    except (ValueError, RecursionError):
        raise FormationError("is nested too deeply", field=field_path(prefix) or None) from None
    try:
        return model.model_validate_json(text, strict=True)
    except ValidationError as exc:
        raise validation_error(exc, model, prefix) from None
    except RecursionError:
        raise FormationError("is nested too deeply", field=field_path(prefix) or None) from None
