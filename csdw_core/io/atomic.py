"""Outputs appear whole or not at all, and ``--overwrite`` replaces only outputs csdw made.

Every stage writes to a staging sibling and renames it into place at the end,
so a crash, a kill or a validation error never leaves a half-written output.

* Staging names carry the writer's host and process id
  (``.<name>.csdw-<host>-<pid>-<random>.tmp``); the next write of the same output
  removes the staging of writers that are no longer alive (a ``kill -9`` leaves
  no debris after the next run).
* An existing output is replaced only with ``overwrite=True`` and only when it
  is an output of csdw: a directory carrying the marker file :data:`MARKER`
  (written into every directory :func:`atomic_dir` publishes, or by
  :func:`mark_output`) or lying inside one; a file that is a regular file, not
  inside a LeRobot dataset, and, for parquet, carries ``csdw.*`` metadata or lies
  inside a marked directory (evaluation trials in a run).
  Anything else is refused without being touched, and the message does not
  suggest ``--overwrite``.
* A directory is replaced by an atomic exchange (``renameat2(RENAME_EXCHANGE)``
  on Linux), so the old output stays in place until the new one is; where the
  exchange is unavailable two renames are used and a writer killed between
  them is repaired by the next write (the old output is put back).
* Operating-system failures (read-only or full file system, a parent that is a
  regular file, no permission) become :class:`~csdw_core.errors.OutputWriteError`
  naming the output; directories created for the output are removed again.
"""

from __future__ import annotations

import contextlib
import ctypes
import errno
import hashlib
import json
import os
import re
import shutil
import socket
import tempfile
from collections.abc import Iterator
from pathlib import Path

from csdw_core.errors import OutputExistsError, OutputWriteError

MARKER = ".csdw-output.json"
"""Marker file inside every directory output of csdw: ``{"tool": "csdw", "kind": ...}``."""

_HOST = hashlib.sha256(socket.gethostname().encode()).hexdigest()[:8]
_STAGING = re.compile(r"^\.(?P<name>.+)\.csdw-(?P<host>[0-9a-f]{8})-(?P<pid>\d+)-[^.]+\.tmp$")
_WRITE_ERRNOS = {errno.ENOSPC, errno.EDQUOT, errno.EFBIG, errno.EROFS}
_REASONS = {
    errno.ENOSPC: "no space left on the device",
    errno.EDQUOT: "disk quota exceeded",
    errno.EFBIG: "file too large for the file system",
    errno.EROFS: "read-only file system",
    errno.EACCES: "permission denied",
    errno.EPERM: "operation not permitted",
    errno.ENOTDIR: "a parent of the output is a regular file, not a directory",
    errno.EEXIST: "a parent of the output is a regular file, not a directory",
    errno.EISDIR: "the output is a directory",
}

_PUBLISHED: list[Path] = []
USE_EXCHANGE = True
"""Replace directories with ``renameat2(RENAME_EXCHANGE)`` where the OS has it (tests switch it off)."""


def published() -> list[Path]:
    """Outputs this process has renamed into place and that still exist (for interrupt messages).

    Files published inside a staging directory (parts of a bigger output that never
    appeared) are left out.
    """
    return [
        p
        for p in _PUBLISHED
        if os.path.lexists(p) and not any(_STAGING.match(q.name) for q in p.parents)
    ]


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def write_error(exc: OSError, path: Path, action: str = "write") -> OutputWriteError:
    """The typed error for an OS failure while writing ``path``."""
    reason = _REASONS.get(exc.errno or -1) or exc.strerror or str(exc)
    if exc.errno is None and "No space left" in str(exc):  # pyarrow's wrapped ENOSPC
        reason = _REASONS[errno.ENOSPC]
    return OutputWriteError(f"cannot {action} {path}: {reason} ({exc})", file=path)


def _is_write_failure(exc: OSError, staged: Path) -> bool:
    if exc.errno in _WRITE_ERRNOS or "No space left" in str(exc):
        return True
    name = exc.filename if isinstance(exc.filename, str) else None
    return name is not None and (name == str(staged) or name.startswith(str(staged) + os.sep))


# ------------------------------------------------------------------ ownership


