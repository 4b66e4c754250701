"""The lightweight registry of the simulator's tasks: names, gym ids, stages, text, time limits.

``csdw_core/sim/tasks/registry.toml`` lists the task folders (one line per task,
in Table 1 order); each folder's ``task.toml`` holds the task's metadata. This
module reads them with the standard library only (no MuJoCo, no Gymnasium), so
:mod:`csdw_core.constants` derives ``TASKS``, ``GYM_IDS`` and ``TASK_STAGES``
from it cheaply; :mod:`csdw_core.sim.registry` adds the physics of each folder
(``task.py``, ``scene.xml``, ``script.py``).

``task.toml`` fields::

    gym_id = "csdw/CableInsertion-v0"       # csdw/<EnvName>-v<N>
    stages = ["alignment", "full_insertion"]  # success stages, in order; the last is success
    text = "pick up the cable plug ..."     # LeRobot's task text
    time_limit_s = 40.0                      # default episode time limit (s)
"""

from __future__ import annotations

import math
import re
import tomllib
from dataclasses import dataclass
from pathlib import Path

from csdw_core.errors import ConfigError

TASKS_DIR = Path(__file__).parent / "sim" / "tasks"
"""Where the built-in task folders live."""
REGISTRY_FILE = TASKS_DIR / "registry.toml"
"""The list of built-in task folders."""

_NAME = re.compile(r"^[a-z][a-z0-9_]*$")
_GYM_ID = re.compile(r"^csdw/[A-Z][A-Za-z0-9]*-v[0-9]+$")


@dataclass(frozen=True)
class TaskMeta:
    """The metadata of one sim task (its folder's ``task.toml``).

    Attributes:
        name: the short task name (the folder's name).
        folder: the task folder (``task.toml``, ``scene.xml``, ``task.py``, ``script.py``).
        gym_id: the Gymnasium id ``csdw/<EnvName>-v<N>``.
        stages: the task's success stages in order; the last one is success.
        text: the task text (LeRobot's ``task``).
        time_limit_s: the default episode time limit (s).
    """

    name: str
    folder: Path
    gym_id: str
    stages: tuple[str, ...]
    text: str
    time_limit_s: float

    @property
    def env_name(self) -> str:
        """The gym id without its namespace (``CableInsertion-v0``)."""
        return self.gym_id.split("/", 1)[1]

    @property
    def lerobot_id(self) -> str:
        """The id lerobot-eval builds from ``--env.type=csdw --env.task=<EnvName>``."""
        return "gym_csdw/" + self.env_name


def _toml(path: Path) -> dict:
    try:
        with open(path, "rb") as f:
            return tomllib.load(f)
    except FileNotFoundError as exc:
        raise ConfigError("task file not found", file=path) from exc
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"invalid TOML: {exc}", file=path) from exc


def read_task_meta(folder: str | Path) -> TaskMeta:
    """Read and validate ``<folder>/task.toml``; the folder's name is the task name."""
    folder = Path(folder)
    path = folder / "task.toml"
    raw = _toml(path)
    name = folder.name
    if not _NAME.match(name):
        raise ConfigError(
            f"task folder name {name!r} must be lower_snake_case", file=folder, field="name"
        )
    known = {"gym_id", "stages", "text", "time_limit_s"}
    unknown = sorted(set(raw) - known)
    missing = sorted(known - set(raw))
    if unknown or missing:
        raise ConfigError(f"unknown keys {unknown}, missing keys {missing}", file=path)
    gym_id = raw["gym_id"]
    if not (isinstance(gym_id, str) and _GYM_ID.match(gym_id)):
        raise ConfigError(
            f"gym_id must look like 'csdw/EnvName-v0', got {gym_id!r}", file=path, field="gym_id"
        )
    stages = raw["stages"]
    if (
        not isinstance(stages, list)
        or not stages
        or not all(isinstance(s, str) and _NAME.match(s) for s in stages)
        or len(set(stages)) != len(stages)
    ):
        raise ConfigError(
            f"stages must be a non-empty list of distinct snake_case names, got {stages!r}",
            file=path,
            field="stages",
        )
    text = raw["text"]
    if not (isinstance(text, str) and text.strip()):
        raise ConfigError("text must be a non-empty string", file=path, field="text")
    limit = raw["time_limit_s"]
    if isinstance(limit, bool) or not isinstance(limit, int | float):
        raise ConfigError(f"time_limit_s must be a number, got {limit!r}", file=path)
    if not (math.isfinite(limit) and limit > 1):
        raise ConfigError(
            f"time_limit_s must be finite and > 1 s, got {limit}", file=path, field="time_limit_s"
        )
    return TaskMeta(name, folder, gym_id, tuple(stages), text, float(limit))


def read_registry(path: str | Path = REGISTRY_FILE) -> tuple[TaskMeta, ...]:
    """The built-in tasks listed in ``registry.toml`` (``tasks = [folder, ...]``), in order."""
    path = Path(path)
    raw = _toml(path)
    names = raw.get("tasks")
    if set(raw) != {"tasks"} or not isinstance(names, list) or not names:
        raise ConfigError("registry needs exactly one key: tasks = [folder, ...]", file=path)
    if len(set(map(str, names))) != len(names):
        raise ConfigError(f"duplicate task folders in {names}", file=path, field="tasks")
    metas = []
    for name in names:
        if not (isinstance(name, str) and _NAME.match(name)):
            raise ConfigError(f"bad task folder name {name!r}", file=path, field="tasks")
        metas.append(read_task_meta(path.parent / name))
    ids = [m.gym_id for m in metas]
    if len(set(ids)) != len(ids):
        raise ConfigError(f"duplicate gym ids {ids}", file=path, field="gym_id")
    return tuple(metas)


BUILTIN_TASKS: tuple[TaskMeta, ...] = read_registry()
"""The built-in tasks, in Table 1 order."""


_REGISTERED: dict[str, TaskMeta] = {m.name: m for m in BUILTIN_TASKS}


def registered() -> dict[str, TaskMeta]:
    """The registered tasks by name: the built-in ones in order, then those added at run time."""
    return dict(_REGISTERED)


def register_meta(meta: TaskMeta) -> None:
    """Add a task's metadata (``csdw_core.sim.registry.register_task_folder`` does it)."""
    if meta.name in _REGISTERED:
        raise ConfigError(f"task {meta.name!r} is already registered", file=meta.folder)
    if any(m.gym_id == meta.gym_id for m in _REGISTERED.values()):
        raise ConfigError(f"gym id {meta.gym_id} is taken", file=meta.folder, field="gym_id")
    _REGISTERED[meta.name] = meta


def unregister_meta(name: str) -> None:
    """Remove a task added at run time (built-in tasks stay)."""
    if name in {m.name for m in BUILTIN_TASKS}:
        raise ConfigError(f"task {name!r} is built in and cannot be removed", field="task")
    _REGISTERED.pop(name, None)
