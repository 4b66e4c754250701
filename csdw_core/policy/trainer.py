"""Train one flow-matching policy under one supervision setting (paper eq. 7).

``train(...)`` reads the dataset, labels and weights into a :class:`TrainingSet`
and calls :func:`fit`. :func:`fit` is seeded and deterministic on CPU: step ``k``
draws its batch rows, flow noise and flow times from a generator seeded with
``(seed, k)``, and the learning rate is a pure function of ``k``, so a run
resumed from its last checkpoint reproduces the uninterrupted run exactly.

Outputs in ``out_dir``::

    train_config.json           setting + TrainConfig + training-split summary
    checkpoints/step_XXXXXXX/   resumable checkpoints (see checkpoint.py); checkpoints/last
    policy/                     the final policy (safetensors + config.json + stats.json)
    losses.csv, loss.png        per-step loss, weight mean and learning rate
    train_result.json           summary (steps, final loss, samples/s)

Metrics go through ``callback(step, {"train/loss": ..., "train/weight_mean": ...})``;
this module imports no tracker.
"""

from __future__ import annotations

import contextlib
import csv
import io
import json
import math
import shutil
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import pandas as pd
import torch
from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn

from csdw_core.errors import ConfigError, OutputExistsError
from csdw_core.figures import serialised
from csdw_core.io.atomic import write_text_atomic
from csdw_core.policy.checkpoint import load_checkpoint, save_checkpoint, save_policy
from csdw_core.policy.configuration import TrainConfig
from csdw_core.policy.data import TrainingSet, load_training_set
from csdw_core.policy.loss import weighted_flow_loss
from csdw_core.policy.modeling import ACTION_IS_PAD, ACTION_WEIGHT, FlowMatchingPolicy
from csdw_core.threads import torch_threads

Callback = Callable[[int, dict[str, float]], None]

_RESUME_IGNORED = {"checkpoint_every", "keep_checkpoints", "log_every", "num_threads"}
"""TrainConfig fields that may change between a run and its resumption."""


RUN_INPUT_FILES = {"labels.parquet"}
"""Files a caller may put in a fresh run directory before training (``csdw train`` builds labels there)."""


@dataclass
class TrainResult:
    """What :func:`fit` produced."""

    out_dir: Path
    policy_dir: Path
    setting: str
    steps: int
    final_loss: float
    """Mean loss over the last ``log_every`` steps."""
    resumed_from: int | None
    """The checkpoint step the run resumed from (None = fresh start)."""
    losses_csv: Path
    loss_png: Path
    samples_per_s: float
    """Training examples per second in this process (excluding checkpoint I/O)."""

    def to_json(self) -> str:
        d = asdict(self)
        return json.dumps({k: str(v) if isinstance(v, Path) else v for k, v in d.items()}, indent=2)


def resolve_device(name: str) -> torch.device:
    """'auto' -> CUDA when available, else CPU."""
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if name == "cuda" and not torch.cuda.is_available():
        raise ConfigError("device 'cuda' requested but CUDA is not available", field="device")
    return torch.device(name)


def learning_rate(step: int, cfg: TrainConfig) -> float:
    """Learning rate at optimiser step ``step`` (0-based): linear warm-up, then constant or cosine."""
    if cfg.warmup_steps and step < cfg.warmup_steps:
        return cfg.lr * (step + 1) / cfg.warmup_steps
    if cfg.lr_schedule == "constant":
        return cfg.lr
    span = max(cfg.steps - cfg.warmup_steps, 1)
    progress = min(max(step - cfg.warmup_steps, 0) / span, 1.0)
    lo = cfg.lr * cfg.lr_min_ratio
    return lo + 0.5 * (cfg.lr - lo) * (1.0 + math.cos(math.pi * progress))


def step_generator(seed: int, step: int) -> torch.Generator:
    """The CPU generator of optimiser step ``step``: batch rows, flow noise, flow times."""
    return torch.Generator().manual_seed(int(seed) * 1_000_003 + int(step))


def make_optimizer(policy: torch.nn.Module, cfg: TrainConfig) -> torch.optim.Optimizer:
    return torch.optim.AdamW(policy.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)


