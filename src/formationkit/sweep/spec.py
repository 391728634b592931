"""Sweep files: a base scenario and what to vary, validated like scenarios (docs/sweep-format.md).

A sweep file is TOML::

    name = "fig3.6-gains"
    base = "fig3.6"                       # a built-in scenario, or a scenario file
    set = ["simulation.duration=20"]      # fixed overrides of the base, as --set
    seeds = 10                            # noise seeds 0..9 (or a list); default: the base's
    mode = "product"                      # every combination, or "sample" with samples = n

    [vary]
    "law.gains" = { uniform = [1.0, 20.0], draws = 8 }
    "sensing.noise.relative_position" = { values = [0.0, 0.01, 0.05] }

Every error is a :class:`~formationkit.errors.ScenarioError` naming the file and the field.
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path
from typing import Annotated, Any, Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator, model_validator

from formationkit.errors import ScenarioError
from formationkit.scenarios.schema import (
    check_key,
    error_message,
    field_path,
    parse_toml,
    read_text,
)

Finite = Annotated[float, Field(allow_inf_nan=False)]
Count = Annotated[int, Field(ge=1)]

SEED_MAX = 2**63 - 1
"""The largest noise seed: seeds are stored as int64 and key JAX's generator."""
SEEDS = (
    "give a count n >= 1 (the seeds 0..n-1) or a list of distinct integers in "
    f"0..{SEED_MAX} (2^63 - 1)"
)

DISTRIBUTIONS = ("values", "range", "uniform", "normal", "perturb")
"""The ways an axis gives its values; each axis uses exactly one."""


class Axis(BaseModel):
    """One varied scenario field and the values it takes.

    Exactly one of: ``values`` (a list of field values), ``range = [a, b]`` with
    ``num`` points (``log = true``: geometric), ``uniform = [low, high]``,
    ``normal = [mean, std]``, ``perturb = std`` (Gaussian added to the base
    value). Random axes draw ``draws`` values in a product sweep and one value
    per run in a sample sweep; ``shape`` is the shape of one draw (default: the
    base value's).
    """

    model_config = ConfigDict(extra="forbid", frozen=True)

    values: list[Any] | None = Field(default=None, min_length=1)
    range: tuple[Finite, Finite] | None = None
    num: Count | None = None
    log: bool = False
    uniform: tuple[Finite, Finite] | None = None
    normal: tuple[Finite, Annotated[float, Field(ge=0, allow_inf_nan=False)]] | None = None
    perturb: Annotated[float, Field(ge=0, allow_inf_nan=False)] | None = None
    shape: list[Annotated[int, Field(ge=1)]] | None = None
    draws: Count | None = None

    @model_validator(mode="after")
    def _one_kind(self) -> Axis:
        given = [name for name in DISTRIBUTIONS if getattr(self, name) is not None]
        if len(given) != 1:
            raise ValueError(
                f"give exactly one of {', '.join(DISTRIBUTIONS)}; got {given or 'none'}"
            )
        kind = given[0]
        if kind == "range":
            if self.num is None:
                raise ValueError("range needs num, the number of points")
            low, high = self.range
            if self.log and not (low > 0 and high > 0):
                raise ValueError(f"a log range needs positive ends, got {list(self.range)}")
        elif self.num is not None or self.log:
            raise ValueError("num and log belong to a range")
        if kind == "uniform" and not self.uniform[0] < self.uniform[1]:
            raise ValueError(f"uniform needs low < high, got {list(self.uniform)}")
        if kind in ("values", "range") and (self.draws is not None or self.shape is not None):
            raise ValueError("draws and shape belong to random axes (uniform, normal, perturb)")
        if kind == "perturb" and self.shape is not None:
            raise ValueError("a perturbation has the base value's shape; shape is not allowed")
        return self

    @property
    def kind(self) -> str:
        return next(name for name in DISTRIBUTIONS if getattr(self, name) is not None)

    @property
    def random(self) -> bool:
        return self.kind in ("uniform", "normal", "perturb")


