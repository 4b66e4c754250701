"""CSDW weights for ``lerobot-train`` (lerobot 0.6.1's sample-weighting protocol).

LeRobot's ``update_policy`` (``lerobot/scripts/lerobot_train.py``) does::

    weights, stats = sample_weighter.compute_batch_weights(batch)
    per_sample_loss, out = policy.forward(batch, reduction="none")
    loss = (per_sample_loss * weights).sum() / (weights.sum() + 1e-6)

:class:`CSDWSampleWeighter` returns **per-target** ``(B, H)`` weights: target
``n`` of example ``b`` gets the weight of its own frame ``q_bn = index_b + n``
(looked up by ``batch["index"]``, the one key LeRobot's preprocessor keeps),
clipped at the episode end, and 0 on padding. The policy therefore has to
return ``(B, H)`` per-target losses from ``forward(batch, reduction="none")``:
that is the policy-side change, provided for ACT by :func:`act_forward` /
:func:`patch_act_policy` (ACT's own forward accepts no ``reduction``).

Two losses (``loss=`` / ``--sample_weighting.type``):

``csdw`` (``loss="lerobot"``)
   LeRobot's own reduction ``sum(w*l) / sum(w)``: a weighted *average*. The
   paper's eq. 7 divides by ``B*H`` instead and does not renormalise, so this
   differs from eq. 7 by the per-batch factor ``B*H / sum(w)`` (``1 / mean(w)``
   over the batch's targets, padding counted as 0): the weights only
   re-allocate supervision between targets, and the loss scale does not grow
   with the weights. Works with any policy whose forward returns ``(B, H)``.
``csdw_eq7`` (``loss="eq7"``, ``csdw_flow`` policy only)
   The paper's loss exactly: the weighter puts the ``(B, H)`` weights into the
   batch as ``action_weight`` and returns the single weight ``[EQ7_SCALE]``;
   the ``csdw_flow`` forward sees ``action_weight`` and returns eq. 7 already
   reduced, shape ``(1,)``, so LeRobot's step computes
   ``(L * 1024) / (1024 + 1e-6)``, which is ``L`` exactly in float32 (1024 is a
   power of two and ``1e-6`` is below half an ulp of 1024), gradients included.

Training an ACT policy with CSDW weights under ``lerobot-train``
(needs ``lerobot[training]`` for accelerate)::

    python -m csdw_core.policy.lerobot_weighter \\
        --dataset.repo_id=local/ds --dataset.root=DATASET \\
        --policy.type=act --policy.push_to_hub=false \\
        --sample_weighting.type=csdw --sample_weighting.progress_path=weights.parquet \\
        --output_dir=outputs/act_csdw

For the project's own policy, plain ``lerobot-train`` works once the
``csdw_flow`` plugin is loaded (it applies :func:`patch_make_sample_weighter`)::

    lerobot-train --policy.discover_packages_path=csdw_core.policy.lerobot_policy \\
        --policy.type=csdw_flow --policy.push_to_hub=false \\
        --dataset.repo_id=local/ds --dataset.root=DATASET \\
        --sample_weighting.type=csdw_eq7 --sample_weighting.progress_path=weights.parquet \\
        --output_dir=outputs/csdw_flow

which is ``lerobot-train`` with :func:`patch_act_policy` and
:func:`patch_make_sample_weighter` applied first (``sample_weighting.type=csdw``
builds a :class:`CSDWSampleWeighter` from ``progress_path`` = weights.parquet;
other types go to LeRobot's own factory).
"""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Literal

import numpy as np
import pandas as pd
import torch
from lerobot.utils.sample_weighting import SampleWeighter

from csdw_core.constants import EPISODE_INDEX, INDEX
from csdw_core.errors import DatasetError
from csdw_core.policy.chunks import chunk_positions, chunk_weights
from csdw_core.policy.modeling import ACTION_IS_PAD, ACTION_WEIGHT

EQ7_SCALE = 1024.0
"""The single weight the ``eq7`` mode returns: a power of two far above LeRobot's epsilon."""


