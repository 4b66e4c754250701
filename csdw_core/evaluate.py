"""Evaluate a trained policy by rollouts in the benchmark envs: stage success with Wilson intervals.

Trial ``i`` of ``evaluate(run_dir, task, trials, seed)`` resets the env with seed
``seed + i`` and samples the policy's flow noise from a generator with the same
seed, so every setting meets the same initial conditions (a paired comparison)
and a rerun gives the same trials. Outputs (``RUN_DIR/eval/TASK/`` by default)::

    trials.parquet   one row per trial: trial, seed, steps, duration_s, success,
                     <stage> (bool, reached), time_to_<stage>_s (NaN if not reached),
                     stages_reached, replans: outcomes only, so the same policy and seeds
                     give a byte-identical file
    summary.json     {stage: {rate, ci_low, ci_high, successes, trials}}
    eval.json        task, setting, seeds, workers, trials per minute, each trial's wall
                     time (``trial_wall_s``, the only measure that changes between reruns),
                     video paths
    videos/          MP4s of the first ``videos`` trials (offscreen rendering)

Trials run in a ``spawn`` process pool when more than one worker is asked for
(or videos are recorded, so that ``MUJOCO_GL=egl`` is set before mujoco loads);
each worker imports :mod:`csdw_core.sim`, loads the policy once and uses one
torch thread.
"""

from __future__ import annotations

import json
import math
import multiprocessing as mp
import os
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from csdw_core.constants import TASK_STAGES
from csdw_core.errors import ConfigError, CsdwError
from csdw_core.io.atomic import atomic_path, write_text_atomic
from csdw_core.threads import available_cores, resolve_threads

COMMAND_HZ = 30.0
"""One env step is one command period (1/30 s)."""


DEFAULT_TRIAL_SEED = 10_000
"""First trial seed by default: apart from the simulator's demonstration seeds (0, 1, ...)."""


def demo_seeds(run_dir: str | Path) -> set[int]:
    """Seeds of the demonstrations a training run learned from (empty when none are recorded).

    Read from the run's ``train_config.json`` (``dataset_root``) and that dataset's
    ``meta/csdw_ingest.json`` (each kept episode's ``seed``, recorded at ingest
    from the log's ``episode`` metadata).
    """
    import json

    run = Path(run_dir)
    cfg = (
        run / "train_config.json"
        if (run / "train_config.json").is_file()
        else run.parent / "train_config.json"
    )
    try:
        root = json.loads(cfg.read_text()).get("dataset_root")
        meta = json.loads((Path(root) / "meta" / "csdw_ingest.json").read_text())
    except (OSError, ValueError, TypeError, AttributeError):
        return set()
    episodes = (meta.get("report") or {}).get("episodes") or [] if isinstance(meta, dict) else []
    return {
        int(e["seed"])
        for e in episodes
        if isinstance(e, dict) and e.get("status") == "kept" and isinstance(e.get("seed"), int)
    }


def wilson_interval(successes: int, n: int, z: float = 1.96) -> tuple[float, float]:
    """95% (by default) Wilson score interval ``(lo, hi)`` for ``successes`` out of ``n`` trials.

    ``center = (p + z^2/2n) / (1 + z^2/n)``, ``half = z sqrt(p(1-p)/n + z^2/4n^2) / (1 + z^2/n)``.
    ``n = 0`` gives ``(0, 1)`` (no information).
    """
    if n < 0 or successes < 0 or successes > n:
        raise ValueError(f"need 0 <= successes <= n, got successes={successes}, n={n}")
    if z <= 0:
        raise ValueError(f"z must be > 0, got {z}")
    if n == 0:
        return 0.0, 1.0
    p = successes / n
    z2 = z * z
    denom = 1.0 + z2 / n
    center = (p + z2 / (2 * n)) / denom
    half = z * math.sqrt(p * (1 - p) / n + z2 / (4 * n * n)) / denom
    lo, hi = max(0.0, center - half), min(1.0, center + half)
    if successes == 0:
        lo = 0.0
    if successes == n:
        hi = 1.0
    return lo, hi


@dataclass
class EvalSummary:
    """What :func:`evaluate` produced."""

    task: str
    setting: str | None
    trials: int
    seed: int
    stages: dict[str, dict[str, float]]
    """stage -> {rate, ci_low, ci_high, successes, trials}."""
    out_dir: Path
    trials_path: Path
    summary_path: Path
    videos: list[Path] = field(default_factory=list)
    trials_per_min: float = float("nan")
    workers: int = 1
    video_error: str | None = None


