"""The task registry: each sim task is one folder, loaded by name.

A task folder holds ``task.toml`` (metadata: gym id, stages, text, time
limit; read without MuJoCo by :mod:`csdw_core.sim_registry`), ``scene.xml``
(its MJCF, merged into ``csdw_core/sim/arena.xml``), ``task.py`` (a
:class:`~csdw_core.sim.task_base.SimTask` subclass named ``Task``) and
``script.py`` (the scripted operator, a generator function ``script(op)``).
Built-in tasks are listed in ``registry.toml``; :func:`register_task_folder`
adds a folder from anywhere at run time (tests, experiments).

Adding a task ``my_task``:

1. ``tasks/my_task/task.toml``: ``gym_id = "csdw/MyTask-v0"``, ``stages``, ``text``,
   ``time_limit_s``.
2. ``tasks/my_task/scene.xml``: ``<mujoco model="csdw_my_task">`` with the task's
   ``worldbody`` bodies (free bodies get a free joint of their name; each graspable
   gets sites ``<name>_grasp_left`` / ``_right``), ``equality`` and ``actuator``
   children. Hand welds are added for the graspables; collision bits as in arena.xml.
3. ``tasks/my_task/task.py``: ``class Task(SimTask)`` with ``objects``,
   ``grasp_widths``, ``configure_scene`` (config knobs on the MjSpec), ``reset``
   (``env.place_free_body``), ``update_stages`` and, if it has an engagement,
   ``on_sample`` / ``constrained`` (or subclass ``insertion.InsertionTask``).
4. ``tasks/my_task/script.py``: ``def script(op)``, a generator of
   :class:`csdw_core.sim.teleop.Operator` skills.
5. ``tasks/my_task/__init__.py`` (a docstring) and one line in ``registry.toml``.
   ``csdw_core.constants.TASKS`` / ``GYM_IDS`` / ``TASK_STAGES`` and the gym ids follow.
"""

from __future__ import annotations

import importlib
import importlib.machinery
import importlib.util
import sys
from collections.abc import Callable, Iterator, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

from csdw_core import sim_registry
from csdw_core.errors import ConfigError
from csdw_core.sim_registry import BUILTIN_TASKS, TASKS_DIR, TaskMeta, read_task_meta

TASKS_PACKAGE = "csdw_core.sim.tasks"
"""The package of the built-in task folders."""

if TYPE_CHECKING:
    from csdw_core.sim.task_base import SimTask

ScriptFn = Callable[..., Iterator[None]]
"""A task's scripted operator: ``script(op: csdw_core.sim.teleop.Operator)`` generator function."""


@dataclass(frozen=True)
class TaskEntry:
    """A loaded task: metadata, its :class:`SimTask` class and its operator script."""

    meta: TaskMeta
    task_cls: type[SimTask]
    script: ScriptFn

    def make(self) -> SimTask:
        """A fresh task instance (one per env)."""
        return self.task_cls(self.meta)


_LOADED: dict[str, TaskEntry] = {}

TASK_TEXT: dict[str, str] = {m.name: m.text for m in BUILTIN_TASKS}
"""The task text of each registered task (LeRobot's ``task``)."""


def registered() -> tuple[str, ...]:
    """Names of the registered tasks: the built-in ones in order, then those added at run time."""
    return tuple(sim_registry.registered())


def task_meta(name: str) -> TaskMeta:
    """The metadata of a registered task."""
    metas = sim_registry.registered()
    if name not in metas:
        raise ConfigError(f"unknown task {name!r}; expected one of {tuple(metas)}", field="task")
    return metas[name]


def _package_name(meta: TaskMeta) -> str:
    if meta.folder.resolve().parent == TASKS_DIR.resolve():
        return f"{TASKS_PACKAGE}.{meta.name}"
    return f"csdw_sim_task_{meta.name}"


