"""Stage directories: keys, fingerprints, atomic publication, one writer at a time.

A stage's output directory is ``work_dir/<group>/<stage>-<key>``; the key is a
fingerprint of the stage name, the source of the code it depends on and its
``Params`` with every input path replaced by that input's identity
(:func:`input_identity`). A directory is published whole: the stage writes into
a staging directory, ``_SUCCESS.json`` (the stage's ``Result``) is written last
and the directory is renamed into place. A lock per stage directory
(``.<name>.lock``, a ``filelock`` held by the process and released by the OS
when it dies) makes a second run that wants the same stage wait and then reuse
the finished directory instead of racing the first.

Timeline of one stage run::

    lock(.<key>.lock) -> finished? -> reuse Result (cached=True)
                      -> staging .<key>.partial (a resumable stage keeps a killed
                         attempt's checkpoints there) -> body(staging) -> Result
                      -> _SUCCESS.json -> rename staging -> <key> -> unlock
"""

from __future__ import annotations

import functools
import hashlib
import json
import shutil
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from filelock import FileLock
from pydantic import BaseModel

SUCCESS = "_SUCCESS.json"
"""Marker written last into a finished stage directory (holds the stage's Result)."""

PACKAGE = Path(__file__).resolve().parents[1]
"""The ``csdw_core`` package directory (code paths of stage keys are relative to it)."""


# --------------------------------------------------------------------------- fingerprints


def fingerprint(*parts: Any) -> str:
    """A stable sha256 (hex) of JSON-able parts; ``Path`` parts are hashed by content."""
    h = hashlib.sha256()
    for part in parts:
        if isinstance(part, Path):
            h.update(file_fingerprint(part).encode())
        else:
            h.update(json.dumps(part, sort_keys=True, default=str).encode())
        h.update(b"\0")
    return h.hexdigest()


def file_fingerprint(path: Path) -> str:
    """sha256 of a file's bytes, or of a directory's files (relative names + bytes)."""
    h = hashlib.sha256()
    path = Path(path)
    files = [path] if path.is_file() else sorted(p for p in path.rglob("*") if p.is_file())
    for f in files:
        h.update(str(f.relative_to(path) if f != path else f.name).encode())
        with f.open("rb") as fh:
            for block in iter(lambda: fh.read(1 << 20), b""):
                h.update(block)
    return h.hexdigest()


def input_identity(path: str | Path) -> str:
    """Identity of an input path for the keys downstream.

    A path inside a finished stage directory is that directory's name (its key:
    a fingerprint of everything that produced it) plus the path inside it; any
    other path is its content fingerprint. So keys do not depend on where the
    work directory lives, and an edited input file changes every key after it.
    """
    p = Path(path)
    for parent in (p, *p.parents):
        if (parent / SUCCESS).is_file():
            rel = p.relative_to(parent).as_posix()
            return parent.name if rel == "." else f"{parent.name}/{rel}"
    return fingerprint(p)


