"""Train one flow-matching policy under one supervision setting (paper eq. 7).

``train(...)`` reads the dataset, labels and weights into a :class:`TrainingSet`
and calls :func:`fit`. :func:`fit` is seeded and deterministic on CPU: step ``k``
draws its batch rows, flow noise and flow times from a generator seeded with
``(seed, k)``, and the learning rate is a pure function of ``k``, so a run
resumed from its last checkpoint reproduces the uninterrupted run exactly.

Outputs in ``out_dir``::

    .csdw-output.json           marker: this directory is a csdw training run
    train_config.json           setting + TrainConfig + training-split summary + resume key
    labels.parquet              the labels ``csdw train`` built for this run (when it built them)
    checkpoints/step_XXXXXXX/   resumable checkpoints (see checkpoint.py); checkpoints/last
    policy/                     the final policy (safetensors + config.json + stats.json)
    losses.csv, loss.png        per-step loss, weight mean and learning rate
    train_result.json           summary (steps, final loss, samples/s; paths relative to out_dir)

A run directory is resumed only when its resume key (setting, config, a content
hash of the training examples and fingerprints of the dataset, labels, weights
and whatever the caller adds: calibration, scoring config) equals the new one;
otherwise the refusal names what differs. ``overwrite`` discards only a
directory that is a csdw training run; anything else is refused untouched. The
decision is taken before anything is written, and a fresh run directory appears
atomically with its config (and labels) inside.

Metrics go through ``callback(step, {"train/loss": ..., "train/weight_mean": ...})``;
this module imports no tracker.
"""

from __future__ import annotations

import contextlib
import csv
import hashlib
import io
import json
import math
import os
import re
import shutil
import threading
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd
import torch
from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn

from csdw_core.errors import ConfigError, OutputExistsError
from csdw_core.figures import serialised
from csdw_core.io.atomic import (
    MARKER,
    atomic_dir,
    clean_stale_staging,
    mark_output,
    output_kind,
    write_text_atomic,
)
from csdw_core.policy.checkpoint import load_checkpoint, save_checkpoint, save_policy
from csdw_core.policy.configuration import TrainConfig
from csdw_core.policy.data import TrainingSet, load_training_set
from csdw_core.policy.loss import weighted_flow_loss
from csdw_core.policy.modeling import ACTION_IS_PAD, ACTION_WEIGHT, FlowMatchingPolicy
from csdw_core.settings import get_setting
from csdw_core.threads import torch_threads

Callback = Callable[[int, dict[str, float]], None]

_RESUME_IGNORED = {"checkpoint_every", "keep_checkpoints", "log_every", "num_threads"}
"""TrainConfig fields that may change between a run and its resumption."""


RUN_KIND = "training-run"
"""The marker kind of a run directory (:mod:`csdw_core.io.atomic`)."""

RUN_CONFIG = "train_config.json"
_STAGING_NAME = re.compile(r"^\..+\.csdw-.+\.tmp$")

InitialFiles = Mapping[str, Callable[[Path], None]]
"""File name -> writer of that file, put into a fresh run directory before it appears."""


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
    numerics: dict = field(default_factory=dict)
    """What decides the float results beyond the seed (:func:`numerics`): recorded, because
    another CPU (kernels chosen by its instruction set) or torch build gives other bits."""

    def to_json(self) -> str:
        """The summary written as ``train_result.json`` inside ``out_dir``.

        Paths are written relative to ``out_dir`` (``"."``, ``"policy"``, ...): the
        directory may be renamed after it is written (a pipeline stage trains in a
        staging directory and publishes it atomically), and the file travels with it.
        """
        d = asdict(self)

        def rel(v: Path) -> str:
            try:
                return Path(v).relative_to(self.out_dir).as_posix()
            except ValueError:
                return str(v)

        return json.dumps({k: rel(v) if isinstance(v, Path) else v for k, v in d.items()}, indent=2)


def resolve_device(name: str) -> torch.device:
    """'auto' -> CUDA when available, else CPU."""
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if name == "cuda" and not torch.cuda.is_available():
        raise ConfigError("device 'cuda' requested but CUDA is not available", field="device")
    return torch.device(name)


