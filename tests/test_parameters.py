"""The parameter tables made from the parts' declarations (docs/scenario-format.md, ``list``)."""

from __future__ import annotations

from typing import Annotated, Literal

import pytest
from pydantic import BaseModel, Field

from formationkit.parameters import (
    law_section,
    markdown_table,
    parameter_rows,
    registered_markdown,
    type_text,
)
from formationkit.registry import LAWS, PLANTS, SOLVERS

Gain = Annotated[float, Field(gt=0)]


@pytest.mark.parametrize(
    ("annotation", "metadata", "text"),
    [
        (bool, (), "bool"),
        (float, (), "float"),
        (Gain, (), "float > 0"),
        (list[Gain], (), "list of (float > 0)"),
        (Literal["mu", "P0", "none"], (), '"mu" or "P0" or "none"'),
        (float | None, (), "float, or none"),
        (list[tuple[int, int]] | None, (), "list of (int, int), or none"),
        (Annotated[int, Field(ge=2, le=6)], (), "int >= 2, <= 6"),
        (list[float], (Field(min_length=1),), "list of float (at least one entry)"),
        (list[list[float]], (), "list of (list of float)"),
    ],
)
def test_type_text(annotation, metadata, text):
    meta = tuple(m for f in metadata for m in f.metadata)
    assert type_text(annotation, meta) == text


class Example(BaseModel):
    """An example model."""

    gains: list[Gain] = Field(min_length=1, description="k_i, one per agent.")
    mode: Literal["a", "b"] = Field("a", description="which | one")
    bound: float | None = None


def test_rows_and_table_of_a_model():
    rows = parameter_rows(Example)
    assert [(r.name, r.type, r.default) for r in rows] == [
        ("gains", "list of (float > 0) (at least one entry)", "required"),
        ("mode", '"a" or "b"', '"a"'),
        ("bound", "float, or none", "none"),
    ]
    table = markdown_table(rows).splitlines()
    assert table[0] == "| field | type | default | meaning |"
    assert table[3] == '| `mode` | "a" or "b" | `"a"` | which \\| one |'  # a | is escaped
    assert len(table) == 2 + 3


def _models():
    for law in LAWS.classes():
        yield pytest.param(law.name, law.Params, id=f"law {law.name}")
    for plant in PLANTS.classes():
        yield pytest.param(plant.name, plant.Params, id=f"plant {plant.name}")
        for adapter in plant.build(plant.Params(), 1, 2).adapters():
            yield pytest.param(adapter.name, adapter.Params, id=f"adapter {adapter.name}")


@pytest.mark.parametrize(("part", "model"), list(_models()))
def test_every_field_of_every_registered_part_says_what_it_is(part, model):
    """The docs' tables are made from these models alone: a field without a description
    would be a row that says nothing."""
    missing = [row.name for row in parameter_rows(model) if not row.meaning]
    assert not missing, f"{part}: fields without a description: {missing}"


def test_the_sections_name_every_registered_part_and_field():
    laws = registered_markdown("laws")
    for law in LAWS.classes():
        assert f"### `{law.name}`" in laws
        for name in law.Params.model_fields:
            assert f"| `{name}` |" in laws, (law.name, name)
    plants = registered_markdown("plants")
    assert all(f"### `{p.name}`" in plants for p in PLANTS.classes())
    assert "Adapter `near_identity_unicycle`" in plants and "| `offset` |" in plants
    solvers = registered_markdown("solvers")
    assert all(f"| `{s.name}` |" in solvers for s in SOLVERS.classes())
    section = law_section(LAWS.get("regulation"))
    assert "default plant `single_integrator`" in section and "`zeta`" in section
    with pytest.raises(ValueError, match="part"):
        registered_markdown("sensors")
