"""Scenario files: the pydantic schema, TOML loading, ``--set`` overrides and error messages.

A scenario describes one run completely (docs/scenario-format.md). Every error
is a :class:`~formationkit.errors.ScenarioError` whose one-line message names
the file and the field, e.g. ``fig.toml: law.gains[2]: must be > 0, got -1``.
"""

from __future__ import annotations

import difflib
import re
import tomllib
from pathlib import Path
from typing import Annotated, Any, Literal, get_args

from pydantic import (
    AfterValidator,
    BaseModel,
    ConfigDict,
    Field,
    field_validator,
)

from formationkit.errors import FormationError, ScenarioError
from formationkit.scenarios.validation import (  # noqa: F401  (error_message, field_path: the format's wording)
    error_message,
    field_path,
    strict_validate,
)
from formationkit.sim.deployment_settings import DeploymentSettings

Finite = Annotated[float, Field(allow_inf_nan=False)]
Positive = Annotated[float, Field(gt=0, allow_inf_nan=False)]
NonNegative = Annotated[float, Field(ge=0, allow_inf_nan=False)]
Vector = list[Finite]
ExprVector = list[Annotated[str, Field(min_length=1)] | Finite]


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", strict=False, frozen=True)


class Formation(_Strict):
    """The constraint graph and the desired shape."""

    dim: Literal[2, 3] = 2
    edges: list[tuple[int, int]] = Field(min_length=1)
    shape: list[Vector] | None = None
    n_agents: int | None = Field(default=None, ge=1)


class Plant(BaseModel):
    """``model`` picks a registered plant; its other fields (but ``adapter``) are its ``Params``.

    They are checked when the scenario is built, against the plant's own model (a
    ``brunovsky`` chain (4.22) takes ``order``, ``alpha`` and ``beta``).
    """

    model_config = ConfigDict(extra="allow", frozen=True)

    model: str = Field(min_length=1)
    adapter: dict[str, Any] | None = None
    """Parameters of the adapter through which a law of another input drives the plant
    (a velocity law on a unicycle or a double integrator), checked by its ``Params``."""

    def params(self) -> dict:
        return dict(self.model_extra or {})


class Noise(BaseModel):
    """Standard deviation of the Gaussian noise on each measurement kind, keyed by its name.

    Any registered kind (``own_position``, ``station_range``, a plugin's); a kind the law
    does not measure is refused when the scenario is built.
    """

    model_config = ConfigDict(extra="allow", frozen=True)
    __pydantic_extra__: dict[str, NonNegative]


class Dropout(BaseModel):
    """Probability that a sample of a kind is lost, per row and step (ranges to stations)."""

    model_config = ConfigDict(extra="allow", frozen=True)
    __pydantic_extra__: dict[str, Annotated[float, Field(ge=0, lt=1, allow_inf_nan=False)]]


class Sensing(_Strict):
    """Sensing graph (default: both directions of every constraint edge, thesis section 3.2)."""

    edges: list[tuple[int, int]] | None = None
    noise: Noise = Noise()
    dropout: Dropout = Dropout()


class World(_Strict):
    """What the vehicles range to besides each other: stations (thesis ch. 5-6), not agents."""

    dim: Literal[2, 3] = 2
    stations: list[Vector] = Field(min_length=1)
    station_velocity: Vector | None = None


class Law(BaseModel):
    """``name`` picks the law; its other fields are that law's ``Params`` (checked in ``build``)."""

    model_config = ConfigDict(extra="allow", frozen=True)

    name: str = Field(min_length=1)

    def params(self) -> dict:
        return dict(self.model_extra or {})


class Reference(_Strict):
    """The leader's motion: reference p_1*(t), and the final point / waypoints of go-to laws."""

    leader: ExprVector = Field(min_length=1)
    final_point: Vector | None = None
    waypoints: list[Vector] = []


class Initial(_Strict):
    """Explicit positions, or p_i(0) = p_1*(0) + shape_i - shape_1 (Assumption 3.2.1)."""

    positions: list[Vector] | None = None
    velocities: list[Vector] | None = None
    headings: list[Finite] | None = None
    """Unicycles' initial headings theta_h(0) in radians, one per vehicle (default 0)."""


class Simulation(_Strict):
    duration: Positive
    dt: Positive
    save_dt: Positive | None = None
    method: Annotated[str, Field(min_length=1)] = "rk4"
    """The name of a registered solver (formationkit's: ``euler``, ``rk4``, ``adaptive``)."""
    rtol: Positive = 1e-8
    atol: Positive = 1e-10
    fine_dt: Positive | None = None
    """The exponential method's earliest steps: RK4 sub-steps of ``fine_dt`` until
    ``fine_until``."""
    fine_until: NonNegative = 0.0
    medium_dt: Positive | None = None
    """The exponential method's next steps: ETDRK4 sub-steps of ``medium_dt`` until
    ``medium_until``."""
    medium_until: NonNegative = 0.0


