"""Session-scoped inputs of the refusal corpus (see ``refusal_support``)."""

from __future__ import annotations

from pathlib import Path

import pytest
from refusal_support import Base, build_base, build_v30


@pytest.fixture(scope="session")
def base(tmp_path_factory) -> Base:
    return build_base(tmp_path_factory.mktemp("refusal_base"))


@pytest.fixture(scope="session")
def v30(tmp_path_factory) -> Path:
    return build_v30(tmp_path_factory.mktemp("refusal_v30"))