_SIGNATURES = {
    "meta/csdw_ingest.json": ("lerobot-dataset", None),
    "train_config.json": ("training-run", "resume_key"),
}
"""Files only csdw writes (with a key they must hold), recognising directory outputs made
before markers existed: relative path -> (kind, required top-level JSON key or None)."""


def _signature(d: Path) -> str | None:
    for rel, (kind, key) in _SIGNATURES.items():
        f = d / rel
        if not f.is_file():
            continue
        if key is None:
            return kind
        try:
            data = json.loads(f.read_text())
        except (OSError, ValueError):
            continue
        if isinstance(data, dict) and key in data:
            return kind
    return None


def _read_marker(d: Path) -> dict | None:
    if not (d / MARKER).exists():
        kind = _signature(d) if d.is_dir() else None
        return None if kind is None else {"tool": "csdw", "kind": kind}
    try:
        data = json.loads((d / MARKER).read_text())
    except (OSError, ValueError):
        return None
    return data if isinstance(data, dict) and data.get("tool") == "csdw" else None


def mark_output(d: str | Path, kind: str) -> None:
    """Write the marker that identifies directory ``d`` as a csdw output of ``kind``."""
    d = Path(d)
    text = json.dumps({"tool": "csdw", "kind": kind}, sort_keys=True) + "\n"
    try:
        (d / MARKER).write_text(text)
    except OSError as exc:
        raise write_error(exc, d) from exc


def output_kind(d: str | Path) -> str | None:
    """The kind recorded in ``d``'s marker, ``""`` for a marker without kind, None if unmarked."""
    marker = _read_marker(Path(d))
    return None if marker is None else str(marker.get("kind") or "")


def _inside_marked(path: Path) -> bool:
    return any(_read_marker(p) is not None for p in path.parents)


def _inside_dataset(path: Path) -> bool:
    return any((p / "meta" / "info.json").is_file() for p in list(path.parents)[:4])


def is_own_output(path: str | Path, kind: str | None = None) -> bool:
    """Whether ``path`` is an output csdw made (of ``kind``, when given), so it may be replaced."""
    path = Path(path)
    if path.is_symlink():
        return False
    if path.is_dir():
        found = output_kind(path)
        if found is not None:
            return kind is None or found in ("", kind)
        return kind is None and _inside_marked(path)
    if not path.is_file() or _inside_dataset(path):
        return False
    with contextlib.suppress(OSError), path.open("rb") as fh:
        if fh.read(4) == b"PAR1":
            import pyarrow.parquet as pq

            try:
                meta = pq.read_schema(path).metadata or {}
            except Exception:  # a damaged parquet file is not ours to replace
                return False
            return any(k.startswith(b"csdw.") for k in meta) or _inside_marked(path)
    return True


PNG_SOFTWARE = "csdw"
"""``Software`` text of every PNG csdw draws (how ``--overwrite`` recognises its figures)."""


def made_by_csdw(path: str | Path) -> bool:
    """Whether a single-file output carries csdw's signature (not just any file at that path).

    ``weights.parquet`` / ``labels.parquet``: ``csdw.*`` schema metadata;
    ``calibration.json``: a calibration (channels, k_bar, config hash) or a JSON
    marked ``"tool": "csdw"``; PNG figures: ``Software: csdw``; MCAP logs: a
    ``csdw`` (sidecar) or ``episode`` (simulator) metadata record; Rerun
    recordings: csdw's application id. Anything else is not csdw's to replace.
    """
    path = Path(path)
    if path.is_symlink() or not path.is_file():
        return False
    try:
        with path.open("rb") as fh:
            head = fh.read(1 << 16)
    except OSError:
        return False
    if head[:4] == b"PAR1":
        return is_own_output(path)
    if head[:8] == b"\x89PNG\r\n\x1a\n":
        return f"Software\x00{PNG_SOFTWARE}".encode() in head
    if head[:5] == b"\x89MCAP":
        try:
            from mcap.reader import make_reader

            with path.open("rb") as fh:
                names = {m.name for m in make_reader(fh).iter_metadata()}
        except Exception:  # a damaged log is not ours to replace
            return False
        return bool(names & {"csdw", "episode"})
    if head[:4] == b"RRF2" or path.suffix == ".rrd":
        return b"csdw" in head
    if path.suffix == ".json" and path.stat().st_size < (16 << 20):
        try:
            data = json.loads(path.read_text())
        except (OSError, ValueError):
            return False
        return isinstance(data, dict) and (
            data.get("tool") == "csdw" or {"channels", "k_bar", "config_hash"} <= set(data)
        )
    return False