class Outputs(_Strict):
    """Figures to draw (names of registered figures; default: the law's own) and the
    transient the claims skip."""

    figures: list[Annotated[str, Field(min_length=1)]] | None = None
    transient: NonNegative = 10.0


_EQUATION_NUMBER = r"\((\d+|[A-Z])\.(\d+)\)"
_EQUATION = re.compile(rf"{_EQUATION_NUMBER}(?:-{_EQUATION_NUMBER})?")


def equation_ends(entry: str) -> tuple[str, ...]:
    """The equation numbers an ``equations`` entry cites: ``("(6.5)", "(6.8)")`` for a range."""
    return tuple(f"({chapter}.{number})" for chapter, number in _equation_parts(entry))


def _equation_parts(entry: str) -> list[tuple[str, str]]:
    m = _EQUATION.fullmatch(entry)
    if m is None:
        raise ValueError(
            "must be a thesis equation number like '(6.5)' or a range like '(6.5)-(6.8)', "
            f"got {entry!r}"
        )
    parts = [(m.group(1), m.group(2))]
    if m.group(3) is not None:
        parts.append((m.group(3), m.group(4)))
    return parts


def _check_equation(entry: str) -> str:
    parts = _equation_parts(entry)
    if len(parts) == 2:
        (c1, n1), (c2, n2) = parts
        if c1 != c2 or int(n2) <= int(n1):
            raise ValueError(
                f"a range must run upwards within one chapter, like '(6.5)-(6.8)', got {entry!r}"
            )
    return entry


def _check_choice(entry: str) -> str:
    if not entry.strip():
        raise ValueError(f"must be a non-empty sentence, got {entry!r}")
    return entry


Equation = Annotated[str, AfterValidator(_check_equation)]
Choice = Annotated[str, AfterValidator(_check_choice)]


class Scenario(_Strict):
    """A whole run: formation, plant, sensing, law, reference, initial state, simulation, output."""

    name: str = Field(min_length=1)
    description: str = ""
    thesis_figures: list[str] = []
    equations: list[Equation] = Field(
        default=[],
        description=(
            "The thesis equations the scenario runs, each a number '(6.5)' or a range "
            "'(6.5)-(6.8)' within one chapter (the built-ins cite only numbers that "
            "docs/equations.md lists)."
        ),
    )
    choices: list[Choice] = Field(
        default=[],
        description=(
            "What formationkit chose where the thesis gives no value (an initial heading, a "
            "gain, a duration, a reading of an ambiguous or misprinted equation), one "
            "non-empty sentence each, in formationkit's own words."
        ),
    )
    seed: int = Field(default=0, ge=0)
    formation: Formation | None = None
    world: World | None = None
    plant: Plant | None = None
    sensing: Sensing = Sensing()
    law: Law
    reference: Reference | None = None
    initial: Initial = Initial()
    simulation: Simulation
    deployment: DeploymentSettings | None = None
    outputs: Outputs = Outputs()

    def to_toml(self) -> str:
        """The scenario as the text of a scenario file: :func:`load_scenario` reads it back
        equal. A scenario made in Python (:meth:`with_changes`, or
        ``Scenario.model_validate(dict)``) is so written without building TOML by hand."""
        import tomli_w

        return tomli_w.dumps(self.model_dump(exclude_none=True))

    def with_changes(self, changes: dict, source: str = "<scenario>") -> Scenario:
        """This scenario with ``changes`` merged in, validated as a file is.

        ``changes`` is shaped like the file: ``{"law": {"gains": 3.0}, "formation": {...}}``
        replaces those fields and keeps the rest of each table; a value that is not a table (a
        list, a number) replaces the old value, and a table whose ``name`` changes (another
        law or plant: its fields are not the old one's) replaces the old table whole.
        The result is checked with the file's strict types, so a mistake is one ScenarioError
        naming the field (``model_copy(update=...)`` would skip the checks).
        """
        return validate(merged(self.model_dump(exclude_none=True), changes), source)

    @field_validator("name")
    @classmethod
    def _name_is_plain(cls, value: str) -> str:
        if any(c in value for c in "/\\\n"):
            raise ValueError(f"must not contain '/', '\\' or a newline, got {value!r}")
        return value


