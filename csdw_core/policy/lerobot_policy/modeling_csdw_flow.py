"""LeRobot policy wrapping :class:`csdw_core.policy.modeling.FlowMatchingPolicy`.

LeRobot keeps normalisation in the processors (``processor_csdw_flow.py``), so the
wrapped model gets identity statistics (mean 0, std 1) and sees normalised vectors;
images arrive as ``(B, 3, h, w)`` floats in [0, 1]. The loss is the project's:

``forward(batch)``
    eq. 7 with unit weights: ``sum(mask * l) / (B*H)`` (``l``: per-target flow error ``(B, H)``).
``forward(batch, reduction="none")``
    what ``lerobot-train`` asks for when a sample weighter is set. Per-target ``(B, H)``
    losses (0 on padding), which lerobot reduces to ``sum(w*l) / sum(w)``; or, when the
    batch carries ``action_weight`` (put there by the ``csdw_eq7`` weighter, see
    :mod:`csdw_core.policy.lerobot_weighter`), eq. 7 itself, already reduced to ``(1,)``.
"""

from __future__ import annotations

from collections import deque

import torch
from lerobot.policies.pretrained import PreTrainedPolicy
from torch import Tensor

from csdw_core.constants import ACTION, OBS_ENV_STATE, OBS_STATE
from csdw_core.policy.lerobot_policy.configuration_csdw_flow import CsdwFlowConfig
from csdw_core.policy.loss import weighted_flow_loss
from csdw_core.policy.modeling import (
    ACTION_IS_PAD,
    ACTION_WEIGHT,
    OBS_STATE_DELTA,
    FlowMatchingPolicy,
    NormStats,
)


def identity_stats(config: CsdwFlowConfig) -> NormStats:
    """Mean 0 / std 1 statistics of the config's vector features (the processors normalise)."""
    feats = {OBS_STATE: config.robot_state_feature, ACTION: config.action_feature}
    if config.env_state_feature is not None:
        feats[OBS_ENV_STATE] = config.env_state_feature
    if config.state_delta:
        feats[OBS_STATE_DELTA] = config.input_features[OBS_STATE_DELTA]
    return NormStats(
        {
            key: {"mean": [0.0] * int(ft.shape[0]), "std": [1.0] * int(ft.shape[0])}
            for key, ft in feats.items()
        }
    )


class CsdwFlowPolicy(PreTrainedPolicy):
    """``--policy.type=csdw_flow``: the project's flow-matching policy under LeRobot.

    Args:
        config: the LeRobot config (features set by ``make_policy`` from the dataset or env).
        **kwargs: ``dataset_stats`` / ``dataset_meta`` from ``make_policy`` (unused: the
            statistics live in the processors).
    """

    config_class = CsdwFlowConfig
    name = "csdw_flow"

    def __init__(self, config: CsdwFlowConfig, **kwargs) -> None:
        super().__init__(config)
        config.validate_features()
        self.config = config
        self.model = FlowMatchingPolicy(config.policy_config(), identity_stats(config))
        self._queue: deque[Tensor] = deque(maxlen=config.n_action_steps)
        self._chunks: deque[Tensor] = deque(maxlen=config.chunk_size)

    def get_optim_params(self) -> dict:
        return self.parameters()

    def reset(self) -> None:
        """Clear the queue of planned actions (call at every env reset)."""
        self._queue.clear()
        self._chunks.clear()

    @torch.no_grad()
    def predict_action_chunk(self, batch: dict[str, Tensor], **kwargs) -> Tensor:
        """Normalised action chunk ``(B, H, D)`` for a batch of (normalised) observations."""
        self.eval()
        return self.model.sample_actions(batch, generator=kwargs.get("generator"))

    @torch.no_grad()
    def select_action(self, batch: dict[str, Tensor], **kwargs) -> Tensor:
        """The next normalised action ``(B, D)``: the first ``n_action_steps`` of a chunk, then
        re-plan; with ``temporal_ensemble_coeff``, the weighted mean of the targets for this
        step of the last ``chunk_size`` chunks (one predicted per call, ACT's rule)."""
        coeff = self.config.temporal_ensemble_coeff
        if coeff is not None:
            self._chunks.append(self.predict_action_chunk(batch, **kwargs))
            n = len(self._chunks)
            # chunk j (0 = oldest) was predicted n-1-j calls ago: its target for now is n-1-j
            targets = torch.stack([c[:, n - 1 - j] for j, c in enumerate(self._chunks)])
            w = torch.exp(-coeff * torch.arange(n, dtype=targets.dtype, device=targets.device))
            return (w[:, None, None] * targets).sum(0) / w.sum()
        if not self._queue:
            chunk = self.predict_action_chunk(batch, **kwargs)[:, : self.config.n_action_steps]
            self._queue.extend(chunk.transpose(0, 1))
        return self._queue.popleft()

    def forward(self, batch: dict[str, Tensor], reduction: str = "mean") -> tuple[Tensor, dict]:
        """Flow-matching loss of a training batch (``action`` ``(B, H, D)``, ``action_is_pad`` ``(B, H)``).

        Returns:
            ``reduction="mean"``: the scalar eq. 7 loss (weights from ``action_weight`` when
            the batch has them, else 1). ``reduction="none"``: ``(B, H)`` per-target losses
            with 0 on padding, or ``(1,)`` eq. 7 when the batch has ``action_weight``.
        """
        if reduction not in ("mean", "none"):
            raise ValueError(f"reduction must be 'mean' or 'none', got {reduction!r}")
        per_target = self.model.compute_loss(batch).float()
        is_pad = batch.get(ACTION_IS_PAD)
        if is_pad is None:
            is_pad = torch.zeros_like(per_target, dtype=torch.bool)
        weights = batch.get(ACTION_WEIGHT)
        valid = ~is_pad.bool()
        info = {
            "flow_loss": float((per_target.detach() * valid).sum() / valid.sum().clamp_min(1)),
            "pad_fraction": float(is_pad.float().mean()),
        }
        if reduction == "none" and weights is None:
            return per_target * valid, info
        loss = weighted_flow_loss(per_target, weights, is_pad)
        return (loss.reshape(1) if reduction == "none" else loss), info
