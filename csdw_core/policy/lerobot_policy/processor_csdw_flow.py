"""Pre/post processors of ``csdw_flow``: mean/std normalisation with the project's std floor.

Pre: rename -> add batch dim -> device -> normalise (``observation.state``,
``observation.environment_state``, ``action``; images unchanged). Post: unnormalise the
action -> CPU. The statistics are the dataset's (``lerobot-train``) or, for a policy
converted from a project run, the training split's (:mod:`.convert`); every std is
raised to ``config.std_floor`` as in :meth:`csdw_core.policy.modeling.NormStats.compute`.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch
from lerobot.configs import NormalizationMode
from lerobot.processor import (
    PolicyAction,
    PolicyProcessorPipeline,
    make_default_pre_post_processors,
)

from csdw_core.policy.lerobot_policy.configuration_csdw_flow import CsdwFlowConfig


def floor_stats(
    config: CsdwFlowConfig, dataset_stats: dict[str, dict[str, Any]] | None
) -> dict[str, dict[str, torch.Tensor]] | None:
    """``dataset_stats`` with every mean/std feature's std raised to ``config.std_floor``."""
    if dataset_stats is None:
        return None
    features = {**config.input_features, **config.output_features}
    out: dict[str, dict[str, torch.Tensor]] = {}
    for key, stats in dataset_stats.items():
        out[key] = dict(stats)
        ft = features.get(key)
        mode = None if ft is None else config.normalization_mapping.get(ft.type.value)
        if mode == NormalizationMode.MEAN_STD and "std" in stats:
            std = torch.as_tensor(np.asarray(stats["std"]), dtype=torch.float32)
            out[key]["std"] = std.clamp_min(config.std_floor)
    return out


def make_csdw_flow_pre_post_processors(
    config: CsdwFlowConfig, dataset_stats: dict[str, dict[str, Any]] | None = None
) -> tuple[
    PolicyProcessorPipeline[dict[str, Any], dict[str, Any]],
    PolicyProcessorPipeline[PolicyAction, PolicyAction],
]:
    """LeRobot's default policy pipelines with floored statistics."""
    return make_default_pre_post_processors(
        config, floor_stats(config, dataset_stats), normalizer_device=config.device
    )