def policy_dir_of(run_dir: str | Path) -> Path:
    """The policy directory of a run: ``RUN_DIR/policy``, else its last checkpoint, else RUN_DIR."""
    run = Path(run_dir)
    if (run / "policy" / "model.safetensors").is_file():
        return run / "policy"
    pointer = run / "checkpoints" / "last"
    if pointer.is_file():
        d = run / "checkpoints" / pointer.read_text().strip()
        if (d / "model.safetensors").is_file():
            return d
    if (run / "model.safetensors").is_file():
        return run
    raise CsdwError(f"{run} holds no trained policy (policy/ or checkpoints/)", file=run)


_POLICY_CACHE: dict[str, Any] = {}


def _load_cached(policy_dir: str):
    if policy_dir not in _POLICY_CACHE:
        from csdw_core.policy.checkpoint import load_policy

        _POLICY_CACHE.clear()
        _POLICY_CACHE[policy_dir] = load_policy(policy_dir, "cpu")
    return _POLICY_CACHE[policy_dir]


def _trial_record(
    task: str, seed: int, steps: int, info: dict, reached_at: dict[str, float], replans: int
) -> dict[str, Any]:
    """A trial's row: seed, steps, duration, success, per-stage reached flag and time."""
    stages = TASK_STAGES[task]
    rec: dict[str, Any] = {
        "seed": int(seed),
        "steps": steps,
        "duration_s": steps / COMMAND_HZ,
        "success": bool(info.get("is_success", stages[-1] in reached_at)),
    }
    for s in stages:
        rec[s] = s in reached_at
        rec[f"time_to_{s}_s"] = reached_at.get(s, float("nan"))
    rec["stages_reached"] = sum(rec[s] for s in stages)
    rec["replans"] = replans
    return rec


def _env_kwargs(policy) -> dict[str, Any]:
    # render at the simulator's camera size (the size ``csdw simulate --pixels`` records);
    # the controller resizes each frame exactly as the training frames were resized
    return {"obs_type": "pixels_agent_pos"} if policy.config.image_keys else {}


ROLLOUT_BATCH = 10
"""Trials stepped in lockstep by :func:`rollout_many` (one policy call for all of them)."""


def rollout_many(
    policy,
    task: str,
    seeds: list[int],
    *,
    sim_config: dict | None = None,
    max_steps: int | None = None,
    temporal_ensemble: float | None = None,
) -> list[dict[str, Any]]:
    """Trials for several seeds at once: one env per seed, stepped in lockstep, and one policy
    call per step for every trial that needs a chunk (a batch instead of one call each).

    Each trial keeps its own controller and flow-noise generator (seeded with its seed, as in
    :func:`rollout`), so a trial's noise, observations and targets are its own; the batched
    matrix products can differ from batch-of-one ones in the last bits, so outcomes equal
    :func:`rollout`'s up to that rounding, and reruns with the same grouping are identical.
    Records as :func:`rollout`'s; ``wall_s`` is the group's wall time shared evenly.
    """
    import torch

    import csdw_core.sim as sim
    from csdw_core.execution import make_controller
    from csdw_core.policy.modeling import step_all

    stages = TASK_STAGES[task]
    envs: list[Any] = []
    t0 = time.perf_counter()
    try:
        ctls, obs, infos = [], [], []
        for seed in seeds:
            envs.append(sim.make_env(task, config=sim_config, **_env_kwargs(policy)))
            ctls.append(
                make_controller(
                    policy, temporal_ensemble, generator=torch.Generator().manual_seed(int(seed))
                )
            )
            o, info = envs[-1].reset(seed=int(seed))
            obs.append(o)
            infos.append(info)
        reached: list[dict[str, float]] = [{} for _ in seeds]
        steps = [0] * len(seeds)
        active = list(range(len(seeds)))
        while active:
            targets = step_all(policy, [ctls[i] for i in active], [obs[i] for i in active])
            still = []
            for i, target in zip(active, targets, strict=True):
                obs[i], _, terminated, truncated, infos[i] = envs[i].step(target)
                steps[i] += 1
                for s in stages:
                    if infos[i]["stages"].get(s) and s not in reached[i]:
                        reached[i][s] = steps[i] / COMMAND_HZ
                if not (
                    terminated or truncated or (max_steps is not None and steps[i] >= max_steps)
                ):
                    still.append(i)
            active = still
    finally:
        for env in envs:
            env.close()
    wall = (time.perf_counter() - t0) / max(len(seeds), 1)
    records = []
    for i, seed in enumerate(seeds):
        rec = _trial_record(task, seed, steps[i], infos[i], reached[i], ctls[i].replans)
        rec["wall_s"] = wall
        records.append(rec)
    return records


