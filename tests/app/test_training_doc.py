"""docs/training.md is the trainer's reference: its field table names every TrainConfig field,
with the field's default, and the retired options only in their own table."""

from __future__ import annotations

import dataclasses
import re
from pathlib import Path

from mamtp.training.config import TrainConfig

DOC = Path(__file__).resolve().parents[2] / "docs" / "training.md"
# retired by issue 29 (docs/training.md, "Retired options"); gone from TrainConfig once merged
RETIRED = {"n_step", "critic_layer_norm", "shared_actor", "actor_others", "reward_scale"}


def field_rows() -> dict[str, str]:
    """``field name -> default cell`` of the "Config fields" table (a row may name several)."""
    section = re.search(r"^## Config fields\n(.*?)^### ", DOC.read_text(), flags=re.S | re.M).group(1)
    out = {}
    for row in section.splitlines():
        cells = [c.strip() for c in row.strip("|").split("|")]
        if len(cells) == 4 and cells[0].startswith("`"):
            names = re.findall(r"`(\w+)`", cells[0])
            defaults = [d.strip() for d in cells[1].split(",")] if len(names) > 1 else [cells[1]]
            assert len(defaults) == len(names), f"one default per field: {row}"
            out.update(zip(names, defaults, strict=True))
    return out


def test_every_field_is_documented_and_only_fields():
    documented = set(field_rows())
    fields = {f.name for f in dataclasses.fields(TrainConfig)}
    assert sorted(fields - RETIRED - documented) == []
    assert sorted(documented - fields) == []
    assert documented.isdisjoint(RETIRED)


def test_the_documented_defaults_are_the_defaults():
    default = TrainConfig()
    for name, cell in field_rows().items():
        value = getattr(default, name)
        if isinstance(value, str):  # enums and device
            assert cell.strip('"') == str(value), (name, cell)
        elif isinstance(value, bool):
            assert cell == str(value).lower() or "PN" in cell, (name, cell)
        elif isinstance(value, (int, float)) and "PN" not in cell:
            assert float(cell) == value, (name, cell)
        elif isinstance(value, tuple):
            assert cell == str(list(value)), (name, cell)
