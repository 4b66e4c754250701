"""Feature keys and names shared by every stage (LeRobot conventions)."""

from csdw_core.sim_registry import BUILTIN_TASKS as _SIM_TASKS  # stdlib only: no mujoco

OBS_STATE = "observation.state"
"""Measured joint positions (the robot's response)."""
OBS_ENV_STATE = "observation.environment_state"
"""Object poses or other non-robot state."""
OBS_IMAGES_PREFIX = "observation.images."
ACTION = "action"
"""Recorded operator commands (LeRobot's ``action`` key)."""

ACTION_COMMAND = "action.command"
ACTION_STATE = "action.state"
ACTION_HYBRID = "action.hybrid"
HYBRID_MASK = "hybrid_mask"

INDEX = "index"
EPISODE_INDEX = "episode_index"
FRAME_INDEX = "frame_index"
TIMESTAMP = "timestamp"

SETTINGS = ("state", "command", "hybrid", "csdw")
"""The four supervision settings of the paper, in Table 1 order."""

WEIGHT_COLUMNS = ("X", "E", "r", "C_r", "C_l", "C_e", "score", "weight")
"""Per-frame columns of ``weights.parquet`` besides the keys and ``hybrid``."""

GT_PHASE = "gt_phase"
"""Simulator ground-truth interaction phase per frame (evaluation only; never used for weights)."""

PHASES = ("free", "grasping", "holding", "constrained_contact", "released")
"""Phase codes: ``gt_phase == i`` means ``PHASES[i]``."""
PHASE_CONSTRAINED = PHASES.index("constrained_contact")

TASKS = tuple(t.name for t in _SIM_TASKS)
"""The benchmark's tasks, in Table 1 order (``csdw_core/sim/tasks/registry.toml``)."""
GYM_IDS = {t.name: t.gym_id for t in _SIM_TASKS}
"""Gymnasium id of each task (its folder's ``task.toml``)."""
TASK_STAGES = {t.name: t.stages for t in _SIM_TASKS}
"""Success stages of each task, in order; the last one is success."""