def training_step(
    policy: FlowMatchingPolicy,
    optimizer: torch.optim.Optimizer,
    training_set: TrainingSet,
    step: int,
    cfg: TrainConfig,
    device: torch.device,
) -> dict[str, float]:
    """One optimiser step of eq. 7; returns the step's loss and weight statistics."""
    g = step_generator(cfg.seed, step)
    rows = torch.randint(0, len(training_set), (cfg.batch_size,), generator=g).numpy()
    batch = {k: v.to(device) for k, v in training_set.get_batch(rows).items()}
    lr = learning_rate(step, cfg)
    for group in optimizer.param_groups:
        group["lr"] = lr
    use_bf16 = cfg.bf16 and device.type == "cuda"
    with torch.autocast(device_type=device.type, dtype=torch.bfloat16, enabled=use_bf16):
        per_target = policy.compute_loss(batch, generator=g)
    weights = batch[ACTION_WEIGHT] if training_set.setting == "csdw" else None
    loss = weighted_flow_loss(per_target.float(), weights, batch[ACTION_IS_PAD])
    optimizer.zero_grad(set_to_none=True)
    loss.backward()
    if cfg.grad_clip_norm > 0:
        torch.nn.utils.clip_grad_norm_(policy.parameters(), cfg.grad_clip_norm)
    optimizer.step()
    valid = ~batch[ACTION_IS_PAD]
    w = batch[ACTION_WEIGHT][valid]
    return {
        "loss": float(loss.detach()),
        "weight_mean": float(w.mean()) if w.numel() else 0.0,
        "weight_max": float(w.max()) if w.numel() else 0.0,
        "pad_fraction": float((~valid).float().mean()),
        "lr": lr,
    }


def _resume_key(cfg: TrainConfig, setting: str) -> dict:
    d = cfg.model_dump(mode="json")
    for k in _RESUME_IGNORED:
        d.pop(k, None)
    return {"setting": setting, "config": d}


def _last_checkpoint(out_dir: Path) -> Path | None:
    pointer = out_dir / "checkpoints" / "last"
    if not pointer.is_file():
        return None
    d = out_dir / "checkpoints" / pointer.read_text().strip()
    return d if d.is_dir() else None


