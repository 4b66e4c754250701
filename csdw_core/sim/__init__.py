"""MuJoCo benchmark of the paper's three tasks (DESIGN.md section 5).

Importing this package registers the Gymnasium envs of every built-in task
(``csdw/CableInsertion-v0``, ``csdw/ConnectorMating-v0``, ``csdw/PackageTransfer-v0``,
``csdw_core.constants.GYM_IDS``) and the ``gym_csdw/<EnvName>`` ids lerobot-eval
builds. Each task is a folder of ``csdw_core/sim/tasks/`` (see that package);
:func:`register_task_folder` adds one from anywhere at run time.

Public API:

* :func:`make_env` ``(task, config=None, **kw) -> gym.Env``
* :func:`csdw_core.sim.teleop.run_demo` ``(task, seed, config=None) -> Demo``
* :func:`replay` ``(task, seed, actions, config=None) -> dict[str, bool]``
* :func:`state_as_action` ``(demo, lags=None) -> (T, 14)`` State-as-Action targets
* :func:`csdw_core.sim.recorder.record_episodes` ``(task, seeds, out, config=None) -> [Path]``
"""

from __future__ import annotations

from csdw_core.errors import ConfigError
from csdw_core.sim.config import SimConfig
from csdw_core.sim.env import CHANNELS, TASK_TEXT, CsdwSimEnv
from csdw_core.sim.registry import register_gym, register_task_folder, registered, task_meta
from csdw_core.sim.replay import replay, response_lags, state_as_action
from csdw_core.sim_registry import BUILTIN_TASKS

for _meta in BUILTIN_TASKS:
    register_gym(_meta)


def resolve_task(task: str) -> str:
    """A short task name from a short name, a gym id or an env name (``CableInsertion-v0``)."""
    names = registered()
    if task in names:
        return task
    by_env_name = {task_meta(t).env_name: t for t in names}
    name = task.split("/", 1)[-1]
    if name in by_env_name:
        return by_env_name[name]
    raise ConfigError(
        f"unknown task {task!r}; expected one of {names} or {sorted(by_env_name)}", field="task"
    )


def make_env(task: str, config: SimConfig | None = None, **kw) -> CsdwSimEnv:
    """Build the env of ``task`` (short name, gym id or env name).

    Keyword arguments go to :class:`csdw_core.sim.env.CsdwSimEnv` (``obs_type``,
    ``render_mode``, ``terminate_on_success``, ``image_size``).
    """
    return CsdwSimEnv(task=resolve_task(task), config=config, **kw)


__all__ = [
    "CHANNELS",
    "TASK_TEXT",
    "CsdwSimEnv",
    "SimConfig",
    "make_env",
    "register_task_folder",
    "replay",
    "resolve_task",
    "response_lags",
    "state_as_action",
]
