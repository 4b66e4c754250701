"""Convert a project policy (``RUN_DIR/policy``, format ``csdw-flow-policy/1``) to LeRobot's layout.

Output directory (what ``CsdwFlowPolicy.from_pretrained`` / ``lerobot-eval --policy.path``
read)::

    config.json                                   CsdwFlowConfig (type csdw_flow, features)
    model.safetensors                             weights (normalisation buffers = identity)
    policy_preprocessor.json + *.safetensors      normalise with the training split's stats
    policy_postprocessor.json + *.safetensors     unnormalise the action
    csdw_source.json                              the converted policy dir and its format

The project's model normalises inside the network; LeRobot normalises in the processors.
The converter moves the statistics into the processors and sets the model's buffers to
identity, so both compute the same chunk for the same observation and noise.

``python -m csdw_core.policy.lerobot_policy.convert RUN_DIR [OUT]`` (default
``RUN_DIR/lerobot_policy``).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

import torch
from lerobot.configs import FeatureType, PolicyFeature

from csdw_core.constants import ACTION, OBS_ENV_STATE, OBS_STATE
from csdw_core.errors import CsdwError
from csdw_core.io.atomic import atomic_dir
from csdw_core.policy.checkpoint import FORMAT, CheckpointError, load_policy
from csdw_core.policy.lerobot_policy.configuration_csdw_flow import CsdwFlowConfig
from csdw_core.policy.lerobot_policy.modeling_csdw_flow import CsdwFlowPolicy
from csdw_core.policy.lerobot_policy.processor_csdw_flow import (
    make_csdw_flow_pre_post_processors,
)
from csdw_core.policy.modeling import OBS_STATE_DELTA, FlowMatchingPolicy

LEROBOT_POLICY_DIR = "lerobot_policy"
"""Default name of the converted policy inside a run directory."""
SOURCE_FILE = "csdw_source.json"


def _features(policy: FlowMatchingPolicy) -> tuple[dict, dict]:
    cfg = policy.config
    inputs = {OBS_STATE: PolicyFeature(type=FeatureType.STATE, shape=(policy.state_dim,))}
    if cfg.state_delta:
        inputs[OBS_STATE_DELTA] = PolicyFeature(type=FeatureType.STATE, shape=(policy.state_dim,))
    if policy.env_dim:
        inputs[OBS_ENV_STATE] = PolicyFeature(type=FeatureType.ENV, shape=(policy.env_dim,))
    for key in cfg.image_keys:
        inputs[key] = PolicyFeature(
            type=FeatureType.VISUAL, shape=(3, cfg.image_size, cfg.image_size)
        )
    outputs = {ACTION: PolicyFeature(type=FeatureType.ACTION, shape=(policy.action_dim,))}
    return inputs, outputs


def to_lerobot(
    policy: FlowMatchingPolicy, device: str = "cpu", temporal_ensemble: float | None = None
) -> tuple[CsdwFlowPolicy, dict]:
    """``(CsdwFlowPolicy, dataset_stats)`` computing the same chunks as ``policy``
    (``temporal_ensemble``: its ``select_action`` execution, see :class:`CsdwFlowConfig`)."""
    inputs, outputs = _features(policy)
    config = CsdwFlowConfig.from_policy_config(
        policy.config,
        temporal_ensemble_coeff=temporal_ensemble,
        input_features=inputs,
        output_features=outputs,
        device=device,
        push_to_hub=False,
    )
    out = CsdwFlowPolicy(config)
    identity = out.model.state_dict()
    state = policy.state_dict()
    buffers = {name for name, _ in policy.named_buffers()}
    out.model.load_state_dict(
        {k: (identity[k] if k in buffers else v.detach().cpu()) for k, v in state.items()},
        strict=True,
    )
    stats = {
        key: {
            "mean": torch.tensor(v["mean"], dtype=torch.float32),
            "std": torch.tensor(v["std"], dtype=torch.float32),
        }
        for key, v in policy.stats.features.items()
        if key in inputs or key in outputs
    }
    return out.to(device).eval(), stats


def export_lerobot_policy(
    policy_dir: str | Path,
    out_dir: str | Path,
    *,
    overwrite: bool = False,
    temporal_ensemble: float | None = None,
) -> Path:
    """Write the LeRobot form of the project policy in ``policy_dir`` to ``out_dir`` (atomically).

    ``temporal_ensemble``: the execution its ``select_action`` uses (None = receding horizon),
    the evaluation's, so that ``lerobot-eval`` runs the policy as the run's trials did.
    """
    src = Path(policy_dir)
    policy = load_policy(src, "cpu")
    lerobot_policy, stats = to_lerobot(policy, temporal_ensemble=temporal_ensemble)
    pre, post = make_csdw_flow_pre_post_processors(lerobot_policy.config, stats)
    with atomic_dir(out_dir, overwrite=overwrite) as tmp:
        lerobot_policy.save_pretrained(tmp)
        pre.save_pretrained(tmp)
        post.save_pretrained(tmp)
        (tmp / SOURCE_FILE).write_text(
            json.dumps({"source": str(src.resolve()), "format": FORMAT}, indent=2)
        )
    return Path(out_dir)


def load_lerobot_policy(path: str | Path, device: str = "cpu"):
    """``(CsdwFlowPolicy, preprocessor, postprocessor)`` from a LeRobot policy directory or a
    project policy / run directory (converted in memory)."""
    from lerobot.policies.factory import make_pre_post_processors

    d = Path(path)
    project = d / "policy" if (d / "policy" / "stats.json").is_file() else d
    if (project / "stats.json").is_file():
        policy, stats = to_lerobot(load_policy(project, device), device)
        pre, post = make_csdw_flow_pre_post_processors(policy.config, stats)
        return policy, pre, post
    if not (d / "config.json").is_file():
        raise CheckpointError(f"{d} holds no LeRobot or project policy", file=d)
    policy = CsdwFlowPolicy.from_pretrained(d)
    policy.to(device)
    pre, post = make_pre_post_processors(policy.config, pretrained_path=str(d))
    return policy, pre, post


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m csdw_core.policy.lerobot_policy.convert", description=__doc__.split("\n")[0]
    )
    parser.add_argument(
        "run_dir", type=Path, help="a training run (RUN_DIR/policy) or a policy dir"
    )
    parser.add_argument("out", type=Path, nargs="?", help="default RUN_DIR/lerobot_policy")
    parser.add_argument("--overwrite", action="store_true", help="replace an existing output")
    parser.add_argument(
        "--temporal-ensemble",
        type=float,
        metavar="COEFF",
        help="select_action by ACT's temporal ensembling with this coefficient (>= 0; the "
        "quick and full profiles evaluate with 0.01); default: the receding horizon",
    )
    args = parser.parse_args(argv)
    te = args.temporal_ensemble
    if te is not None and not (math.isfinite(te) and te >= 0):
        parser.error(f"--temporal-ensemble must be finite and >= 0, got {te}")
    src = args.run_dir / "policy" if (args.run_dir / "policy").is_dir() else args.run_dir
    out = args.out or args.run_dir / LEROBOT_POLICY_DIR
    try:
        export_lerobot_policy(src, out, overwrite=args.overwrite, temporal_ensemble=te)
    except (CsdwError, CheckpointError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    print(out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