def rollout(
    policy,
    task: str,
    seed: int,
    *,
    sim_config: dict | None = None,
    max_steps: int | None = None,
    video_path: Path | None = None,
    video_size: tuple[int, int] = (240, 320),
    temporal_ensemble: float | None = None,
) -> dict[str, Any]:
    """One trial: reset with ``seed``, act with the policy until the end.

    ``temporal_ensemble``: None executes the receding horizon (``n_action_steps`` targets per
    chunk); a coefficient ensembles a chunk per step (:mod:`csdw_core.execution`).

    Returns the trial record (seed, steps, duration, per-stage reached flag and time).
    """
    import torch

    import csdw_core.sim as sim
    from csdw_core.execution import make_controller

    stages = TASK_STAGES[task]
    image_keys = policy.config.image_keys
    kw = _env_kwargs(policy)
    if video_path is not None:
        kw["render_mode"] = "rgb_array"
        if not image_keys:
            kw["image_size"] = video_size
    env = sim.make_env(task, config=sim_config, **kw)
    frames: list[np.ndarray] = []
    try:
        ctl = make_controller(
            policy, temporal_ensemble, generator=torch.Generator().manual_seed(int(seed))
        )
        t0 = time.perf_counter()
        obs, info = env.reset(seed=int(seed))
        reached_at: dict[str, float] = {}
        steps = 0
        while True:
            if video_path is not None:
                frames.append(env.render())
            obs, _, terminated, truncated, info = env.step(ctl.act(obs))
            steps += 1
            for s in stages:
                if info["stages"].get(s) and s not in reached_at:
                    reached_at[s] = steps / COMMAND_HZ
            if terminated or truncated or (max_steps is not None and steps >= max_steps):
                break
        if video_path is not None:
            frames.append(env.render())
    finally:
        env.close()
    rec = _trial_record(task, seed, steps, info, reached_at, ctl.replans)
    rec["wall_s"] = time.perf_counter() - t0
    if video_path is not None and frames:
        _write_video(video_path, frames)
        rec["video"] = str(video_path)
    return rec


def _write_video(path: Path, frames: list[np.ndarray]) -> None:
    import imageio.v3 as iio

    arr = np.stack(frames)
    h, w = arr.shape[1] // 2 * 2, arr.shape[2] // 2 * 2  # libx264 needs even sizes
    data = iio.imwrite(
        "<bytes>",
        arr[:, :h, :w],
        plugin="pyav",
        codec="libx264",
        fps=int(COMMAND_HZ),
        extension=".mp4",
    )
    path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_path(path, overwrite=True) as tmp:
        tmp.write_bytes(data)


def _trial_worker(args: dict[str, Any]) -> list[dict[str, Any]]:
    """Pool entry point (module level, so ``spawn`` can import it): one group of trials, a
    single trial with its video, or up to :data:`ROLLOUT_BATCH` stepped in lockstep."""
    import torch

    torch.set_num_threads(resolve_threads(args.get("threads")))
    policy = _load_cached(args["policy_dir"])
    common = {
        "sim_config": args.get("sim_config"),
        "max_steps": args.get("max_steps"),
        "temporal_ensemble": args.get("temporal_ensemble"),
    }
    if not args.get("video"):
        recs = rollout_many(policy, args["task"], args["seeds"], **common)
        return [rec | {"trial": t} for rec, t in zip(recs, args["trials"], strict=True)]
    (seed,), (trial,) = args["seeds"], args["trials"]
    video = Path(args["video"])
    try:
        rec = rollout(policy, args["task"], seed, video_path=video, **common)
    except (CsdwError, RuntimeError) as exc:
        # rendering failed (no EGL): run the trial again without the video
        rec = rollout(policy, args["task"], seed, **common)
        rec["video_error"] = str(exc)
    return [rec | {"trial": trial}]


def _worker_init() -> None:
    os.environ.setdefault("MUJOCO_GL", "egl")
    import csdw_core.sim  # noqa: F401  (registers the envs in the worker)