def check_target(path: str | Path, overwrite: bool, *, is_dir: bool, kind: str | None = None):
    """Refuse ``path`` when it exists and may not be replaced (nothing is touched).

    Raises:
        OutputExistsError: it exists and ``overwrite`` is False, it is of the other
            type (a directory where a file is written or the reverse), or it is
            not an output of csdw (``kind``).
    """
    path = Path(path)
    if not os.path.lexists(path):
        return
    what = "directory" if is_dir else "file"
    if path.is_dir() != is_dir or path.is_symlink():
        other = "a symbolic link" if path.is_symlink() else ("a file" if is_dir else "a directory")
        raise OutputExistsError(
            f"{path} is {other}, but this output is a {what}; choose another --out", file=path
        )
    ours = is_own_output(path, kind)
    if not overwrite:
        hint = (
            "pass --overwrite to replace it"
            if ours
            else "it was not made by csdw, so it is never replaced; choose another --out"
        )
        raise OutputExistsError(f"{path} already exists; {hint}", file=path)
    if not ours:
        label = f"a csdw {kind} output" if kind else "an output csdw made"
        raise OutputExistsError(
            f"{path} exists and is not {label} (no {MARKER} marker, or a file of another "
            f"program); --overwrite replaces only csdw's own outputs, so choose another --out",
            file=path,
        )


# ------------------------------------------------------------------ staging


def _staging_prefix(path: Path) -> str:
    return f".{path.name}.csdw-{_HOST}-{os.getpid()}-"


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def is_staging_of_this_host(entry: Path, path: str | Path) -> bool:
    """Whether ``entry`` is a staging directory of ``path`` named by a writer of this host."""
    m = _STAGING.match(Path(entry).name)
    return bool(m and m["name"] == Path(path).name and m["host"] == _HOST)


def clean_stale_staging(path: str | Path) -> list[Path]:
    """Remove the staging of dead writers of ``path`` (this host); put back a stranded old output.

    Returns the staging paths removed.
    """
    path = Path(path)
    removed = []
    try:
        entries = list(path.parent.iterdir())
    except OSError:
        return removed
    for entry in entries:
        m = _STAGING.match(entry.name)
        if not m or m["name"] != path.name or m["host"] != _HOST or _alive(int(m["pid"])):
            continue
        old = entry / f"{path.name}.old"
        if entry.is_dir() and old.exists() and not os.path.lexists(path):
            os.replace(old, path)  # killed between the two renames: the old output goes back
        with contextlib.suppress(OSError):
            shutil.rmtree(entry) if entry.is_dir() and not entry.is_symlink() else entry.unlink()
        removed.append(entry)
    return removed


def _make_parents(path: Path) -> list[Path]:
    """Create ``path``'s missing parents; return those created (outermost first)."""
    missing = []
    p = path.parent
    while not os.path.lexists(p):
        missing.append(p)
        p = p.parent
    if not p.is_dir():
        raise OutputWriteError(
            f"cannot write {path}: {p} is a regular file, not a directory", file=path
        )
    created = []
    try:
        for d in reversed(missing):
            d.mkdir()
            created.append(d)
    except OSError as exc:
        _remove_dirs(created)
        raise write_error(exc, path, "create the directory of") from exc
    return created


def _remove_dirs(created: list[Path]) -> None:
    for d in reversed(created):
        with contextlib.suppress(OSError):
            d.rmdir()


