"""Load pydantic configs from YAML or JSON files with errors that name the file and field."""

from __future__ import annotations

import json
from pathlib import Path

import pydantic
import yaml

from csdw_core.errors import ConfigError


def read_mapping(path: str | Path) -> dict:
    """Read a YAML or JSON file holding one mapping."""
    path = Path(path)
    if not path.is_file():
        raise ConfigError(f"config file {path} does not exist", file=path)
    try:
        text = path.read_text()
        data = json.loads(text) if path.suffix == ".json" else yaml.safe_load(text)
    except (OSError, UnicodeDecodeError, json.JSONDecodeError, yaml.YAMLError) as exc:
        raise ConfigError(f"cannot parse {path}: {exc}", file=path) from exc
    if data is None:
        data = {}
    if not isinstance(data, dict):
        raise ConfigError(f"{path} must hold a mapping, got {type(data).__name__}", file=path)
    return data


def validation_error(exc: pydantic.ValidationError, file: str | Path | None = None) -> ConfigError:
    """Turn a pydantic ValidationError into a ConfigError naming the first bad field."""
    errors = exc.errors()
    first = errors[0] if errors else {"loc": (), "msg": str(exc)}
    field = ".".join(str(p) for p in first["loc"]) or None
    lines = [f"{'.'.join(str(p) for p in e['loc']) or '<root>'}: {e['msg']}" for e in errors]
    title = exc.title
    return ConfigError(f"invalid {title}: " + "; ".join(lines), file=file, field=field)


def load_model[M: pydantic.BaseModel](
    model: type[M], path: str | Path | None, **overrides: object
) -> M:
    """Build ``model`` from an optional YAML/JSON file plus keyword overrides."""
    data = read_mapping(path) if path is not None else {}
    data.update({k: v for k, v in overrides.items() if v is not None})
    try:
        return model.model_validate(data)
    except pydantic.ValidationError as exc:
        raise validation_error(exc, file=path) from exc


def load_channel_map(path: str | Path):
    """Read a :class:`~csdw_core.channels.ChannelMap` from YAML or JSON (errors name file and field)."""
    from csdw_core.channels import ChannelMap
    from csdw_core.errors import ChannelMapError

    try:
        return load_model(ChannelMap, path)
    except ConfigError as exc:
        raise ChannelMapError(
            f"invalid channel map: {exc.message}", file=path, field=exc.field
        ) from exc