def _pool_worker_init() -> None:
    """A rollout pool worker's start: it leaves with a killed parent (processes.watch_parent)."""
    from csdw_core.processes import watch_parent

    watch_parent()
    _worker_init()


TRIALS_PER_EXTRA_WORKER = 8
"""Default pool sizing, from issue 16's measurement on the shared 2-core machine with a
bytecode-compiled venv: a spawned worker starts in 2.4-3.7 s, and two workers beat one
from 8 trials (1.17x; 1.46x at 32 trials). So one extra worker per 8 trials, at most
one per available core."""


def default_workers(trials: int) -> int:
    """Processes for ``trials`` rollouts when none is asked for: 1 + one per 8 trials, at most the cores."""
    return max(1, min(available_cores(), 1 + trials // TRIALS_PER_EXTRA_WORKER))


def evaluate(
    run_dir: str | Path,
    task: str,
    trials: int,
    seed: int = 0,
    workers: int | None = None,
    videos: int = 0,
    *,
    out_dir: str | Path | None = None,
    sim_config: dict | None = None,
    max_steps: int | None = None,
    temporal_ensemble: float | None = None,
    overwrite: bool = False,
    progress: bool = True,
) -> EvalSummary:
    """Roll the run's policy out ``trials`` times in ``task`` and summarise stage success.

    Args:
        run_dir: a training run directory (``policy/`` or ``checkpoints/``) or a policy dir.
        task: a task of ``csdw_core.constants.TASKS`` (or its gym id / env name).
        trials: number of trials ``n``; trial ``i`` uses seed ``seed + i``.
        seed: first trial seed (the same for every setting: paired comparison).
        workers: processes (None = :func:`default_workers`); 1 = in this process.
        videos: record MP4s of the first ``videos`` trials.
        out_dir: where to write (default ``RUN_DIR/eval/TASK``).
        sim_config: :class:`csdw_core.sim.SimConfig` fields (ablations), shared by every trial.
        max_steps: cap on env steps per trial (None = the env's time limit).
        temporal_ensemble: execute by temporal ensembling with this coefficient
            (:mod:`csdw_core.execution`); None = the policy's receding horizon.
        overwrite: replace an existing evaluation.
    """
    from rich.console import Console
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

    from csdw_core.sim import resolve_task

    task = resolve_task(task)
    if trials < 1:
        raise ConfigError(f"trials must be >= 1, got {trials}", field="trials")
    if videos < 0:
        raise ConfigError(f"videos must be >= 0, got {videos}", field="videos")
    if workers is not None and workers < 1:
        raise ConfigError(f"workers must be >= 1, got {workers}", field="workers")
    if temporal_ensemble is not None and not (
        math.isfinite(temporal_ensemble) and temporal_ensemble >= 0
    ):
        raise ConfigError(
            f"temporal ensembling coefficient must be finite and >= 0, got {temporal_ensemble}",
            field="temporal_ensemble",
        )
    run = Path(run_dir)
    policy_dir = policy_dir_of(run)
    out = Path(out_dir) if out_dir is not None else run / "eval" / task
    summary_path, trials_path = out / "summary.json", out / "trials.parquet"
    for p in (summary_path, trials_path):
        if p.exists() and not overwrite:
            from csdw_core.errors import OutputExistsError

            raise OutputExistsError(f"{p} already exists; pass --overwrite to replace it", file=p)
    setting = None
    meta_file = run / "train_config.json"
    if meta_file.is_file():
        setting = json.loads(meta_file.read_text()).get("setting")
    _load_cached(str(policy_dir))  # fail early (and in this process) on a bad checkpoint
    n_workers = min(trials, workers or default_workers(trials))
    common = {
        "policy_dir": str(policy_dir),
        "task": task,
        "sim_config": sim_config,
        "max_steps": max_steps,
        "temporal_ensemble": temporal_ensemble,
        "threads": resolve_threads(workers=n_workers),
    }
    n_video = min(videos, trials)
    jobs = [
        common
        | {
            "seeds": [seed + i],
            "trials": [i],
            "video": str(out / "videos" / f"trial_{i:03d}_seed_{seed + i}.mp4"),
        }
        for i in range(n_video)
    ]
    # the other trials in lockstep groups: at most ROLLOUT_BATCH each, at least one per worker
    rest = list(range(n_video, trials))
    size = min(ROLLOUT_BATCH, max(1, -(-len(rest) // n_workers)))
    for k in range(0, len(rest), size):
        group = rest[k : k + size]
        jobs.append(common | {"seeds": [seed + i for i in group], "trials": group, "video": None})
    if videos:
        os.environ.setdefault("MUJOCO_GL", "egl")
    records: list[dict[str, Any]] = []
    t0 = time.perf_counter()
    bar = Progress(
        TextColumn(f"evaluate {task}"),
        BarColumn(),
        MofNCompleteColumn(),
        TimeElapsedColumn(),
        console=Console(stderr=True),
        disable=not progress,
    )
    with bar:
        tid = bar.add_task("trials", total=trials)
        # videos need MUJOCO_GL=egl before mujoco is imported: render in fresh processes
        if n_workers == 1 and not videos:
            _worker_init()
            import torch

            from csdw_core.policy.trainer import TORCH_LOCK

            with TORCH_LOCK:  # exclusive use of torch's process-wide thread setting
                threads = torch.get_num_threads()
                try:
                    for job in jobs:
                        recs = _trial_worker(job)
                        records.extend(recs)
                        bar.advance(tid, len(recs))
                finally:
                    torch.set_num_threads(threads)
        else:
            ctx = mp.get_context("spawn")
            with ctx.Pool(n_workers, initializer=_pool_worker_init) as pool:
                for recs in pool.imap_unordered(_trial_worker, jobs):
                    records.extend(recs)
                    bar.advance(tid, len(recs))
    elapsed = time.perf_counter() - t0
    frame = pd.DataFrame(records).sort_values("trial").reset_index(drop=True)
    frame.insert(0, "task", task)
    frame.insert(1, "setting", setting)
    cols = ["task", "setting", "trial", "seed", "steps", "duration_s", "success"]
    stage_names = TASK_STAGES[task]
    cols += list(stage_names) + [f"time_to_{s}_s" for s in stage_names]
    cols += ["stages_reached", "replans"]
    # wall-clock time goes to eval.json: trials.parquet holds outcomes only (byte-identical reruns)
    # (and so do video paths, which name the output directory, and rendering errors)
    trial_wall_s = [round(float(w), 3) for w in frame.pop("wall_s")]
    videos_done = [Path(v) for v in frame.pop("video").dropna()] if "video" in frame else []
    video_error = None
    if "video_error" in frame:
        errs = frame.pop("video_error").dropna()
        video_error = str(errs.iloc[0]) if len(errs) else None
    frame = frame[cols + [c for c in frame.columns if c not in cols]]
    stages = summarise(frame, task)
    out.mkdir(parents=True, exist_ok=True)
    with atomic_path(trials_path, overwrite=overwrite) as tmp:
        frame.to_parquet(tmp, index=False)
    write_text_atomic(summary_path, json.dumps(stages, indent=2), overwrite=overwrite)
    summary = EvalSummary(
        task=task,
        setting=setting,
        trials=trials,
        seed=seed,
        stages=stages,
        out_dir=out,
        trials_path=trials_path,
        summary_path=summary_path,
        videos=videos_done,
        trials_per_min=60.0 * trials / elapsed if elapsed > 0 else float("nan"),
        workers=n_workers,
        video_error=video_error,
    )
    info = {
        "task": task,
        "setting": setting,
        "policy_dir": str(policy_dir),
        "trials": trials,
        "seeds": [seed, seed + trials - 1],
        "workers": n_workers,
        "trials_per_min": summary.trials_per_min,
        "trial_wall_s": trial_wall_s,
        "max_steps": max_steps,
        "temporal_ensemble": temporal_ensemble,
        "sim_config": sim_config,
        "videos": [str(v) for v in videos_done],
        "video_error": video_error,
    }
    write_text_atomic(out / "eval.json", json.dumps(info, indent=2), overwrite=True)
    return summary


def summarise(trials: pd.DataFrame, task: str, z: float = 1.96) -> dict[str, dict[str, float]]:
    """stage -> {rate, ci_low, ci_high, successes, trials} from per-trial records."""
    out = {}
    for stage in TASK_STAGES[task]:
        reached = trials[stage].astype("boolean").fillna(False).astype(bool)  # NaN: not reached
        k, n = int(reached.sum()), len(reached)
        lo, hi = wilson_interval(k, n, z)
        out[stage] = {
            "rate": k / n if n else float("nan"),
            "ci_low": lo,
            "ci_high": hi,
            "successes": k,
            "trials": n,
        }
    return out
