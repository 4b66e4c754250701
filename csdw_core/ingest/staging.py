"""Where an ingest writes before its dataset appears: :func:`csdw_core.io.atomic.atomic_dir`.

``csdw ingest`` builds the dataset in a staging directory beside ``--out``
(``.<out>.csdw-<host>-<pid>-<random>.tmp``) and moves it into place only when it
is complete. The mechanism is the one every csdw output uses
(:mod:`csdw_core.io.atomic`): the next write into the same ``--out`` removes the
staging of dead processes and puts back an old dataset stranded by a kill; an
overwrite swaps old and new in one ``renameat2(RENAME_EXCHANGE)`` (two renames
where the kernel lacks it); ``--overwrite`` replaces only a dataset an ingest
made (``meta/csdw_ingest.json``). This module adds what is ingest's own:

* staging directories of other or older writers (another host, an older csdw)
  are reported, never removed;
* **SIGTERM** raises ``SystemExit(143)`` while the ingest runs, so the staging
  directory is removed like on any other failure;
* **OS errors** (``ENOSPC``, read-only ``--out``) become an ``IngestError``
  naming ``--out`` and the OS's own message.
"""

from __future__ import annotations

import contextlib
import signal
import sys
import threading
from collections.abc import Iterator
from pathlib import Path

from csdw_core.errors import IngestError, OutputWriteError
from csdw_core.io import atomic

DATASET_KIND = "lerobot-dataset"
"""Output kind of an ingested dataset (recognised by its ``meta/csdw_ingest.json``)."""


def staging_dirs(out: Path) -> list[Path]:
    """Every staging directory of ``out`` (``.<name>.*.tmp`` beside it)."""
    return sorted(p for p in out.parent.glob(f".{out.name}.*.tmp") if p.is_dir())


def clean_stale(out: Path) -> tuple[list[Path], list[Path]]:
    """Remove the staging of dead ingests into ``out``; list the others' that are not ours.

    Returns:
        ``(removed, unknown)``: staging directories removed (dead writers of this
        host; an old dataset stranded in one is moved back to ``out`` first) and
        those left alone because no live writer of this host owns them by name
        (another host, an older version).
    """
    removed = atomic.clean_stale_staging(out)
    unknown = [p for p in staging_dirs(out) if not atomic.is_staging_of_this_host(p, out)]
    return removed, unknown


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
        with (
            _sigterm_exits(),
            atomic.atomic_dir(out, overwrite=overwrite, kind=DATASET_KIND, mark=False) as tmp,
        ):
            yield tmp
    except OutputWriteError as exc:
        raise IngestError(
            f"cannot write the dataset: {exc.message}", file=out, field="--out"
        ) from exc
    except OSError as exc:
        raise IngestError(
            f"cannot write the dataset: {exc.strerror or exc}"
            + (f" ({exc.filename})" if exc.filename else ""),
            file=out,
            field="--out",
        ) from exc