def merged(base: dict, changes: dict) -> dict:
    """``base`` with ``changes`` merged in, table by table (see :meth:`Scenario.with_changes`)."""
    out = dict(base)
    for key, value in changes.items():
        old = out.get(key)
        if (
            isinstance(value, dict)
            and isinstance(old, dict)
            and value.get("name", old.get("name")) == old.get("name")
        ):
            out[key] = merged(old, value)
        else:
            out[key] = value
    return out


def validate(data: dict, source: str = "<scenario>") -> Scenario:
    """Validate a parsed TOML dict with strict types; ScenarioError names the offending field
    (an unknown field first, with the field it was probably meant to be)."""
    try:
        return strict_validate(Scenario, data)
    except FormationError as err:
        raise ScenarioError(err.detail, source=source, field=err.field) from None


def parse_toml(text: str, source: str = "<scenario>") -> dict:
    """TOML text -> dict; a syntax error names the line."""
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError(f"invalid TOML: {exc}", source=source) from None
    except RecursionError:
        raise ScenarioError(
            "invalid TOML: arrays or tables nested too deeply", source=source
        ) from None


def read_text(path: str | Path) -> str:
    path = Path(path)
    if not path.is_file():
        raise ScenarioError("no such scenario file or built-in scenario", source=str(path))
    try:
        return path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise ScenarioError(f"cannot read: {exc}", source=str(path)) from None


def apply_overrides(data: dict, overrides: list[str], source: str = "<scenario>") -> dict:
    """Apply ``--set key=value`` overrides (dotted keys; the value is read as TOML, else a string).

    A key that is not a field of the schema is refused, naming it.
    """
    out = _deep_copy(data)
    for item in overrides:
        key, sep, raw = item.partition("=")
        key = key.strip()
        if not sep or not key:
            raise ScenarioError(f"--set expects key=value, got {item!r}", source=source)
        try:
            value = tomllib.loads(f"v = {raw.strip()}")["v"]
        except tomllib.TOMLDecodeError:
            value = raw.strip()
        except RecursionError:
            raise ScenarioError(
                f"--set {key}: the value is nested too deeply", source=source, field=key
            ) from None
        _set_in_place(out, key, value, source, "--set ")
    return out


def set_field(data: dict, key: str, value: Any, source: str = "<scenario>") -> dict:
    """A copy of the parsed scenario ``data`` with the dotted field ``key`` set to ``value``.

    The Python counterpart of ``--set key=value`` (a sweep sets its values this
    way): the key is checked against the schema, the value is not (``validate``
    does that).
    """
    out = _deep_copy(data)
    _set_in_place(out, key, value, source, "")
    return out


def _set_in_place(data: dict, key: str, value: Any, source: str, label: str) -> None:
    path = key.split(".")
    _check_key(path, key, source, label)
    node = data
    for part in path[:-1]:
        child = node.setdefault(part, {})
        if not isinstance(child, dict):
            raise ScenarioError(f"{label}{key}: {part} is not a table", source=source)
        node = child
    node[path[-1]] = value


def check_key(key: str, source: str = "<scenario>", label: str = "--set ") -> None:
    """Refuse a dotted key that is not a field of the scenario schema, naming it."""
    _check_key(key.split("."), key, source, label)


def _check_key(path: list[str], key: str, source: str, label: str = "--set ") -> None:
    model: Any = Scenario
    for depth, part in enumerate(path):
        if model is not None and model.model_config.get("extra") == "allow":
            return  # the law's own Params check its keys when the scenario is built
        fields = getattr(model, "model_fields", None)
        if fields is None or part not in fields:
            close = difflib.get_close_matches(part, list(fields or ()), n=1, cutoff=0.6)
            hint = f" (did you mean {'.'.join([*path[:depth], close[0]])!r}?)" if close else ""
            raise ScenarioError(
                f"{label}{key}: unknown key{hint}",
                source=source,
                field=".".join(path[: depth + 1]),
            )
        model = _sub_model(fields[part].annotation)


def _sub_model(annotation):
    """The pydantic model of a field typed ``M`` or ``M | None``, else ``None``."""
    for candidate in (annotation, *get_args(annotation)):
        if isinstance(candidate, type) and issubclass(candidate, BaseModel):
            return candidate
    return None


def _deep_copy(data):
    if isinstance(data, dict):
        return {k: _deep_copy(v) for k, v in data.items()}
    if isinstance(data, list):
        return [_deep_copy(v) for v in data]
    return data


def load_scenario(
    text: str, source: str = "<scenario>", overrides: list[str] | None = None
) -> Scenario:
    """Parse, override and validate a scenario's TOML text (structure only; see ``build``)."""
    data = apply_overrides(parse_toml(text, source), overrides or [], source)
    return validate(data, source)
