"""Where an ingest writes before its dataset appears: a staging directory beside ``--out``.

``csdw ingest`` builds the dataset in ``.<out>.<random>.tmp/<out>`` next to
``--out`` and moves it into place only when it is complete. This module adds,
over :func:`csdw_core.io.atomic.atomic_dir`:

* **an owner record**: ``owner.json`` (pid, host) in every staging directory, so
  the next ingest into the same ``--out`` removes the staging directories of
  processes that died (SIGKILL, power loss) and reports those it cannot attribute;
* **SIGTERM** raises ``SystemExit(143)`` while the ingest runs, so the staging
  directory is removed like on any other failure;
* **an atomic overwrite**: the new dataset and the old one swap places in one
  ``renameat2(RENAME_EXCHANGE)`` call, so ``--out`` is never missing; where the
  kernel or file system lacks it, two renames are used and a dataset stranded
  between them is put back by the next run;
* **OS errors** (``ENOSPC``, read-only ``--out``) become an ``IngestError``
  naming ``--out`` and the OS's own message, instead of a traceback;
* **overwrite only what ingest made**: ``--overwrite`` replaces an existing
  ``--out`` only when it is a dataset written by ``csdw ingest``
  (``meta/csdw_ingest.json``).
"""

from __future__ import annotations

import contextlib
import ctypes
import ctypes.util
import errno
import json
import os
import shutil
import signal
import socket
import sys
import tempfile
import threading
from collections.abc import Iterator
from pathlib import Path

from csdw_core.errors import IngestError, OutputExistsError

OWNER_FILE = "owner.json"
_MARKER = "meta/csdw_ingest.json"
_RENAME_EXCHANGE = 2
_AT_FDCWD = -100


def staging_dirs(out: Path) -> list[Path]:
    """Every staging directory of ``out`` (``.<name>.*.tmp`` beside it)."""
    return sorted(p for p in out.parent.glob(f".{out.name}.*.tmp") if p.is_dir())


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def _owner(staging: Path) -> dict | None:
    try:
        data = json.loads((staging / OWNER_FILE).read_text())
    except (OSError, ValueError):
        return None
    return data if isinstance(data, dict) and isinstance(data.get("pid"), int) else None


def clean_stale(out: Path) -> tuple[list[Path], list[Path]]:
    """Remove the staging directories of dead ingests into ``out``.

    A directory whose owner (``owner.json``) is a process of this host that no
    longer runs is removed; if ``out`` is missing and it holds the old dataset
    (``<name>.old``, an overwrite cut between its two renames), that dataset is
    moved back to ``out`` first. Directories without an owner record (older
    versions) or owned by another host are left alone and returned as unknown.

    Returns:
        ``(removed, unknown)`` staging directories.
    """
    removed, unknown = [], []
    for staging in staging_dirs(out):
        owner = _owner(staging)
        if owner is None or owner.get("host") != socket.gethostname():
            unknown.append(staging)
            continue
        if _alive(owner["pid"]):
            continue
        old = staging / f"{out.name}.old"
        if old.is_dir() and not out.exists():
            os.replace(old, out)
        shutil.rmtree(staging, ignore_errors=True)
        removed.append(staging)
    return removed, unknown


def _exchange(a: Path, b: Path) -> bool:
    """Swap two paths atomically (Linux ``renameat2``); False where unsupported."""
    libc_name = ctypes.util.find_library("c")
    if libc_name is None:
        return False
    libc = ctypes.CDLL(libc_name, use_errno=True)
    fn = getattr(libc, "renameat2", None)
    if fn is None:
        return False
    rc = fn(_AT_FDCWD, os.fsencode(a), _AT_FDCWD, os.fsencode(b), _RENAME_EXCHANGE)
    if rc == 0:
        return True
    err = ctypes.get_errno()
    if err in (errno.EINVAL, errno.ENOSYS, errno.EOPNOTSUPP):
        return False
    raise OSError(err, os.strerror(err), str(b))


def _check_target(out: Path, overwrite: bool) -> None:
    if not out.exists():
        return
    if not overwrite:
        raise OutputExistsError(f"{out} already exists; pass --overwrite to replace it", file=out)
    if not out.is_dir() or not (out / _MARKER).is_file():
        raise OutputExistsError(
            f"{out} exists and is not a dataset written by csdw ingest (no {_MARKER}); "
            "--overwrite replaces only an ingest's own output",
            file=out,
            field="--out",
        )


@contextlib.contextmanager
def _sigterm_exits() -> Iterator[None]:
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def handler(signum, frame):
        raise SystemExit(128 + signal.SIGTERM)

    previous = signal.signal(signal.SIGTERM, handler)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)


@contextlib.contextmanager
def ingest_output(out: str | Path, *, overwrite: bool = False) -> Iterator[Path]:
    """Yield the (not yet existing) root to write the dataset into; move it onto ``out`` at the end.

    Raises:
        OutputExistsError: ``out`` exists and ``overwrite`` is False, or it is not
            a dataset an ingest wrote.
        IngestError: an OS error while writing (names ``out`` and the OS message).
    """
    out = Path(out)
    try:
        out.parent.mkdir(parents=True, exist_ok=True)
        removed, unknown = clean_stale(out)
    except OSError as exc:
        raise IngestError(f"cannot prepare {out}: {exc}", file=out, field="--out") from exc
    _check_target(out, overwrite)
    if removed:
        print(
            f"note: removed {len(removed)} staging director{'y' if len(removed) == 1 else 'ies'} "
            f"of dead ingests beside {out}",
            file=sys.stderr,
        )
    if unknown:
        listed = ", ".join(str(p) for p in unknown)
        print(
            f"note: staging directories of an unknown or older ingest remain beside {out}: "
            f"{listed} (remove them once no ingest into {out} runs)",
            file=sys.stderr,
        )
    try:
        staging = Path(tempfile.mkdtemp(prefix=f".{out.name}.", suffix=".tmp", dir=out.parent))
        (staging / OWNER_FILE).write_text(
            json.dumps({"pid": os.getpid(), "host": socket.gethostname()})
        )
    except OSError as exc:
        raise IngestError(f"cannot write beside {out}: {exc}", file=out, field="--out") from exc
    tmp = staging / out.name
    try:
        with _sigterm_exits():
            try:
                yield tmp
                if not tmp.exists():
                    tmp.mkdir()
                _check_target(out, overwrite)
                if not out.exists():
                    os.replace(tmp, out)
                elif not _exchange(tmp, out):
                    old = staging / f"{out.name}.old"
                    os.replace(out, old)
                    try:
                        os.replace(tmp, out)
                    except BaseException:
                        os.replace(old, out)  # put the old dataset back
                        raise
            except OSError as exc:
                raise IngestError(
                    f"cannot write the dataset: {exc.strerror or exc}"
                    + (f" ({exc.filename})" if exc.filename else ""),
                    file=out,
                    field="--out",
                ) from exc
    finally:
        shutil.rmtree(staging, ignore_errors=True)
