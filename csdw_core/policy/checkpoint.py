"""Checkpoints: safetensors weights + JSON config + JSON normalisation stats. Never pickle.

Layout of a checkpoint (or exported policy) directory::

    model.safetensors      parameters and normalisation buffers (safetensors)
    config.json            {"format": ..., "policy": PolicyConfig}
    stats.json             NormStats (training-split mean/std per feature)
    optimizer.safetensors  AdamW moments (resumable checkpoints only)
    optimizer.json         AdamW param groups (resumable checkpoints only)
    train_state.json       step, setting, train config (resumable checkpoints only)

Loading reads only safetensors and JSON, so an untrusted checkpoint cannot run code.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import torch
from pydantic import ValidationError
from safetensors import SafetensorError
from safetensors.torch import load_file, save_file

from csdw_core.errors import CsdwError
from csdw_core.io.atomic import atomic_dir
from csdw_core.policy.configuration import PolicyConfig
from csdw_core.policy.modeling import FlowMatchingPolicy, NormStats

FORMAT = "csdw-flow-policy/1"
MODEL_FILE = "model.safetensors"
CONFIG_FILE = "config.json"
STATS_FILE = "stats.json"
OPTIM_FILE = "optimizer.safetensors"
OPTIM_META_FILE = "optimizer.json"
TRAIN_STATE_FILE = "train_state.json"


class CheckpointError(CsdwError):
    """A checkpoint directory is missing, incomplete or malformed."""


def _write_policy_files(d: Path, policy: FlowMatchingPolicy) -> None:
    d.mkdir(parents=True, exist_ok=True)
    state = {k: v.detach().cpu().contiguous() for k, v in policy.state_dict().items()}
    save_file(state, str(d / MODEL_FILE), metadata={"format": FORMAT})
    (d / CONFIG_FILE).write_text(
        json.dumps({"format": FORMAT, "policy": policy.config.model_dump(mode="json")}, indent=2)
    )
    (d / STATS_FILE).write_text(policy.stats.to_json())


def save_policy(path: str | Path, policy: FlowMatchingPolicy, *, overwrite: bool = False) -> Path:
    """Write an inference-only policy directory atomically (no marker: it lives in a marked run)."""
    with atomic_dir(path, overwrite=overwrite, mark=False) as tmp:
        _write_policy_files(tmp, policy)
    return Path(path)


def save_checkpoint(
    path: str | Path,
    policy: FlowMatchingPolicy,
    optimizer: torch.optim.Optimizer,
    train_state: dict[str, Any],
    *,
    overwrite: bool = False,
) -> Path:
    """Write a resumable checkpoint (policy + optimiser moments + train state) atomically."""
    opt = optimizer.state_dict()
    tensors: dict[str, torch.Tensor] = {}
    for pid, st in opt["state"].items():
        for name, value in st.items():
            t = value if isinstance(value, torch.Tensor) else torch.tensor(value)
            tensors[f"{pid}.{name}"] = t.detach().cpu().contiguous()
    with atomic_dir(path, overwrite=overwrite, mark=False) as tmp:
        _write_policy_files(tmp, policy)
        save_file(tensors, str(tmp / OPTIM_FILE))
        (tmp / OPTIM_META_FILE).write_text(
            json.dumps({"param_groups": opt["param_groups"]}, indent=2)
        )
        (tmp / TRAIN_STATE_FILE).write_text(json.dumps(train_state, indent=2))
    return Path(path)


def _read_json(path: Path) -> Any:
    if not path.is_file():
        raise CheckpointError(f"checkpoint file {path.name} is missing", file=path)
    try:
        return json.loads(path.read_text())
    except json.JSONDecodeError as exc:
        raise CheckpointError(f"cannot parse {path.name}: {exc}", file=path) from exc


def load_policy(path: str | Path, device: str | torch.device = "cpu") -> FlowMatchingPolicy:
    """Rebuild a :class:`FlowMatchingPolicy` from a checkpoint or policy directory (no pickle)."""
    d = Path(path)
    if not d.is_dir():
        raise CheckpointError(f"policy directory {d} does not exist", file=d)
    cfg = _read_json(d / CONFIG_FILE)
    if not isinstance(cfg, dict) or cfg.get("format") != FORMAT:
        raise CheckpointError(f"not a {FORMAT} checkpoint", file=d / CONFIG_FILE, field="format")
    if isinstance(cfg.get("policy"), dict):
        # policies saved before PolicyConfig.parameterization existed predict the velocity
        cfg["policy"].setdefault("parameterization", "velocity")
    try:
        config = PolicyConfig.model_validate(cfg["policy"])
    except (KeyError, ValidationError) as exc:
        raise CheckpointError(
            f"invalid policy config: {exc}", file=d / CONFIG_FILE, field="policy"
        ) from exc
    try:
        stats = NormStats.from_json((d / STATS_FILE).read_text())
    except (OSError, KeyError, TypeError, json.JSONDecodeError) as exc:
        raise CheckpointError(f"invalid normalisation stats: {exc}", file=d / STATS_FILE) from exc
    try:
        policy = FlowMatchingPolicy(config, stats)
    except ValueError as exc:
        raise CheckpointError(str(exc), file=d / STATS_FILE) from exc
    try:
        state = load_file(str(d / MODEL_FILE))
    except (OSError, SafetensorError) as exc:
        raise CheckpointError(f"cannot read weights: {exc}", file=d / MODEL_FILE) from exc
    try:
        policy.load_state_dict(state, strict=True)
    except RuntimeError as exc:
        raise CheckpointError(f"weights do not fit the config: {exc}", file=d / MODEL_FILE) from exc
    return policy.to(device).eval()


def load_checkpoint(
    path: str | Path, optimizer_factory, device: str | torch.device = "cpu"
) -> tuple[FlowMatchingPolicy, torch.optim.Optimizer, dict[str, Any]]:
    """Load a resumable checkpoint.

    Args:
        optimizer_factory: ``policy -> optimizer`` building a fresh optimiser whose state
            is then restored from ``optimizer.safetensors``/``optimizer.json``.

    Returns:
        ``(policy in train mode, optimizer, train_state)``.
    """
    d = Path(path)
    policy = load_policy(d, device).train()
    optimizer = optimizer_factory(policy)
    meta = _read_json(d / OPTIM_META_FILE)
    try:
        flat = load_file(str(d / OPTIM_FILE), device=str(device))
    except (OSError, SafetensorError) as exc:
        raise CheckpointError(f"cannot read optimiser state: {exc}", file=d / OPTIM_FILE) from exc
    state: dict[int, dict[str, torch.Tensor]] = {}
    for key, value in flat.items():
        pid, name = key.split(".", 1)
        state.setdefault(int(pid), {})[name] = value
    for st in state.values():  # AdamW keeps its step counter on the CPU
        if "step" in st:
            st["step"] = st["step"].cpu()
    optimizer.load_state_dict({"state": state, "param_groups": meta["param_groups"]})
    return policy, optimizer, _read_json(d / TRAIN_STATE_FILE)