@serialised
def _write_losses(
    out_dir: Path, rows: list[dict[str, float]], plot: bool = True
) -> tuple[Path, Path]:
    """Write losses.csv (every step) and, with ``plot``, loss.png."""
    buf = io.StringIO()
    fields = ["step", "loss", "weight_mean", "weight_max", "pad_fraction", "lr"]
    writer = csv.DictWriter(buf, fieldnames=fields)
    writer.writeheader()
    for r in rows:
        writer.writerow({k: r[k] for k in fields})
    csv_path = write_text_atomic(out_dir / "losses.csv", buf.getvalue(), overwrite=True)
    png_path = out_dir / "loss.png"
    if rows and plot:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        from csdw_core.io.atomic import atomic_path

        steps = np.array([r["step"] for r in rows])
        loss = np.array([r["loss"] for r in rows])
        k = max(1, len(loss) // 50)
        smooth = np.convolve(loss, np.ones(k) / k, mode="valid")
        fig, ax = plt.subplots(figsize=(6, 3.5))
        ax.plot(steps, loss, lw=0.5, alpha=0.4, label="loss (eq. 7)")
        ax.plot(steps[k - 1 :], smooth, lw=1.5, label=f"moving mean ({k})")
        ax.set_yscale("log")
        ax.set_xlabel("step")
        ax.set_ylabel("training loss")
        ax.legend()
        fig.tight_layout()
        with atomic_path(png_path, overwrite=True) as tmp:
            fig.savefig(tmp, format="png", dpi=110)
        plt.close(fig)
    return csv_path, png_path


def _read_losses(out_dir: Path, upto: int) -> list[dict[str, float]]:
    path = out_dir / "losses.csv"
    if not path.is_file():
        return []
    frame = pd.read_csv(path)
    frame = frame[frame["step"] <= upto]
    return [
        {k: (int(v) if k == "step" else float(v)) for k, v in r.items()}
        for r in frame.to_dict("records")
    ]


TORCH_LOCK = threading.RLock()
"""Held while a run owns torch's process-wide settings (threads, deterministic mode).

Training and in-process evaluation change those settings for their duration;
under a thread task runner two of them would otherwise change each other's
numerics mid-run. Holding this lock makes each run exclusive in its process
(parallel runs belong in separate processes).
"""


@contextlib.contextmanager
def _torch_settings(cfg: TrainConfig):
    with TORCH_LOCK:
        yield from _torch_settings_unlocked(cfg)


def _torch_settings_unlocked(cfg: TrainConfig):
    old_det = torch.are_deterministic_algorithms_enabled()
    old_warn = torch.is_deterministic_algorithms_warn_only_enabled()
    # the one thread policy (csdw_core/threads.py): 1 thread on <= 2 cores unless asked
    with torch_threads(cfg.num_threads):
        try:
            if cfg.deterministic:
                torch.use_deterministic_algorithms(True, warn_only=True)
            yield
        finally:
            torch.use_deterministic_algorithms(old_det, warn_only=old_warn)


def fit(
    training_set: TrainingSet,
    out_dir: str | Path,
    config: TrainConfig | None = None,
    callback: Callback | None = None,
    *,
    overwrite: bool = False,
    progress: bool = True,
    extra_meta: dict | None = None,
) -> TrainResult:
    """Train on ``training_set``, resuming from ``out_dir``'s last checkpoint when it matches.

    Args:
        training_set: the chunked examples of one setting (training split).
        out_dir: run directory (created; an unrelated existing one is refused).
        config: trainer and policy hyperparameters (shared by every setting).
        callback: ``callback(step, metrics)`` every ``log_every`` steps, metrics
            ``train/loss``, ``train/weight_mean``, ``train/weight_max``, ``train/lr``.
        overwrite: discard an existing run in ``out_dir`` instead of resuming it.
        progress: show a rich progress bar on stderr.
        extra_meta: recorded in ``train_config.json`` (e.g. dataset paths).
    """
    cfg = config or TrainConfig()
    out = Path(out_dir)
    if cfg.policy.chunk_size != training_set.chunk_size:
        raise ConfigError(
            f"training set chunks have H={training_set.chunk_size}, policy.chunk_size={cfg.policy.chunk_size}",
            field="policy.chunk_size",
        )
    device = resolve_device(cfg.device)
    key = _resume_key(cfg, training_set.setting)
    meta_path = out / "train_config.json"
    if out.exists() and overwrite:
        # Replace the run, but keep its inputs (labels built for it by `csdw train`).
        for p in out.iterdir():
            if p.name not in RUN_INPUT_FILES:
                shutil.rmtree(p) if p.is_dir() else p.unlink()
    if out.exists() and any(p.name not in RUN_INPUT_FILES for p in out.iterdir()):
        if not meta_path.is_file():
            raise OutputExistsError(
                f"{out} exists and is not a training run; pass --overwrite", file=out
            )
        try:
            stored = json.loads(meta_path.read_text())
        except (json.JSONDecodeError, UnicodeDecodeError) as exc:
            raise ConfigError(f"{meta_path} is not valid JSON: {exc}", file=meta_path) from exc
        if stored.get("resume_key") != key:
            raise ConfigError(
                f"{out} holds a run with another setting or config; use a new --out or --overwrite",
                file=meta_path,
                field="config",
            )
    out.mkdir(parents=True, exist_ok=True)
    if not meta_path.is_file():
        meta = {
            "resume_key": key,
            "setting": training_set.setting,
            "train_config": cfg.model_dump(mode="json"),
            "episodes": training_set.episodes,
            "frames": len(training_set),
            **(extra_meta or {}),
        }
        write_text_atomic(meta_path, json.dumps(meta, indent=2))

    result_path = out / "train_result.json"
    with _torch_settings(cfg):
        start = 0
        resumed_from = None
        ckpt = _last_checkpoint(out)
        if ckpt is not None:
            policy, optimizer, state = load_checkpoint(
                ckpt, lambda p: make_optimizer(p, cfg), device
            )
            start = int(state["step"])
            resumed_from = start
            rows = _read_losses(out, start)
        else:
            torch.manual_seed(cfg.seed)
            policy = FlowMatchingPolicy(
                cfg.policy, training_set.norm_stats(cfg.policy.std_floor)
            ).to(device)
            optimizer = make_optimizer(policy, cfg)
            rows = []
        if start >= cfg.steps and result_path.is_file() and (out / "policy").is_dir():
            stored = json.loads(result_path.read_text())
            return TrainResult(
                out_dir=out,
                policy_dir=out / "policy",
                setting=training_set.setting,
                steps=int(stored["steps"]),
                final_loss=float(stored["final_loss"]),
                resumed_from=resumed_from,
                losses_csv=out / "losses.csv",
                loss_png=out / "loss.png",
                samples_per_s=float(stored["samples_per_s"]),
            )
        policy.train()
        compute_s = 0.0
        console = Console(stderr=True)
        bar = Progress(
            TextColumn(f"train {training_set.setting}"),
            BarColumn(),
            MofNCompleteColumn(),
            TextColumn("loss {task.fields[loss]:.4f}"),
            TimeRemainingColumn(),
            console=console,
            disable=not progress,
        )
        with bar:
            task = bar.add_task("train", total=cfg.steps, completed=start, loss=float("nan"))
            for step in range(start, cfg.steps):
                t0 = time.perf_counter()
                m = training_step(policy, optimizer, training_set, step, cfg, device)
                compute_s += time.perf_counter() - t0
                rows.append({"step": step + 1, **m})
                done = step + 1
                if done % cfg.log_every == 0 or done == cfg.steps:
                    window = rows[-cfg.log_every :]
                    metrics = {
                        f"train/{k}": float(np.mean([r[k] for r in window]))
                        for k in ("loss", "weight_mean", "weight_max", "lr")
                    }
                    bar.update(task, loss=metrics["train/loss"])
                    if callback is not None:
                        callback(done, metrics)
                bar.update(task, completed=done)
                if done % cfg.checkpoint_every == 0 or done == cfg.steps:
                    _checkpoint(out, policy, optimizer, done, training_set.setting, cfg, rows)
        policy_dir = save_policy(out / "policy", policy.eval(), overwrite=True)
        csv_path, png_path = _write_losses(out, rows)
        trained = cfg.steps - start
        result = TrainResult(
            out_dir=out,
            policy_dir=policy_dir,
            setting=training_set.setting,
            steps=cfg.steps,
            final_loss=float(np.mean([r["loss"] for r in rows[-cfg.log_every :]]))
            if rows
            else float("nan"),
            resumed_from=resumed_from,
            losses_csv=csv_path,
            loss_png=png_path,
            samples_per_s=trained * cfg.batch_size / compute_s if compute_s > 0 else float("nan"),
        )
        write_text_atomic(result_path, result.to_json(), overwrite=True)
        return result


def _checkpoint(out, policy, optimizer, step, setting, cfg, rows) -> None:
    ckdir = out / "checkpoints"
    name = f"step_{step:07d}"
    state = {"step": step, "setting": setting, "train_config": cfg.model_dump(mode="json")}
    save_checkpoint(ckdir / name, policy, optimizer, state, overwrite=True)
    _write_losses(out, rows, plot=False)
    write_text_atomic(ckdir / "last", name, overwrite=True)
    kept = sorted(p for p in ckdir.glob("step_*") if p.is_dir())
    for old in kept[: -cfg.keep_checkpoints]:
        shutil.rmtree(old, ignore_errors=True)


def train(
    dataset_root: str | Path,
    labels: pd.DataFrame | str | Path,
    weights: pd.DataFrame | str | Path | None,
    setting: str,
    out_dir: str | Path,
    config: TrainConfig | None = None,
    callback: Callback | None = None,
    *,
    overwrite: bool = False,
    progress: bool = True,
) -> TrainResult:
    """Train a policy on a LeRobot dataset under ``setting`` (state, command, hybrid, csdw).

    Args:
        dataset_root: LeRobot dataset directory.
        labels: labels.parquet (or its DataFrame) from ``csdw_core.labels``.
        weights: weights.parquet (or DataFrame); used by ``csdw`` only.
        setting: one of ``csdw_core.constants.SETTINGS``.
        out_dir: run directory (resumed when it holds the same run).
        config: hyperparameters shared by every setting (default :class:`TrainConfig`).
        callback: metrics sink ``callback(step, {"train/loss": ..., ...})``.
    """
    cfg = config or TrainConfig()
    episodes: Sequence[int] | None = cfg.train_episodes
    ts = load_training_set(
        dataset_root,
        labels,
        weights,
        setting,
        cfg.policy.chunk_size,
        episodes=episodes,
        image_keys=cfg.policy.image_keys,
    )
    meta = {
        "dataset_root": str(dataset_root),
        "labels": None if isinstance(labels, pd.DataFrame) else str(labels),
        "weights": None if weights is None or isinstance(weights, pd.DataFrame) else str(weights),
    }
    return fit(ts, out_dir, cfg, callback, overwrite=overwrite, progress=progress, extra_meta=meta)
