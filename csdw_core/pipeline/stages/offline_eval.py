"""Stage ``offline_eval``: a trained policy's action error on held-out episodes (no rollouts).

For real data there is no simulator to roll a policy out in, so settings are
compared on demonstrations the policy never trained on. For every frame ``t``
of the held-out episodes the policy samples its chunk ``A_hat (H, D)`` from the
observation at ``t`` (the policy's own batched inference,
:meth:`~csdw_core.policy.modeling.FlowMatchingPolicy.sample_actions`, from a
fixed noise seed so every setting sees the same noise), and each target
``n < H`` of the chunk is compared with the recorded target of its own frame
``q = t + n`` (targets past the episode end are padding and skipped)::

    e_cmd[t, n]   = mean_d (A_hat[t, n, d] - action.command[q, d])^2
    e_state[t, n] = mean_d (A_hat[t, n, d] - action.state[q, d])^2

Both in command units (``action.state`` is the measured position ``d_j``
frames later mapped into command units by ``labels.build_targets``). Errors are
averaged over the targets of all held-out frames (``all``), over the targets
whose frame is in the top decile of ``w_t`` among held-out frames
(``high_weight``: ``w_q >= P90(w)``), and over the targets whose frame has the
Hybrid mask on (``contact``: the frames the Hybrid setting supervises with
commands, the score's contact-like frames). Per held-out episode means go to
``errors.parquet`` so the report can put intervals over episodes and seeds.
"""

from __future__ import annotations

from pathlib import Path
from typing import ClassVar

import numpy as np
import pandas as pd
from pydantic import Field

from csdw_core.pipeline.stages.base import StageParams, StageResult

NAME = "offline_eval"
CODE = ("policy", "io", "settings.py", "pipeline/stages/offline_eval.py")
RESUMABLE = False
FILE = "errors.parquet"
TARGETS = ("command", "state")
"""Which recorded targets the prediction is compared with (labels columns ``action.<t>``)."""
SUBSETS = ("all", "high_weight", "contact")
"""Frame subsets the errors are averaged over."""
HIGH_WEIGHT_QUANTILE = 0.9
"""Targets whose frame weight is at or above this quantile of held-out ``w_t`` are high-weight."""


class Params(StageParams):
    UNKEYED: ClassVar[frozenset[str]] = frozenset({"progress", "batch_size"})

    run_dir: Path
    """A training run directory (stage ``train``; its ``policy/`` is evaluated)."""
    dataset: Path
    """LeRobot dataset root (observations of the held-out episodes)."""
    labels: Path
    """``labels.parquet`` (the ``action.command`` and ``action.state`` targets)."""
    weights: Path
    """``weights.parquet`` (``weight`` and ``hybrid`` per frame)."""
    episodes: tuple[int, ...] = Field(..., min_length=1)
    """Held-out episode indices (never in the run's ``train_episodes``)."""
    setting: str
    """The run's supervision setting (for the report)."""
    train_seed: int = Field(0, ge=0)
    """The run's training seed (for the report)."""
    noise_seed: int = Field(0, ge=0)
    """Seed of the flow's source noise (the same for every setting: paired)."""
    batch_size: int = Field(512, ge=1)
    """Frames per inference batch (does not change the result)."""


class Result(StageResult):
    ARTIFACTS: ClassVar[tuple[str, ...]] = ("errors",)

    errors: Path
    """``errors.parquet``: per held-out episode, target and subset, the mean error and count."""
    episodes: int
    """Held-out episodes evaluated."""
    frames: int
    """Held-out frames (observations) evaluated."""
    mse_command_all: float
    mse_command_high_weight: float
    mse_command_contact: float
    mse_state_all: float
    mse_state_high_weight: float
    mse_state_contact: float
    high_weight_threshold: float
    """``P90`` of ``w_t`` over held-out frames."""
    high_weight_targets: int
    """Chunk targets in the high-weight subset."""
    contact_targets: int
    """Chunk targets in the contact-like (Hybrid) subset (0: the subset's errors are NaN)."""


