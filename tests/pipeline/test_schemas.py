"""The committed JSON Schemas in schemas/ match the pydantic models they document."""

from __future__ import annotations

from pathlib import Path

import pytest

from csdw_core.schemas_export import MODELS, schema_text

SCHEMAS = Path(__file__).resolve().parents[2] / "schemas"


@pytest.mark.parametrize("stem", sorted(MODELS))
def test_schema_is_current(stem):
    path = SCHEMAS / f"{stem}.schema.json"
    assert path.exists(), f"{path} missing: run `make schemas`"
    assert path.read_text() == schema_text(MODELS[stem]), f"{path} is stale: run `make schemas`"