class Record(BaseModel):
    """Trajectories to store per run, downsampled to one record every ``every`` seconds."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    variables: list[Annotated[str, Field(min_length=1)]] = []
    every: Annotated[float, Field(gt=0, allow_inf_nan=False)] | None = None


class SweepFile(BaseModel):
    """A whole sweep: the base scenario, fixed overrides, varied fields, seeds and chunking."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    name: str = Field(min_length=1)
    description: str = ""
    base: str = Field(min_length=1)
    set: list[str] = []
    vary: dict[str, Axis] = {}
    seeds: int | list[int] | None = None
    mode: Literal["product", "sample"] = "product"
    samples: Count | None = None
    seed: int = Field(default=0, ge=0)
    chunk_size: Count = 256
    tolerance: Annotated[float, Field(gt=0, allow_inf_nan=False)] = 0.05
    transient: Annotated[float, Field(ge=0, allow_inf_nan=False)] | None = None
    record: Record = Record()

    @field_validator("seeds", mode="before")
    @classmethod
    def _seeds(cls, value):
        if value is None:
            return value
        if isinstance(value, list):
            if not value:
                raise ValueError(f"{SEEDS}; got an empty list")
            for k, seed in enumerate(value):
                if not _integer(seed) or not 0 <= seed <= SEED_MAX:
                    raise ValueError(f"{SEEDS}; seeds[{k}] is {seed!r}")
            if len(set(value)) != len(value):
                seen: set = set()
                again = next(x for x in value if x in seen or seen.add(x))
                raise ValueError(f"seeds must not repeat; {again} is given twice")
            return value
        if not _integer(value) or not 1 <= value <= SEED_MAX:
            raise ValueError(f"{SEEDS}; got {value!r}")
        return value

    @model_validator(mode="after")
    def _mode(self) -> SweepFile:
        if self.mode == "sample" and self.samples is None:
            raise ValueError("a sample sweep needs samples, the number of points drawn")
        if self.mode == "product" and self.samples is not None:
            raise ValueError("samples belongs to mode = 'sample'")
        return self


def _integer(value) -> bool:
    return isinstance(value, int) and not isinstance(value, bool)


def _where(err: dict) -> str:
    loc = tuple(
        p for p in err["loc"] if not (isinstance(p, str) and p.startswith(("tuple[", "list[")))
    )
    loc = tuple(p for p in loc if p not in ("int", "list[...]", "constrained-int"))
    return field_path(loc)


def parse_sweep(text: str, source: str = "<sweep>") -> SweepFile:
    """Parse and validate a sweep file's text; ScenarioError names the file and the field."""
    data = parse_toml(text, source)  # a syntax error or deep nesting named with the file
    try:
        sweep = SweepFile.model_validate(data)
    except ValidationError as exc:
        err = exc.errors()[0]
        message = error_message(err)
        if err.get("type") == "value_error":
            message = str(err.get("ctx", {}).get("error", err["msg"]))
        raise ScenarioError(message, source=source, field=_where(err) or None) from None
    for key in sweep.vary:
        if key == "seed":
            raise ScenarioError(
                "vary the noise seed with seeds = n (or a list), not vary.seed",
                source=source,
                field="vary.seed",
            )
        check_key(key, source, label="vary.")
    return sweep


def load_sweep(path: str | Path) -> tuple[SweepFile, str, Path]:
    """``(sweep, text, folder)`` of a sweep file; the folder resolves a relative ``base`` file."""
    path = Path(path)
    text = read_text(path)
    return parse_sweep(text, str(path)), text, path.resolve().parent


def sweep_hash(sweep: SweepFile, base_text: str) -> str:
    """A digest of what a sweep computes: its validated content and its base scenario's text.

    Comments and layout of the sweep file do not change it; any value that
    changes a run does, and so does an edit of the base scenario file.
    """
    content = json.dumps(sweep.model_dump(mode="json"), sort_keys=True)
    digest = hashlib.sha256(content.encode())
    digest.update(b"\0" + base_text.encode())
    return digest.hexdigest()
