"""Typed errors for bad input.

Every error a user can cause derives from :class:`CsdwError` and names where the
problem is: the file, the episode and the field (any of them may be unknown).
The CLI turns a ``CsdwError`` into a one-paragraph message and exit code 2.
"""

from __future__ import annotations

from pathlib import Path


class CsdwError(Exception):
    """Base class for input errors the user can fix.

    Args:
        message: what is wrong and, where it helps, what to do about it.
        file: the file or directory the problem was found in.
        episode: the episode index (or name) concerned.
        field: the feature, topic, config field or column concerned.
    """

    exit_code = 2

    def __init__(
        self,
        message: str,
        *,
        file: str | Path | None = None,
        episode: int | str | None = None,
        field: str | None = None,
    ) -> None:
        self.message = message
        self.file = None if file is None else str(file)
        self.episode = episode
        self.field = field
        super().__init__(self.__str__())

    def location(self) -> str:
        parts = []
        if self.file is not None:
            parts.append(f"file={self.file}")
        if self.episode is not None:
            parts.append(f"episode={self.episode}")
        if self.field is not None:
            parts.append(f"field={self.field}")
        return ", ".join(parts)

    def __str__(self) -> str:
        loc = self.location()
        return f"{self.message} [{loc}]" if loc else self.message


class ConfigError(CsdwError):
    """A config file or value is invalid (unknown key, out-of-range value, bad YAML)."""


class DatasetError(CsdwError):
    """A dataset is missing, malformed, or holds values the pipeline cannot use."""


class ChannelMapError(CsdwError):
    """Commands and states cannot be paired, or a channel map does not fit the features."""


class IngestError(CsdwError):
    """A raw log (MCAP) cannot be turned into episodes."""


class OutputExistsError(CsdwError):
    """An output already exists and overwriting it was not asked for."""


class OutputWriteError(CsdwError):
    """An output cannot be written: read-only or full file system, a parent that is a file,
    no permission. Names the output and the operating system's reason."""


class InterruptedRun(BaseException):
    """Raised by the CLI's SIGTERM handler so that staging is cleaned up as on Ctrl-C.

    A ``BaseException`` (like ``KeyboardInterrupt``) so that no ``except Exception``
    of a command or a library swallows it.
    """

    exit_code = 143