def _import_folder(meta: TaskMeta) -> tuple[object, object]:
    """Import ``task.py`` and ``script.py`` of a folder (as a package, so they may import each other)."""
    pkg = _package_name(meta)
    if pkg not in sys.modules and not pkg.startswith(TASKS_PACKAGE + "."):
        spec = importlib.machinery.ModuleSpec(pkg, None, is_package=True)
        spec.submodule_search_locations = [str(meta.folder)]
        sys.modules[pkg] = importlib.util.module_from_spec(spec)
    mods = []
    for part in ("task", "script"):
        if not (meta.folder / f"{part}.py").is_file():
            raise ConfigError(f"task folder lacks {part}.py", file=meta.folder)
        mods.append(importlib.import_module(f"{pkg}.{part}"))
    return mods[0], mods[1]


def get_task(name: str) -> TaskEntry:
    """The loaded task ``name`` (imported on first use)."""
    if name in _LOADED:
        return _LOADED[name]
    meta = task_meta(name)
    from csdw_core.sim.task_base import SimTask

    task_mod, script_mod = _import_folder(meta)
    cls = getattr(task_mod, "Task", None)
    if not (isinstance(cls, type) and issubclass(cls, SimTask)):
        raise ConfigError("task.py must define class Task(SimTask)", file=meta.folder / "task.py")
    script = getattr(script_mod, "script", None)
    if not callable(script):
        raise ConfigError("script.py must define script(op)", file=meta.folder / "script.py")
    if not (meta.folder / "scene.xml").is_file():
        raise ConfigError("task folder lacks scene.xml", file=meta.folder)
    entry = _LOADED[name] = TaskEntry(meta, cls, script)
    return entry


def register_gym(meta: TaskMeta) -> None:
    """Register ``meta.gym_id`` and the id lerobot-eval builds (``gym_csdw/<EnvName>``)."""
    import gymnasium as gym

    for gym_id in (meta.gym_id, meta.lerobot_id):
        if gym_id not in gym.registry:
            gym.register(
                id=gym_id,
                entry_point="csdw_core.sim.env:CsdwSimEnv",
                kwargs={"task": meta.name},
                disable_env_checker=True,
            )


def register_task_folder(folder: str | Path) -> TaskEntry:
    """Register (and load) the task in ``folder``; its gym ids become available.

    Registering the same folder again returns its entry; another folder with a
    registered name or gym id is a :class:`ConfigError`.
    """
    meta = read_task_meta(folder)
    known = sim_registry.registered().get(meta.name)
    if known is not None and known.folder.resolve() == meta.folder.resolve():
        return get_task(meta.name)
    sim_registry.register_meta(meta)
    try:
        entry = get_task(meta.name)
    except Exception:
        sim_registry.unregister_meta(meta.name)
        _forget_modules(meta)
        raise
    TASK_TEXT[meta.name] = meta.text
    register_gym(meta)
    return entry


def unregister_task(name: str) -> None:
    """Remove a task added by :func:`register_task_folder` (its gym ids too); built-ins stay."""
    import gymnasium as gym

    meta = task_meta(name)
    sim_registry.unregister_meta(name)
    _LOADED.pop(name, None)
    TASK_TEXT.pop(name, None)
    for gym_id in (meta.gym_id, meta.lerobot_id):
        gym.registry.pop(gym_id, None)
    _forget_modules(meta)


def _forget_modules(meta: TaskMeta) -> None:
    pkg = _package_name(meta)
    for mod in [m for m in sys.modules if m == pkg or m.startswith(pkg + ".")]:
        del sys.modules[mod]


class _Scripts(Mapping):
    """Task name -> scripted operator, over the registry."""

    def __getitem__(self, name: str) -> ScriptFn:
        if name not in sim_registry.registered():
            raise KeyError(name)
        return get_task(name).script

    def __iter__(self) -> Iterator[str]:
        return iter(sim_registry.registered())

    def __len__(self) -> int:
        return len(sim_registry.registered())


SCRIPTS: Mapping[str, ScriptFn] = _Scripts()
"""The scripted operator of each registered task (``script(op)`` generator functions)."""