def numerics(device: torch.device) -> dict[str, str | int | bool]:
    """The settings a run's bits depend on besides its config and data (recorded with it).

    On one machine and build, a seeded run is bit-identical; across machines torch's own
    vector kernels (``cpu_capability``, chosen from the CPU's instruction set unless
    ``ATEN_CPU_CAPABILITY`` pins it) and MKL's GEMM code path (``MKL_CBWR`` pins it) may
    differ, and so may the trained weights.
    """
    info: dict[str, str | int | bool] = {
        "torch": torch.__version__,
        "device": str(device),
        "cpu_capability": torch.backends.cpu.get_cpu_capability(),
        "blas_mkl": bool(torch.backends.mkl.is_available()),
        "intra_op_threads": torch.get_num_threads(),
        "deterministic_algorithms": torch.are_deterministic_algorithms_enabled(),
    }
    for env in ("ATEN_CPU_CAPABILITY", "MKL_CBWR", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
        if os.environ.get(env):
            info[env] = os.environ[env]
    if device.type == "cuda":
        info["cuda_device"] = torch.cuda.get_device_name(device)
    return info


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
    weights = batch[ACTION_WEIGHT] if get_setting(training_set.setting).weighted else None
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


def fingerprint_path(path: str | Path) -> str:
    """sha256 of a file, or of a directory's files (relative names + bytes; markers excluded)."""
    path = Path(path)
    h = hashlib.sha256()
    if path.is_file():
        files = [path]
    else:
        files = sorted(
            p
            for p in path.rglob("*")
            if p.is_file() and p.name != MARKER and not _STAGING_NAME.match(p.name)
        )
    for f in files:
        h.update((f.name if f == path else str(f.relative_to(path))).encode() + b"\0")
        with f.open("rb") as fh:
            h.update(hashlib.file_digest(fh, "sha256").digest())
    return h.hexdigest()


def fingerprint_table(table: pd.DataFrame) -> str:
    """sha256 of a table's content (written as parquet in memory; list columns included)."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    buf = pa.BufferOutputStream()
    pq.write_table(pa.Table.from_pandas(table, preserve_index=False), buf)
    return hashlib.sha256(buf.getvalue().to_pybytes()).hexdigest()


def fingerprint_input(value: pd.DataFrame | str | Path | None) -> str | None:
    """Fingerprint of a training input given as a path or an in-memory table (None stays None)."""
    if value is None:
        return None
    if isinstance(value, pd.DataFrame):
        return fingerprint_table(value)
    if isinstance(value, str | Path):
        return fingerprint_path(value)
    if hasattr(value, "targets") and hasattr(value, "hybrid_mask"):  # a LabelTable
        arrays = {
            "index": value.index,
            "episode_index": value.episode_index,
            "frame_index": value.frame_index,
            "hybrid_mask": value.hybrid_mask,
            **{f"target:{k}": v for k, v in sorted(value.targets.items())},
        }
        return _hash_arrays(arrays.items(), json.dumps(value.metadata, sort_keys=True, default=str))
    raise TypeError(f"cannot fingerprint a {type(value).__name__}")


def _hash_arrays(arrays, extra: str = "") -> str:
    h = hashlib.sha256(extra.encode())
    for name, arr in arrays:
        a = np.ascontiguousarray(arr)
        h.update(f"{name}:{a.dtype.str}:{a.shape}".encode())
        h.update(a.tobytes())
    return h.hexdigest()


def training_set_fingerprint(ts: TrainingSet) -> str:
    """sha256 of the examples a run trains on (keys, observations, targets, weights)."""
    arrays = [
        ("index", ts.index),
        ("episode_index", ts.episode_index),
        ("frame_index", ts.frame_index),
        ("targets", ts.targets),
        ("weight", ts.weight),
        *sorted(ts.observations.items()),
    ]
    return _hash_arrays(arrays)


def _resume_key(
    cfg: TrainConfig, setting: str, ts: TrainingSet | None = None, inputs: Mapping | None = None
) -> dict:
    d = cfg.model_dump(mode="json")
    for k in _RESUME_IGNORED:
        d.pop(k, None)
    key: dict = {"setting": setting, "config": d}
    if ts is not None:
        key["training_set"] = training_set_fingerprint(ts)
    key["inputs"] = dict(sorted((inputs or {}).items()))
    return key


def _short(v) -> str:
    text = json.dumps(v) if not isinstance(v, str) else v
    return text[:12] if isinstance(v, str) and len(v) == 64 else text


def key_differences(stored: dict, key: dict) -> list[str]:
    """What differs between a run's stored resume key and a new one, in words."""
    if not isinstance(stored, dict):
        return ["the stored resume key is not a JSON object"]
    diffs = []
    if stored.get("setting") != key.get("setting"):
        diffs.append(f"setting ({stored.get('setting')} -> {key.get('setting')})")
    old_cfg, new_cfg = stored.get("config") or {}, key.get("config") or {}
    flat_old, flat_new = _flatten(old_cfg), _flatten(new_cfg)
    for name in sorted(set(flat_old) | set(flat_new)):
        if flat_old.get(name) != flat_new.get(name):
            diffs.append(
                f"config.{name} ({_short(flat_old.get(name))} -> {_short(flat_new.get(name))})"
            )
    if "inputs" not in stored:
        diffs.append("input fingerprints (the run was made by an older csdw that recorded none)")
        return diffs
    old_in, new_in = stored.get("inputs") or {}, key.get("inputs") or {}
    for name in sorted(set(old_in) | set(new_in)):
        if old_in.get(name) != new_in.get(name):
            diffs.append(f"{name} ({_short(old_in.get(name))} -> {_short(new_in.get(name))})")
    if stored.get("training_set") != key.get("training_set") and "training_set" in key:
        if not any(d.split(" ")[0] in ("dataset", "labels", "weights") for d in diffs):
            diffs.append("training examples (content hash of dataset, labels and weights)")
    return diffs


def _flatten(d: dict, prefix: str = "") -> dict:
    out = {}
    for k, v in d.items():
        if isinstance(v, dict):
            out |= _flatten(v, f"{prefix}{k}.")
        else:
            out[f"{prefix}{k}"] = v
    return out


def _stored_run(out: Path) -> dict | None:
    """The train_config.json of a csdw training run at ``out``, or None when it is not one."""
    kind = output_kind(out)
    meta_path = out / RUN_CONFIG
    if kind is not None and kind != RUN_KIND:
        return None
    try:
        stored = json.loads(meta_path.read_text())
    except (OSError, ValueError):
        stored = None
    if not isinstance(stored, dict) or "resume_key" not in stored:
        # marked but without config: a run killed while it was being published is not possible
        # (it appears atomically), so this is damage; treat it as a run only if marked.
        return {"resume_key": None} if kind == RUN_KIND else None
    return stored


def plan_run(out: str | Path, overwrite: bool, key: dict | None = None) -> str:
    """Decide what to do with run directory ``out`` without writing anything.

    Returns ``"new"`` (absent or an empty directory), ``"resume"`` (a csdw training run
    with the same resume key; only when ``key`` is given) or ``"replace"`` (a csdw
    training run and ``overwrite``). With ``key=None`` only the checks that need no key
    are made (a caller's early check before it loads data).

    Raises:
        OutputExistsError: ``out`` is a file, or a non-empty directory that is not a csdw
            training run (never touched, whatever ``overwrite`` says).
        ConfigError: ``out`` holds a run with another resume key (what differs is named).
    """
    out = Path(out)
    clean_stale_staging(out)  # a writer killed mid-replace: its old run is put back first
    if not os.path.lexists(out):
        return "new"
    if not out.is_dir() or out.is_symlink():
        raise OutputExistsError(
            f"{out} exists and is not a directory; a training run needs a directory --out",
            file=out,
        )
    if not any(out.iterdir()):
        return "new"
    stored = _stored_run(out)
    if stored is None:
        raise OutputExistsError(
            f"{out} exists and is not a csdw training run (no {MARKER} of kind {RUN_KIND} or "
            f"{RUN_CONFIG} with a resume key); it is never reused or deleted, --overwrite "
            "included: choose another --out",
            file=out,
        )
    if overwrite:
        return "replace"
    if key is None:
        return "resume"
    diffs = key_differences(stored.get("resume_key"), key)
    if diffs:
        raise ConfigError(
            f"{out} holds a training run made with other inputs: {'; '.join(diffs)}. "
            "Use another --out, or --overwrite to discard that run",
            file=out / RUN_CONFIG,
            field=diffs[0].split(" ")[0],
        )
    return "resume"


def _publish_run(out: Path, mode: str, meta: dict, initial_files: InitialFiles | None) -> None:
    """Make ``out`` a fresh run directory (config, marker, initial files) in one rename."""
    if mode == "new" and out.is_dir():
        out.rmdir()  # an empty directory given (or made) for the run
    if mode == "replace" and output_kind(out) is None:
        mark_output(out, RUN_KIND)  # a run of an older csdw: identified by its train_config.json
    with atomic_dir(out, overwrite=mode == "replace", kind=RUN_KIND) as tmp:
        tmp.mkdir()
        (tmp / RUN_CONFIG).write_text(json.dumps(meta, indent=2))
        for name, writer in (initial_files or {}).items():
            writer(tmp / name)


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
            fig.savefig(tmp, format="png", dpi=110, metadata={"Software": "csdw"})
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
    inputs: Mapping[str, str | None] | None = None,
    initial_files: InitialFiles | None = None,
) -> TrainResult:
    """Train on ``training_set``, resuming from ``out_dir``'s last checkpoint when it matches.

    Args:
        training_set: the chunked examples of one setting (training split).
        out_dir: run directory (created; anything but a csdw training run is refused).
        config: trainer and policy hyperparameters (shared by every setting).
        callback: ``callback(step, metrics)`` every ``log_every`` steps, metrics
            ``train/loss``, ``train/weight_mean``, ``train/weight_max``, ``train/lr``.
        overwrite: discard an existing csdw training run in ``out_dir`` instead of resuming it.
        progress: show a rich progress bar on stderr.
        extra_meta: recorded in ``train_config.json`` (e.g. dataset paths).
        inputs: fingerprints of the run's inputs (name -> hash), part of the resume key.
        initial_files: files written into a fresh run directory before it appears
            (``csdw train`` puts the labels it built there).
    """
    cfg = config or TrainConfig()
    out = Path(out_dir)
    if cfg.policy.chunk_size != training_set.chunk_size:
        raise ConfigError(
            f"training set chunks have H={training_set.chunk_size}, policy.chunk_size={cfg.policy.chunk_size}",
            field="policy.chunk_size",
        )
    device = resolve_device(cfg.device)
    key = _resume_key(cfg, training_set.setting, training_set, inputs)
    mode = plan_run(out, overwrite, key)
    if mode != "resume":
        meta = {
            "resume_key": key,
            "setting": training_set.setting,
            "train_config": cfg.model_dump(mode="json"),
            "episodes": training_set.episodes,
            "frames": len(training_set),
            **(extra_meta or {}),
        }
        _publish_run(out, mode, meta, initial_files)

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
            numerics=numerics(device),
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
    inputs: Mapping[str, str | None] | None = None,
    initial_files: InitialFiles | None = None,
) -> TrainResult:
    """Train a policy on a LeRobot dataset under ``setting`` (state, command, hybrid, csdw).

    Args:
        dataset_root: LeRobot dataset directory.
        labels: labels.parquet (or its DataFrame) from ``csdw_core.labels``.
        weights: weights.parquet (or DataFrame); used by ``csdw`` only.
        setting: a registered setting (:mod:`csdw_core.settings`).
        out_dir: run directory (resumed when it holds the same run).
        config: hyperparameters shared by every setting (default :class:`TrainConfig`).
        callback: metrics sink ``callback(step, {"train/loss": ..., ...})``.
        inputs: further input fingerprints for the resume key (e.g. the calibration the
            labels were built from); dataset, labels and weights are fingerprinted here.
        initial_files: see :func:`fit`.
    """
    cfg = config or TrainConfig()
    plan_run(out_dir, overwrite)  # refuse a foreign --out before reading anything
    episodes: Sequence[int] | None = cfg.train_episodes
    ts = load_training_set(
        dataset_root,
        labels,
        weights,
        setting,
        cfg.policy.chunk_size,
        episodes=episodes,
        image_keys=cfg.policy.image_keys,
        image_size=cfg.policy.image_size,
    )
    meta = {
        "dataset_root": str(dataset_root),
        "labels": None if isinstance(labels, pd.DataFrame) else str(labels),
        "weights": None if weights is None or isinstance(weights, pd.DataFrame) else str(weights),
    }
    fingerprints = {
        "dataset": fingerprint_path(dataset_root),
        "labels": fingerprint_input(labels),
        "weights": fingerprint_input(weights),
        **(inputs or {}),
    }
    return fit(
        ts,
        out_dir,
        cfg,
        callback,
        overwrite=overwrite,
        progress=progress,
        extra_meta=meta,
        inputs=fingerprints,
        initial_files=initial_files,
    )