def _exchange(a: Path, b: Path) -> bool:
    """Swap ``a`` and ``b`` atomically (Linux ``renameat2``); False where unsupported."""
    if not USE_EXCHANGE:
        return False
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        renameat2 = libc.renameat2
    except (OSError, AttributeError):
        return False
    at_fdcwd, rename_exchange = -100, 2
    rc = renameat2(at_fdcwd, os.fsencode(a), at_fdcwd, os.fsencode(b), rename_exchange)
    if rc == 0:
        return True
    err = ctypes.get_errno()
    if err in (errno.EINVAL, errno.ENOSYS, errno.ENOTSUP):
        return False  # the file system or kernel cannot exchange
    raise OSError(err, os.strerror(err), str(b))


@contextlib.contextmanager
def atomic_path(path: str | Path, *, overwrite: bool = False) -> Iterator[Path]:
    """Yield a staging file path beside ``path``; rename it onto ``path`` on success.

    The staging file is removed if the body raises. An existing ``path`` is refused
    before any work unless ``overwrite`` and it is a csdw output (see the module
    docstring); a write failure of the file system raises ``OutputWriteError``.
    """
    path = Path(path)
    clean_stale_staging(path)
    check_target(path, overwrite, is_dir=False)
    created = _make_parents(path)
    try:
        fd, tmp_name = tempfile.mkstemp(
            prefix=_staging_prefix(path), suffix=".tmp", dir=path.parent
        )
    except OSError as exc:
        _remove_dirs(created)
        raise write_error(exc, path) from exc
    os.close(fd)
    tmp = Path(tmp_name)
    done = False
    try:
        os.chmod(tmp, 0o666 & ~_umask())  # mkstemp makes 0600; outputs get the usual mode
        yield tmp
        check_target(path, overwrite, is_dir=False)
        os.replace(tmp, path)
        done = True
        _PUBLISHED.append(path)
    except OSError as exc:
        if _is_write_failure(exc, tmp) or (exc.filename == str(path)):
            raise write_error(exc, path) from exc
        raise
    finally:
        if not done and not os.path.lexists(tmp) and os.path.lexists(path):
            _PUBLISHED.append(path)  # interrupted right after the rename: it is in place
        with contextlib.suppress(OSError):
            if tmp.exists():
                tmp.unlink()
        if not done:
            _remove_dirs(created)


@contextlib.contextmanager
def atomic_dir(
    path: str | Path, *, overwrite: bool = False, kind: str | None = None, mark: bool = True
) -> Iterator[Path]:
    """Yield a fresh staging directory path beside ``path``; move it onto ``path`` on success.

    The yielded path does not exist yet (writers such as LeRobot's refuse an
    existing root); create it or let the writer create it. With ``mark`` the
    published directory carries the :data:`MARKER` (of ``kind``); directories
    published inside a marked one (checkpoints in a run) may leave it out.
    On failure the staging is removed. With ``overwrite=True`` an existing csdw
    output of the same ``kind`` is replaced only once the new one is complete.
    """
    path = Path(path)
    clean_stale_staging(path)
    check_target(path, overwrite, is_dir=True, kind=kind)
    created = _make_parents(path)
    try:
        staging = Path(
            tempfile.mkdtemp(prefix=_staging_prefix(path), suffix=".tmp", dir=path.parent)
        )
    except OSError as exc:
        _remove_dirs(created)
        raise write_error(exc, path) from exc
    tmp = staging / path.name
    done = False
    try:
        yield tmp
        if not tmp.exists():
            tmp.mkdir()
        if mark:
            mark_output(tmp, kind or "")
        check_target(path, overwrite, is_dir=True, kind=kind)
        if path.exists():
            if not _exchange(tmp, path):
                os.replace(path, staging / f"{path.name}.old")
                os.replace(tmp, path)
        else:
            os.replace(tmp, path)
        done = True
        _PUBLISHED.append(path)
    except OSError as exc:
        if _is_write_failure(exc, staging) or exc.filename == str(path):
            raise write_error(exc, path) from exc
        raise
    finally:
        shutil.rmtree(staging, ignore_errors=True)
        if not done:
            _remove_dirs(created)


def write_text_atomic(path: str | Path, text: str, *, overwrite: bool = False) -> Path:
    """Write ``text`` to ``path`` atomically and return the path."""
    with atomic_path(path, overwrite=overwrite) as tmp:
        tmp.write_text(text)
    return Path(path)
