"""LeRobot env plugin: ``lerobot-eval --env.type=csdw --env.task=CableInsertion-v0
--env.discover_packages_path=csdw_core.sim``.

LeRobot's plugin loader imports every submodule of ``csdw_core.sim``, which
registers :class:`CsdwEnvConfig` under the choice name ``csdw``; it builds the
env through ``gym.make("gym_csdw/<task>")`` (registered in
``csdw_core/sim/__init__.py`` beside ``csdw/<task>``).
"""

from __future__ import annotations

from dataclasses import dataclass, field

from lerobot.configs import FeatureType, PolicyFeature
from lerobot.envs.configs import EnvConfig
from lerobot.utils.constants import ACTION, OBS_ENV_STATE, OBS_IMAGES, OBS_STATE

from csdw_core.sim import resolve_task
from csdw_core.sim.config import COMMAND_HZ
from csdw_core.sim.env import task_objects


@EnvConfig.register_subclass("csdw")
@dataclass
class CsdwEnvConfig(EnvConfig):
    """The CSDW MuJoCo benchmark as a LeRobot env (``--env.type=csdw``)."""

    task: str | None = "CableInsertion-v0"
    fps: int = COMMAND_HZ
    episode_length: int = 1200
    obs_type: str = "state"
    render_mode: str = "rgb_array"
    observation_height: int = 240
    observation_width: int = 320
    features: dict[str, PolicyFeature] = field(
        default_factory=lambda: {ACTION: PolicyFeature(type=FeatureType.ACTION, shape=(14,))}
    )
    features_map: dict[str, str] = field(
        default_factory=lambda: {
            ACTION: ACTION,
            "agent_pos": OBS_STATE,
            "environment_state": OBS_ENV_STATE,
            "pixels/top": f"{OBS_IMAGES}.top",
        }
    )

    def __post_init__(self) -> None:
        short = resolve_task(self.task or "CableInsertion-v0")
        if self.obs_type not in ("state", "pixels_agent_pos"):
            raise ValueError(
                f"obs_type must be 'state' or 'pixels_agent_pos', got {self.obs_type!r}"
            )
        self.features["agent_pos"] = PolicyFeature(type=FeatureType.STATE, shape=(14,))
        self.features["environment_state"] = PolicyFeature(
            type=FeatureType.ENV, shape=(7 * len(task_objects(short)),)
        )
        if self.obs_type == "pixels_agent_pos":
            self.features["pixels/top"] = PolicyFeature(
                type=FeatureType.VISUAL, shape=(self.observation_height, self.observation_width, 3)
            )

    @property
    def package_name(self) -> str:
        return "csdw_core.sim"

    @property
    def gym_id(self) -> str:
        return f"gym_csdw/{self.task}"

    @property
    def gym_kwargs(self) -> dict:
        return {
            "obs_type": self.obs_type,
            "render_mode": self.render_mode,
            "image_size": (self.observation_height, self.observation_width),
            "max_episode_steps": self.episode_length,
        }