class CSDWSampleWeighter(SampleWeighter):
    """Per-target ``(B, H)`` CSDW frame weights for LeRobot's ``update_policy``.

    Args:
        weights: ``weights.parquet`` (path) or its DataFrame (``index``, ``episode_index``,
            ``weight``), covering every frame of the training episodes.
        chunk_size: ``H``, the policy's chunk size.
        device: where the returned weights live.
        loss: ``"lerobot"``: return the ``(B, H)`` weights (LeRobot's normalised average);
            ``"eq7"``: put them into the batch as ``action_weight`` and return
            ``[EQ7_SCALE]`` (the paper's loss, with a forward that reduces eq. 7 itself).
    """

    def __init__(
        self,
        weights: pd.DataFrame | str | Path,
        chunk_size: int,
        device: torch.device | str = "cpu",
        loss: Literal["lerobot", "eq7"] = "lerobot",
    ) -> None:
        if loss not in ("lerobot", "eq7"):
            raise ValueError(f"loss must be 'lerobot' or 'eq7', got {loss!r}")
        self.loss = loss
        file = None
        if not isinstance(weights, pd.DataFrame):
            from csdw_core.io.weights_io import read_weights

            file = Path(weights)
            weights = read_weights(file)[0]
        for col in (INDEX, EPISODE_INDEX, "weight"):
            if col not in weights.columns:
                raise DatasetError(f"weights lack column {col!r}", file=file, field=col)
        if chunk_size < 1:
            raise ValueError(f"chunk_size must be >= 1, got {chunk_size}")
        idx = weights[INDEX].to_numpy(dtype=np.int64)
        w = weights["weight"].to_numpy(dtype=np.float32)
        ep = weights[EPISODE_INDEX].to_numpy(dtype=np.int64)
        if len(np.unique(idx)) != len(idx):
            raise DatasetError("weights hold duplicate frame indices", file=file, field=INDEX)
        if not np.isfinite(w).all() or (w < 0).any():
            bad = int(ep[~np.isfinite(w) | (w < 0)][0])
            raise DatasetError(
                "weights must be finite and >= 0", file=file, episode=bad, field="weight"
            )
        size = int(idx.max()) + 1
        self._weight = np.zeros(size, dtype=np.float32)
        self._known = torch.zeros(size, dtype=torch.bool)
        self._end = np.full(size, -1, dtype=np.int64)
        self._weight[idx] = w
        self._known[idx] = True
        frame = pd.DataFrame({"i": idx, "e": ep})
        for e, g in frame.groupby("e"):
            lo, hi = int(g.i.min()), int(g.i.max())
            if hi - lo + 1 != len(g):
                raise DatasetError(
                    "weights do not cover the episode's frames contiguously",
                    file=file,
                    episode=int(e),
                    field=INDEX,
                )
            self._end[lo : hi + 1] = hi
        self.chunk_size = int(chunk_size)
        self.device = torch.device(device)
        self._file = file
        self._stats = {
            "type": "csdw",
            "num_frames": len(idx),
            "mean_weight": float(w.mean()),
            "max_weight": float(w.max()),
        }

    def compute_batch_weights(self, batch: dict) -> tuple[torch.Tensor, dict]:
        """``(B, H)`` weights ``w[q_bn]`` (0 past the episode end or where ``action_is_pad``)."""
        if INDEX not in batch:
            raise DatasetError("the batch has no 'index' to look weights up by", field=INDEX)
        index = torch.as_tensor(batch[INDEX]).reshape(-1).to(torch.int64).cpu()
        if ((index < 0) | (index >= len(self._known))).any() or not self._known[
            index.clamp(0, len(self._known) - 1)
        ].all():
            missing = index[
                (index >= len(self._known)) | ~self._known[index.clamp(0, len(self._known) - 1)]
            ]
            raise DatasetError(
                f"no weight for frame index {int(missing[0])}", file=self._file, field=INDEX
            )
        known = index.numpy()
        q, pad = chunk_positions(known, self._end[known], self.chunk_size)
        if ACTION_IS_PAD in batch:
            extra = torch.as_tensor(batch[ACTION_IS_PAD]).cpu().bool().reshape(pad.shape)
            pad = pad | extra.numpy()
        w = torch.from_numpy(chunk_weights(self._weight, q, pad))
        pad = torch.from_numpy(pad)
        valid = w[~pad]
        stats = {
            "mean_weight": float(valid.mean()) if valid.numel() else 0.0,
            "max_weight": float(valid.max()) if valid.numel() else 0.0,
            "pad_fraction": float(pad.float().mean()),
        }
        if self.loss == "eq7":
            ref = batch.get(ACTION_IS_PAD)
            device = ref.device if isinstance(ref, torch.Tensor) else self.device
            batch[ACTION_WEIGHT] = w.to(device)
            return torch.full((1,), EQ7_SCALE, device=self.device), stats
        return w.to(self.device), stats

    def get_stats(self) -> dict:
        return dict(self._stats)