def keyed(value: Any, unkeyed: frozenset[str] = frozenset()) -> Any:
    """``value`` as JSON-able data for a key: models by field, paths by identity."""
    if isinstance(value, BaseModel):
        skip = unkeyed | getattr(value, "UNKEYED", frozenset())
        return {
            name: keyed(getattr(value, name))
            for name in type(value).model_fields
            if name not in skip
        }
    if isinstance(value, Path):
        return input_identity(value)
    if isinstance(value, dict):
        return {str(k): keyed(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [keyed(v) for v in value]
    return value


@functools.cache
def code_version(paths: tuple[str, ...]) -> str:
    """Fingerprint of the sources at ``paths`` (relative to ``csdw_core``; folders recurse).

    Part of every stage key, like Prefect's TASK_SOURCE cache policy: after a
    change to the policy code a rerun retrains instead of reusing policies the
    old code made, while an unrelated change keeps every cached stage.
    """
    files: list[Path] = []
    for rel in paths:
        path = PACKAGE / rel
        files += sorted(path.rglob("*.py")) if path.is_dir() else [path]
    return fingerprint(*[[f.relative_to(PACKAGE).as_posix(), f.read_text()] for f in files])


def stage_key(stage: str, *parts: Any) -> str:
    """Name of a stage's output directory: ``<stage>-<16 hex>``."""
    return f"{stage}-{fingerprint(stage, *parts)[:16]}"


# --------------------------------------------------------------------------- publication


def completed[R: BaseModel](out: Path, result_type: type[R]) -> R | None:
    """The recorded Result of a finished stage directory, or None."""
    marker = out / SUCCESS
    if not marker.is_file():
        return None
    data = _absolute(json.loads(marker.read_text()), out)
    return result_type.model_validate({**data, "cached": True})


def run_stage[R: BaseModel](
    out: Path,
    body: Callable[[Path], R],
    result_type: type[R],
    *,
    resumable: bool = False,
    lock_timeout_s: float = -1,
) -> R:
    """Run ``body(staging_dir)`` unless ``out`` is finished; publish ``out`` atomically.

    ``body`` writes into the staging directory and returns its Result (paths
    inside the staging directory are stored relative to it and come back
    absolute under ``out``). A ``resumable`` stage gets back the staging
    directory a killed attempt left (its checkpoints); any other stage starts
    from an empty one. Concurrent runs of the same stage directory (threads or
    processes) serialise on its lock; the later one reuses the finished result.
    """
    out.parent.mkdir(parents=True, exist_ok=True)
    with FileLock(str(out.parent / f".{out.name}.lock"), timeout=lock_timeout_s):
        done = completed(out, result_type)
        if done is not None:
            return done
        staging = out.parent / f".{out.name}.partial"
        if staging.exists() and not resumable:
            shutil.rmtree(staging)  # a killed attempt: start afresh
        staging.mkdir(exist_ok=True)
        started = time.perf_counter()
        result = body(staging)
        seconds = round(time.perf_counter() - started, 3)
        data = result.model_dump(mode="json") | {"seconds": seconds, "cached": False}
        (staging / SUCCESS).write_text(json.dumps(_relative(data, staging), indent=2))
        if out.exists():  # an unmarked leftover (never a finished directory: checked above)
            shutil.rmtree(out)
        staging.rename(out)
    return result_type.model_validate(_absolute(json.loads((out / SUCCESS).read_text()), out))


def _relative(obj: Any, base: Path) -> Any:
    if isinstance(obj, dict):
        return {k: _relative(v, base) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_relative(v, base) for v in obj]
    if isinstance(obj, Path | str):
        text, root = str(obj), str(base)
        if text == root:
            return "@/"
        if text.startswith(root + "/"):
            return "@/" + text[len(root) + 1 :]
        return text
    return obj


def _absolute(obj: Any, base: Path) -> Any:
    if isinstance(obj, dict):
        return {k: _absolute(v, base) for k, v in obj.items()}
    if isinstance(obj, list):
        return [_absolute(v, base) for v in obj]
    if isinstance(obj, str) and obj.startswith("@/"):
        return str(base / obj[2:]) if obj[2:] else str(base)
    return obj


# --------------------------------------------------------------------------- small helpers


def chunks(items: Sequence[Any], size: int) -> list[list[Any]]:
    """Consecutive chunks of ``items`` of at most ``size``."""
    return [list(items[i : i + size]) for i in range(0, len(items), size)]


def flatten(d: dict[str, Any], prefix: str = "") -> dict[str, Any]:
    """Flatten a nested mapping into dotted keys (for MLflow params)."""
    out: dict[str, Any] = {}
    for k, v in d.items():
        key = f"{prefix}{k}"
        if isinstance(v, dict) and v:
            out.update(flatten(v, key + "."))
        else:
            out[key] = v
    return out
