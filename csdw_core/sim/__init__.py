"""MuJoCo benchmark of the paper's three tasks (DESIGN.md section 5).

Importing this package registers the Gymnasium envs ``csdw/CableInsertion-v0``,
``csdw/ConnectorMating-v0`` and ``csdw/PackageTransfer-v0``
(``csdw_core.constants.GYM_IDS``).

Public API:

* :func:`make_env` ``(task, config=None, **kw) -> gym.Env``
* :func:`csdw_core.sim.teleop.run_demo` ``(task, seed, config=None) -> Demo``
* :func:`replay` ``(task, seed, actions, config=None) -> dict[str, bool]``
* :func:`state_as_action` ``(demo, lags=None) -> (T, 14)`` State-as-Action targets
* :func:`csdw_core.sim.recorder.record_episodes` ``(task, seeds, out, config=None) -> [Path]``
"""

from __future__ import annotations

import gymnasium as gym

from csdw_core.constants import GYM_IDS, TASKS
from csdw_core.errors import ConfigError
from csdw_core.sim.config import SimConfig
from csdw_core.sim.env import CHANNELS, TASK_TEXT, CsdwSimEnv
from csdw_core.sim.replay import replay, response_lags, state_as_action

for _task, _gym_id in GYM_IDS.items():
    if _gym_id not in gym.registry:
        gym.register(
            id=_gym_id,
            entry_point="csdw_core.sim.env:CsdwSimEnv",
            kwargs={"task": _task},
            disable_env_checker=True,
        )
    # the id lerobot-eval builds from --env.type=csdw --env.task=<Name>-v0
    _lerobot_id = "gym_csdw/" + _gym_id.split("/", 1)[1]
    if _lerobot_id not in gym.registry:
        gym.register(
            id=_lerobot_id,
            entry_point="csdw_core.sim.env:CsdwSimEnv",
            kwargs={"task": _task},
            disable_env_checker=True,
        )

_BY_ENV_NAME = {gid.split("/", 1)[1]: t for t, gid in GYM_IDS.items()}


def resolve_task(task: str) -> str:
    """A short task name from a short name, a gym id or an env name (``CableInsertion-v0``)."""
    if task in TASKS:
        return task
    name = task.split("/", 1)[-1]
    if name in _BY_ENV_NAME:
        return _BY_ENV_NAME[name]
    raise ConfigError(
        f"unknown task {task!r}; expected one of {TASKS} or {sorted(_BY_ENV_NAME)}", field="task"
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
    "replay",
    "resolve_task",
    "response_lags",
    "state_as_action",
]