def label(params: Params) -> str:
    return f"{params.setting} seed {params.train_seed} on {len(params.episodes)} held-out episodes"


def _frame_lookup(weights: Path, index: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(w, hybrid)`` of the frames ``index`` ``(N,)`` from ``weights.parquet``."""
    from csdw_core.errors import DatasetError
    from csdw_core.io.weights_io import read_weights

    frame, _ = read_weights(weights)
    table = frame.set_index("index")
    missing = ~np.isin(index, table.index.to_numpy())
    if missing.any():
        raise DatasetError(
            f"weights miss {int(missing.sum())} held-out frames", file=weights, field="index"
        )
    w = table["weight"].reindex(index).to_numpy(dtype=np.float64)
    if not np.isfinite(w).all():
        raise DatasetError("non-finite weights on held-out frames", file=weights, field="weight")
    return w, table["hybrid"].reindex(index).to_numpy(dtype=bool)


def evaluate_policy(
    policy,
    sets: dict[str, object],
    weight: np.ndarray,
    hybrid: np.ndarray,
    *,
    noise_seed: int = 0,
    batch_size: int = 512,
) -> pd.DataFrame:
    """Per-target errors of ``policy`` against each target set.

    Args:
        policy: a :class:`~csdw_core.policy.modeling.FlowMatchingPolicy` (eval mode).
        sets: target name -> :class:`~csdw_core.policy.data.TrainingSet` over the same
            held-out rows (only the targets differ).
        weight, hybrid: ``(N,)`` per-row frame weight and Hybrid mask.

    Returns:
        One row per valid chunk target: ``episode_index``, ``high_weight``, ``contact``
        and ``err_<target>`` for each target set.
    """
    import torch

    from csdw_core.policy.modeling import ACTION_IS_PAD

    first = next(iter(sets.values()))
    n = len(first)
    threshold = float(np.quantile(weight, HIGH_WEIGHT_QUANTILE))
    gen = torch.Generator().manual_seed(int(noise_seed))
    keys = [*policy.obs_keys, *policy.config.image_keys]
    parts = []
    for start in range(0, n, batch_size):
        rows = np.arange(start, min(start + batch_size, n))
        batch = first.get_batch(rows)
        missing = [k for k in keys if k not in batch]
        if missing:
            from csdw_core.errors import DatasetError

            raise DatasetError(f"the dataset lacks the policy's inputs {missing}", field=missing[0])
        device = next(policy.parameters()).device
        with torch.inference_mode():
            pred = policy.sample_actions({k: batch[k].to(device) for k in keys}, generator=gen)
        pred = pred.float().cpu().numpy()
        q, _ = first.chunk_rows(rows)
        valid = ~batch[ACTION_IS_PAD].numpy()
        cols = {
            "episode_index": first.episode_index[q][valid],
            "high_weight": (weight[q] >= threshold)[valid],
            "contact": hybrid[q][valid],
        }
        for name, ts in sets.items():
            target = ts.targets[q]
            if target.shape != pred.shape:
                from csdw_core.errors import DatasetError

                raise DatasetError(
                    f"the policy predicts {pred.shape[1:]} chunks, the {name} targets are "
                    f"{target.shape[1:]}",
                    field=f"action.{name}",
                )
            cols[f"err_{name}"] = ((pred - target) ** 2).mean(axis=-1)[valid]
        parts.append(pd.DataFrame(cols))
    return pd.concat(parts, ignore_index=True)


def summarise_errors(per_target: pd.DataFrame) -> pd.DataFrame:
    """Per episode, target and subset: ``mse`` (mean over the subset's targets) and ``targets``."""
    rows = []
    masks = {
        "all": np.ones(len(per_target), dtype=bool),
        "high_weight": per_target["high_weight"].to_numpy(dtype=bool),
        "contact": per_target["contact"].to_numpy(dtype=bool),
    }
    for target in TARGETS:
        err = per_target[f"err_{target}"].to_numpy(dtype=np.float64)
        for subset, mask in masks.items():
            for ep in sorted(set(per_target["episode_index"].tolist())):
                sel = mask & (per_target["episode_index"].to_numpy() == ep)
                rows.append(
                    {
                        "episode_index": int(ep),
                        "target": target,
                        "subset": subset,
                        "mse": float(err[sel].mean()) if sel.any() else float("nan"),
                        "targets": int(sel.sum()),
                    }
                )
    return pd.DataFrame(rows)


def run(params: Params, out: Path) -> Result:
    """Evaluate ``run_dir/policy`` on the held-out episodes; write ``out/errors.parquet``."""
    from csdw_core.constants import OBS_ENV_STATE, OBS_STATE
    from csdw_core.errors import DatasetError
    from csdw_core.io import lerobot_io
    from csdw_core.io.atomic import atomic_path
    from csdw_core.io.weights_io import read_labels
    from csdw_core.policy.checkpoint import load_policy
    from csdw_core.policy.data import build_training_set
    from csdw_core.policy.trainer import TORCH_LOCK

    policy_dir = params.run_dir / "policy"
    trained_on = _trained_episodes(params.run_dir)
    held = set(params.episodes)
    overlap = sorted(held if trained_on is None else held & set(trained_on))
    if overlap:
        raise DatasetError(
            f"held-out episodes {overlap} were used to train this policy",
            file=params.run_dir,
            field="train_episodes",
        )
    policy = load_policy(policy_dir, "cpu")
    info = lerobot_io.read_info(params.dataset)
    image_keys = tuple(policy.config.image_keys)
    keys = [OBS_STATE] + [k for k in (OBS_ENV_STATE, *image_keys) if k in info.features]
    frames = list(lerobot_io.iter_episode_frames(params.dataset, keys, list(params.episodes)))
    labels = read_labels(params.labels)
    sets = {
        t: build_training_set(
            frames,
            labels,
            None,
            t,
            policy.config.chunk_size,
            episodes=params.episodes,
            obs_keys=keys,
        )
        for t in TARGETS
    }
    weight, hybrid = _frame_lookup(params.weights, sets["command"].index)
    with TORCH_LOCK:
        per_target = evaluate_policy(
            policy,
            sets,
            weight,
            hybrid,
            noise_seed=params.noise_seed,
            batch_size=params.batch_size,
        )
    summary = summarise_errors(per_target)
    path = out / FILE
    with atomic_path(path, overwrite=True) as tmp:
        summary.to_parquet(tmp, index=False)
    pooled = {}
    for target in TARGETS:
        err = per_target[f"err_{target}"].to_numpy(dtype=np.float64)
        for subset in SUBSETS:
            mask = np.ones(len(err), bool) if subset == "all" else per_target[subset].to_numpy(bool)
            pooled[f"mse_{target}_{subset}"] = float(err[mask].mean()) if mask.any() else np.nan
    return Result(
        errors=path,
        episodes=len(params.episodes),
        frames=len(sets["command"]),
        high_weight_threshold=float(np.quantile(weight, HIGH_WEIGHT_QUANTILE)),
        high_weight_targets=int(per_target["high_weight"].sum()),
        contact_targets=int(per_target["contact"].sum()),
        **pooled,
    )


def _trained_episodes(run_dir: Path) -> list[int] | None:
    """The ``train_episodes`` of the run's ``train_config.json`` (None: every episode)."""
    import json

    from csdw_core.errors import DatasetError

    path = run_dir / "train_config.json"
    if not path.is_file():
        raise DatasetError("the training run has no train_config.json", file=run_dir)
    try:
        data = json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise DatasetError(f"cannot parse train_config.json: {exc}", file=path) from exc
    eps = (data.get("train_config") or {}).get("train_episodes")
    return None if eps is None else [int(e) for e in eps]
