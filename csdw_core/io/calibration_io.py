"""Read and write ``calibration.json`` (:class:`~csdw_core.calibration_model.Calibration`)."""

from __future__ import annotations

import json
from pathlib import Path

import pydantic

from csdw_core.calibration_model import Calibration
from csdw_core.errors import ConfigError
from csdw_core.io.atomic import write_text_atomic


def save_calibration(calib: Calibration, path: str | Path, *, overwrite: bool = False) -> None:
    """Write ``calibration.json`` atomically (refuses an existing file unless ``overwrite``)."""
    write_text_atomic(path, calib.model_dump_json(indent=2) + "\n", overwrite=overwrite)


def load_calibration(path: str | Path) -> Calibration:
    """Read ``calibration.json``; ``ConfigError`` naming the file (and field) when it is bad."""
    from csdw_core.io.configs import validation_error

    path = Path(path)
    if not path.is_file():
        raise ConfigError(f"calibration file {path} does not exist", file=path)
    try:
        data = json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise ConfigError(f"cannot parse calibration {path}: {exc}", file=path) from exc
    try:
        return Calibration.model_validate(data)
    except pydantic.ValidationError as exc:
        raise validation_error(exc, file=path) from exc
