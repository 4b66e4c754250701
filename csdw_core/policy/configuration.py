"""Configs of the flow-matching policy and its trainer (one config per stage).

Every hyperparameter here is shared by the four supervision settings: the
setting only decides which targets (and weights) the :class:`TrainingSet`
serves, never the model size, the budget or the optimiser.
"""

from __future__ import annotations

from typing import Literal

from pydantic import BaseModel, ConfigDict, Field, model_validator


class PolicyConfig(BaseModel):
    """The flow-matching action-chunk policy (paper sec. 4.4, at a CPU-trainable size)."""

    model_config = ConfigDict(extra="forbid", use_attribute_docstrings=True, frozen=True)

    chunk_size: int = Field(20, ge=1, le=256)
    """H: number of future joint targets predicted per observation (frames, 30 fps)."""
    n_action_steps: int = Field(10, ge=1)
    """Receding horizon: how many of the H predicted targets are executed before re-planning."""
    hidden_dim: int = Field(256, ge=8)
    """Width of every hidden layer of the velocity-field MLP."""
    num_layers: int = Field(3, ge=1, le=12)
    """Number of hidden layers of the velocity-field MLP."""
    time_embed_dim: int = Field(32, ge=2)
    """Size of the sinusoidal embedding of the flow time tau in [0, 1] (even)."""
    flow_steps: int = Field(10, ge=1, le=1000)
    """Euler integration steps from noise (tau = 0) to action (tau = 1) at inference."""
    noise_scale: float = Field(1.0, ge=0, le=1)
    """Scale of the initial noise ``A0`` at inference (1: the source the flow was trained
    from; 0: start every chunk from the origin, a deterministic chunk per observation).
    Training always draws unit noise."""
    parameterization: Literal["velocity", "sample"] = "sample"
    """What the MLP outputs. ``velocity``: ``v_theta`` directly. ``sample``: the clean chunk
    ``A1_hat``, and ``v_theta = (A1_hat - A_tau) / max(1 - tau, tau_eps)`` (the exact form of the
    optimal rectified-flow velocity). The loss is the velocity error either way; ``sample``
    spares the MLP from carrying the ``H*D``-dimensional noise through its hidden layers,
    which a velocity MLP narrower than ``H*D`` cannot do (its chunks stay noisy)."""
    tau_eps: float = Field(0.05, gt=0, lt=1)
    """Floor on ``1 - tau`` in the ``sample`` parameterization (bounds the velocity near tau = 1)."""
    state_delta: bool = False
    """Also condition on ``observation.state_delta``: the measured joint positions' change since
    the previous frame (zero on an episode's first frame), i.e. the joint velocity times 1/30 s.
    Without it one observation cannot tell a moving arm from a resting one, nor a blocked push
    from free motion; at inference the controller keeps the previous observation."""
    use_env_state: bool = True
    """Condition on ``observation.environment_state`` (object poses) when the dataset has it."""
    image_keys: tuple[str, ...] = ()
    """Camera features (``observation.images.<cam>``) encoded by the small CNN; empty = none."""
    image_size: int = Field(64, ge=16, le=512)
    """Images are resized to (image_size, image_size) before the CNN."""
    image_feature_dim: int = Field(64, ge=4)
    """Output size of the image encoder per camera."""
    std_floor: float = Field(1e-3, gt=0)
    """Lower bound on a normalisation std, so constant coordinates do not blow up."""

    @model_validator(mode="after")
    def _check(self) -> PolicyConfig:
        if self.n_action_steps > self.chunk_size:
            raise ValueError(
                f"n_action_steps ({self.n_action_steps}) must be <= chunk_size ({self.chunk_size})"
            )
        if self.time_embed_dim % 2:
            raise ValueError(f"time_embed_dim must be even, got {self.time_embed_dim}")
        return self


class TrainConfig(BaseModel):
    """The trainer: optimiser, budget, seeding, device, checkpoints (shared by all settings)."""

    model_config = ConfigDict(extra="forbid", use_attribute_docstrings=True, frozen=True)

    policy: PolicyConfig = PolicyConfig()
    """The policy architecture (see :class:`PolicyConfig`)."""
    steps: int = Field(3000, ge=1)
    """Number of optimiser steps (the training budget; never tuned per setting)."""
    batch_size: int = Field(64, ge=1)
    """B: observations per batch (each with H chunk targets)."""
    lr: float = Field(1e-3, gt=0, le=1.0)
    """Peak learning rate of AdamW."""
    weight_decay: float = Field(1e-4, ge=0)
    """AdamW weight decay."""
    warmup_steps: int = Field(100, ge=0)
    """Linear learning-rate warm-up steps."""
    lr_schedule: Literal["constant", "cosine"] = "cosine"
    """After warm-up: keep the peak rate, or decay it by a cosine to ``lr * lr_min_ratio``."""
    lr_min_ratio: float = Field(0.1, ge=0, le=1)
    """Final learning rate of the cosine schedule as a fraction of ``lr``."""
    grad_clip_norm: float = Field(1.0, ge=0)
    """Clip the gradient's global norm to this value (0 = no clipping)."""
    seed: int = Field(0, ge=0)
    """Seed of parameter init, batch sampling, flow noise and flow time (same for every setting)."""
    device: Literal["auto", "cpu", "cuda"] = "auto"
    """Where to train: 'auto' = CUDA when available, else CPU."""
    bf16: bool = True
    """Use bfloat16 autocast on CUDA (ignored on CPU, which trains in float32)."""
    deterministic: bool = True
    """Call torch.use_deterministic_algorithms (bit-identical CPU reruns with the same seed)."""
    num_threads: int | None = Field(None, ge=1)
    """torch intra-op CPU threads (None = csdw_core.threads' policy: one per process when a
    worker has <= 2 cores, else its share; $CSDW_TORCH_THREADS overrides)."""
    checkpoint_every: int = Field(500, ge=1)
    """Save a resumable checkpoint every this many steps (and at the end)."""
    keep_checkpoints: int = Field(2, ge=1)
    """How many of the most recent checkpoints to keep on disk."""
    log_every: int = Field(10, ge=1)
    """Emit metrics through the callback (and the loss curve) every this many steps."""
    train_episodes: tuple[int, ...] | None = None
    """Episode indices of the training split (None = every episode); normalisation uses these only."""
