"""LeRobot config of the CSDW flow-matching policy (``--policy.type=csdw_flow``).

The architecture fields mirror :class:`csdw_core.policy.configuration.PolicyConfig`
(defaults read from it, validation done by it in :meth:`CsdwFlowConfig.policy_config`);
the training fields mirror :class:`~csdw_core.policy.configuration.TrainConfig` so that
``lerobot-train`` uses the project's optimiser and schedule. The camera list is not a
field: it is every ``VISUAL`` input feature (``observation.images.<cam>``) of the
dataset or env the policy is built for.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from lerobot.configs import FeatureType, NormalizationMode, PreTrainedConfig
from lerobot.optim.optimizers import AdamWConfig
from lerobot.optim.schedulers import CosineDecayWithWarmupSchedulerConfig
from pydantic import ValidationError

from csdw_core.policy.configuration import PolicyConfig, TrainConfig

STATE_DELTA = "observation.state_delta"
"""The derived input of a ``state_delta`` policy (csdw_core.policy.modeling.OBS_STATE_DELTA)."""

_P = PolicyConfig.model_fields
_T = TrainConfig.model_fields


def _default(fields, name):
    return fields[name].default


@PreTrainedConfig.register_subclass("csdw_flow")
@dataclass
class CsdwFlowConfig(PreTrainedConfig):
    """The flow-matching action-chunk policy of the CSDW paper as a LeRobot policy.

    Inputs: ``observation.state`` (required), ``observation.environment_state`` (used when
    present and ``use_env_state``), ``observation.images.<cam>`` (each encoded by the small
    CNN). Output: ``action`` chunks ``(B, chunk_size, D)``.
    """

    n_obs_steps: int = 1
    """Observation frames per prediction (only 1 is supported)."""
    chunk_size: int = _default(_P, "chunk_size")
    """H: future joint targets predicted per observation."""
    n_action_steps: int = _default(_P, "n_action_steps")
    """Receding horizon: targets executed before re-planning."""
    hidden_dim: int = _default(_P, "hidden_dim")
    """Width of every hidden layer of the velocity-field MLP."""
    num_layers: int = _default(_P, "num_layers")
    """Number of hidden layers of the velocity-field MLP."""
    time_embed_dim: int = _default(_P, "time_embed_dim")
    """Size of the sinusoidal flow-time embedding (even)."""
    flow_steps: int = _default(_P, "flow_steps")
    """Euler integration steps from noise to action at inference."""
    noise_scale: float = _default(_P, "noise_scale")
    """Scale of the initial noise at inference (1: the trained source)."""
    parameterization: str = _default(_P, "parameterization")
    """MLP output: ``sample`` (the clean chunk) or ``velocity``."""
    tau_eps: float = _default(_P, "tau_eps")
    """Floor on ``1 - tau`` in the ``sample`` parameterization."""
    state_delta: bool = _default(_P, "state_delta")
    """Condition on ``observation.state_delta`` (the change of ``observation.state`` since the
    previous frame), an input feature the caller supplies: a policy exported from a
    ``csdw`` run that used it (LeRobot datasets do not carry it)."""
    use_env_state: bool = _default(_P, "use_env_state")
    """Condition on ``observation.environment_state`` when it is an input feature."""
    image_size: int = _default(_P, "image_size")
    """Camera frames are resized to (image_size, image_size) before the CNN."""
    image_feature_dim: int = _default(_P, "image_feature_dim")
    """Output size of the image encoder per camera."""
    std_floor: float = _default(_P, "std_floor")
    """Lower bound on a normalisation std (applied to the processor's statistics)."""
    temporal_ensemble_coeff: float | None = None
    """Execution at ``select_action``: None = the receding horizon (``n_action_steps`` targets
    per chunk); a coefficient = ACT's temporal ensembling (a chunk per call, overlapping
    targets averaged with weights ``exp(-coeff * i)``, oldest first;
    :mod:`csdw_core.execution`). The exporter sets the run's evaluation value."""

    normalization_mapping: dict[str, NormalizationMode] = field(
        default_factory=lambda: {
            "VISUAL": NormalizationMode.IDENTITY,
            "STATE": NormalizationMode.MEAN_STD,
            "ENV": NormalizationMode.MEAN_STD,
            "ACTION": NormalizationMode.MEAN_STD,
        }
    )
    """Per feature type: mean/std for vectors; images stay in [0, 1] (the CNN maps them to [-1, 1])."""

    optimizer_lr: float = _default(_T, "lr")
    """Peak AdamW learning rate."""
    optimizer_weight_decay: float = _default(_T, "weight_decay")
    """AdamW weight decay."""
    optimizer_grad_clip_norm: float = _default(_T, "grad_clip_norm")
    """Gradient global-norm clip (lerobot-train applies it)."""
    scheduler_warmup_steps: int = _default(_T, "warmup_steps")
    """Linear warm-up steps of the cosine schedule."""
    scheduler_decay_steps: int = _default(_T, "steps")
    """Cosine decay steps (lerobot rescales them to a shorter ``--steps``)."""
    scheduler_min_ratio: float = _default(_T, "lr_min_ratio")
    """Final learning rate as a fraction of the peak."""

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.n_obs_steps != 1:
            raise ValueError(f"n_obs_steps: only 1 is supported, got {self.n_obs_steps}")
        c = self.temporal_ensemble_coeff
        if c is not None and not (isinstance(c, int | float) and math.isfinite(c) and c >= 0):
            raise ValueError(f"temporal_ensemble_coeff must be None or finite and >= 0, got {c!r}")
        self.policy_config()  # validate the architecture fields now

    def policy_config(self) -> PolicyConfig:
        """The project's :class:`PolicyConfig` of this LeRobot config (validated by pydantic)."""
        values = {name: getattr(self, name) for name in _P if name != "image_keys"}
        values["image_keys"] = tuple(self.image_features)
        try:
            return PolicyConfig(**values)
        except ValidationError as exc:
            err = exc.errors()[0]
            loc = ".".join(str(p) for p in err["loc"]) or "config"
            raise ValueError(f"csdw_flow config field {loc}: {err['msg']}") from exc

    @classmethod
    def from_policy_config(cls, config: PolicyConfig, **kwargs) -> CsdwFlowConfig:
        """A LeRobot config with the architecture of a project :class:`PolicyConfig`."""
        values = {name: getattr(config, name) for name in _P if name != "image_keys"}
        return cls(**values, **kwargs)

    def get_optimizer_preset(self) -> AdamWConfig:
        return AdamWConfig(
            lr=self.optimizer_lr,
            weight_decay=self.optimizer_weight_decay,
            grad_clip_norm=self.optimizer_grad_clip_norm,
        )

    def get_scheduler_preset(self) -> CosineDecayWithWarmupSchedulerConfig:
        return CosineDecayWithWarmupSchedulerConfig(
            num_warmup_steps=self.scheduler_warmup_steps,
            num_decay_steps=self.scheduler_decay_steps,
            peak_lr=self.optimizer_lr,
            decay_lr=self.optimizer_lr * self.scheduler_min_ratio,
        )

    def validate_features(self) -> None:
        if self.robot_state_feature is None:
            raise ValueError("csdw_flow needs an observation.state input feature")
        if self.action_feature is None:
            raise ValueError("csdw_flow needs an action output feature")
        if self.state_delta and STATE_DELTA not in self.input_features:
            raise ValueError(
                f"csdw_flow with state_delta needs an {STATE_DELTA} input feature "
                "(the change of observation.state since the previous frame)"
            )
        for key, ft in self.image_features.items():
            if ft.type is not FeatureType.VISUAL or len(ft.shape) != 3 or ft.shape[0] != 3:
                raise ValueError(f"image feature {key} must be (3, h, w), got {ft.shape}")

    @property
    def observation_delta_indices(self) -> None:
        return None

    @property
    def action_delta_indices(self) -> list[int]:
        return list(range(self.chunk_size))

    @property
    def reward_delta_indices(self) -> None:
        return None