def act_forward(self, batch: dict, reduction: str = "mean"):
    """ACT's forward with ``reduction="none"`` returning per-target losses ``(B, H)``.

    ``l[b, n] = mean_d |a_hat - a|[b, n, d] + kl_weight * KL_b`` for valid targets and 0
    on padding. With unit weights LeRobot's normalised update ``sum(w*l)/sum(w)`` gives
    back ACT's own mean L1 loss exactly (plus the KL term averaged over valid targets).
    ``reduction="mean"`` is ACT's original forward.
    """
    from lerobot.utils.constants import ACTION, OBS_IMAGES

    if reduction == "mean":
        return _ORIGINAL_ACT_FORWARD[0](self, batch)
    if reduction != "none":
        raise ValueError(f"reduction must be 'mean' or 'none', got {reduction!r}")
    if self.config.image_features:
        batch = dict(batch)
        batch[OBS_IMAGES] = [batch[key] for key in self.config.image_features]
    actions_hat, (mu_hat, log_sigma_x2_hat) = self.model(batch)
    valid = ~batch[ACTION_IS_PAD]
    per_target = torch.nn.functional.l1_loss(batch[ACTION], actions_hat, reduction="none").mean(-1)
    loss_dict = {"l1_loss": float((per_target.detach() * valid).sum() / valid.sum().clamp_min(1))}
    if self.config.use_vae and log_sigma_x2_hat is not None:
        kld = (-0.5 * (1 + log_sigma_x2_hat - mu_hat.pow(2) - log_sigma_x2_hat.exp())).sum(-1)
        loss_dict["kld_loss"] = float(kld.detach().mean())
        per_target = per_target + self.config.kl_weight * kld[:, None]
    return per_target * valid, loss_dict


_ORIGINAL_ACT_FORWARD: list = []


def patch_act_policy() -> None:
    """Give ``ACTPolicy.forward`` the ``reduction="none"`` per-target mode (idempotent)."""
    from lerobot.policies.act.modeling_act import ACTPolicy

    if not _ORIGINAL_ACT_FORWARD:
        _ORIGINAL_ACT_FORWARD.append(ACTPolicy.forward)
        ACTPolicy.forward = act_forward


def patch_make_sample_weighter() -> None:
    """Teach LeRobot's ``make_sample_weighter`` the ``type: csdw`` weighting (idempotent)."""
    import lerobot.utils.sample_weighting as sw

    if getattr(sw.make_sample_weighter, "_csdw", False):
        return
    original = sw.make_sample_weighter

    def make_sample_weighter(config, policy, device, dataset_root=None, dataset_repo_id=None):
        if config is not None and config.type in ("csdw", "csdw_eq7"):
            path = config.progress_path or (
                str(Path(dataset_root) / "weights.parquet") if dataset_root else None
            )
            if path is None:
                raise ValueError(
                    f"sample_weighting.type={config.type} needs progress_path=weights.parquet"
                )
            loss = "lerobot"
            if config.type == "csdw_eq7":
                if getattr(policy, "name", None) != "csdw_flow":
                    raise ValueError(
                        "sample_weighting.type=csdw_eq7 needs --policy.type=csdw_flow (its forward "
                        "reduces eq. 7 itself); use type=csdw for other policies"
                    )
                loss = "eq7"
            return CSDWSampleWeighter(
                path, chunk_size=policy.config.chunk_size, device=device, loss=loss
            )
        return original(config, policy, device, dataset_root, dataset_repo_id)

    make_sample_weighter._csdw = True  # type: ignore[attr-defined]
    sw.make_sample_weighter = make_sample_weighter


def main() -> None:
    """``lerobot-train`` with the CSDW weighter and ACT's per-target forward."""
    patch_act_policy()
    patch_make_sample_weighter()
    from lerobot.scripts.lerobot_train import main as lerobot_main

    sys.exit(lerobot_main())


if __name__ == "__main__":
    main()
