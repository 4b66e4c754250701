"""Shared fixtures. Builders live in importable modules (``lerobot_builders``), not here:
several ``conftest.py`` files share the module name ``conftest``, so importing
from one of them depends on collection order.
"""

from __future__ import annotations

import os
from collections.abc import Callable
from pathlib import Path

import pytest

os.environ.setdefault("HF_HUB_OFFLINE", "1")
os.environ.setdefault("MPLBACKEND", "Agg")
# Offscreen rendering needs EGL chosen before mujoco is first imported.
os.environ.setdefault("MUJOCO_GL", "egl")

from lerobot_builders import make_lerobot_dataset


@pytest.fixture
def lerobot_dataset() -> Callable[..., Path]:
    """The :func:`make_lerobot_dataset` builder, for tests that prefer fixtures."""
    return make_lerobot_dataset
