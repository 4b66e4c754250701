"""Stage bodies of the pipeline: paths and configs in, a JSON-able result out.

Each function here is what one Prefect task runs (``flows/pipeline.py``) and what
:func:`run_direct` calls in one process. A result is a dict of output paths
(absolute) and scalar metrics; every stage writes into the directory it is given
(see :func:`csdw_core.pipeline.run_stage`), never elsewhere.
"""

from __future__ import annotations

import json
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from csdw_core.constants import PHASE_CONSTRAINED

# ------------------------------------------------------------------ simulate


def simulate_chunk(task: str, seeds: Sequence[int], controller: dict[str, Any], out: Path) -> dict:
    """Record one MCAP per seed with the scripted teleoperator (plus topics.yaml)."""
    from csdw_core.sim import recorder
    from csdw_core.sim.config import SimConfig

    config = SimConfig(**controller)
    files = recorder.record_episodes(task, list(seeds), out, config=config, progress=False)
    return {"files": [str(f) for f in files], "topic_map": out / "topics.yaml"}


# -------------------------------------------------------------------- ingest


def ingest_mcap(
    files: Sequence[str],
    topic_map: str,
    fps: int,
    task_text: str | None,
    out: Path,
    *,
    skip_bad: bool = False,
) -> dict:
    """MCAP logs -> a LeRobot v3 dataset under ``out/dataset`` and an ingest report."""
    from csdw_core.ingest import ingest_mcap as _ingest

    report = _ingest(
        list(files),
        topic_map,
        out / "dataset",
        fps=int(fps),
        task=task_text,
        skip_bad=skip_bad,
        progress=False,
    )
    return _ingested(report, out)


def ingest_lerobot(
    root: str, command_key: str, state_key: str, channel_map: str | None, out: Path
) -> dict:
    """An existing LeRobot dataset (v2.1/v3.0) -> a LeRobot v3 dataset with both streams."""
    from csdw_core.ingest import ingest_lerobot as _ingest

    report = _ingest(
        root,
        out / "dataset",
        command_key=command_key,
        state_key=state_key,
        channel_map=channel_map,
        progress=False,
    )
    return _ingested(report, out)


def _ingested(report, out: Path) -> dict:
    report_path = out / "ingest_report.json"
    report_path.write_text(report.model_dump_json(indent=2))
    return {
        "dataset": out / "dataset",
        "report": report_path,
        "episodes_kept": len(report.kept),
        "episodes_rejected": len(report.rejected),
        "messages": report.num_messages,
    }


# ----------------------------------------------------------------- calibrate


def calibrate(dataset: str, scoring: dict[str, Any], channel_map: str | None, out: Path) -> dict:
    """calibration.json from the training episodes (all episodes of the dataset)."""
    from csdw_core.config import CsdwConfig
    from csdw_core.io.calibration_io import save_calibration
    from csdw_core.pipeline_core import calibrate_dataset

    calib, _ = calibrate_dataset(dataset, CsdwConfig(**scoring), channel_map, progress=False)
    path = out / "calibration.json"
    save_calibration(calib, path)
    return {
        "calibration": path,
        "k_bar": float(calib.k_bar),
        "inactive_channels": len(calib.inactive),
        "channels": len(calib.channels),
    }


# --------------------------------------------------------------------- score


def score_chunk(
    dataset: str,
    calibration: str,
    scoring: dict[str, Any],
    channel_map: str | None,
    episodes: Sequence[int],
    out: Path,
) -> dict:
    """Frame scores of some episodes -> ``out/scores.parquet`` (the threshold comes later)."""
    from csdw_core.config import CsdwConfig
    from csdw_core.io.calibration_io import load_calibration
    from csdw_core.pipeline_core import score_dataset

    frame = score_dataset(
        dataset,
        load_calibration(calibration),
        CsdwConfig(**scoring),
        channel_map=channel_map,
        episodes=list(episodes),
        progress=False,
    )
    path = out / "scores.parquet"
    frame.drop(columns=["hybrid"]).to_parquet(path, index=False)
    return {"scores": path, "frames": len(frame)}


def merge_scores(
    chunks: Sequence[str], calibration: str, scoring: dict[str, Any], out: Path
) -> dict:
    """weights.parquet: all frames, Hybrid at the score percentile of the training episodes."""
    from csdw_core.config import CsdwConfig
    from csdw_core.io.calibration_io import load_calibration
    from csdw_core.io.weights_io import write_weights
    from csdw_core.pipeline_core import mark_hybrid

    cfg = CsdwConfig(**scoring)
    frame = pd.concat([pd.read_parquet(p) for p in chunks], ignore_index=True)
    frame = frame.sort_values("index", kind="stable").reset_index(drop=True)
    threshold = mark_hybrid(frame, load_calibration(calibration), cfg)
    path = out / "weights.parquet"
    write_weights(
        path,
        frame,
        threshold=threshold,
        gamma=cfg.gamma,
        percentile=cfg.hybrid_percentile,
        config_hash=cfg.config_hash(),
    )
    w = frame["weight"].to_numpy()
    return {
        "weights": path,
        "threshold": float(threshold),
        "weight_mean": float(w.mean()),
        "weight_max": float(w.max()),
        "weight_p90": float(np.percentile(w, 90)),
        "frac_weight_gt_1_2": float((w > 1.2).mean()),
        "hybrid_fraction": float(frame["hybrid"].mean()),
    }


# -------------------------------------------------------------------- labels


def labels(
    dataset: str,
    calibration: str,
    weights: str,
    scoring: dict[str, Any],
    channel_map: str | None,
    out: Path,
) -> dict:
    """labels.parquet: the Command, State and Hybrid targets of every frame."""
    from csdw_core.config import CsdwConfig
    from csdw_core.io.calibration_io import load_calibration
    from csdw_core.io.weights_io import read_weights, write_label_table
    from csdw_core.pipeline_core import label_dataset

    frame, meta = read_weights(weights)
    table = label_dataset(
        dataset,
        load_calibration(calibration),
        CsdwConfig(**scoring),
        frame,
        float(meta["threshold"]),
        channel_map=channel_map,
        progress=False,
    )
    path = out / "labels.parquet"
    write_label_table(path, table)
    state, command = table.targets["action.state"], table.targets["action.command"]
    return {
        "labels": path,
        "frames": len(table.index),
        "hybrid_fraction": float(np.mean(table.hybrid_mask)),
        "state_command_rmse": float(np.sqrt(np.mean((state - command) ** 2))),
    }


# --------------------------------------------------------------------- train


def train(
    dataset: str,
    labels_path: str,
    weights: str,
    setting: str,
    seed: int,
    steps: int,
    overrides: dict[str, Any],
    out: Path,
    callback: Callable[[int, dict[str, float]], None] | None = None,
) -> dict:
    """One policy under one supervision setting; resumes from ``out``'s last checkpoint."""
    from csdw_core.policy.configuration import TrainConfig
    from csdw_core.policy.trainer import train as _train

    config = TrainConfig(**{**overrides, "steps": steps, "seed": seed})
    result = _train(
        dataset, labels_path, weights, setting, out, config, callback=callback, progress=False
    )
    return {
        "run_dir": out,
        "final_loss": float(result.final_loss),
        "samples_per_s": float(result.samples_per_s),
        "resumed_from": -1 if result.resumed_from is None else int(result.resumed_from),
        "config": config.model_dump(mode="json"),
    }


# ------------------------------------------------------------------ evaluate


def evaluate_chunk(run_dir: str, task: str, seeds: Sequence[int], videos: int, out: Path) -> dict:
    """Rollouts of one trained policy for consecutive trial seeds -> ``out/trials.parquet``."""
    from csdw_core.evaluate import evaluate

    seeds = [int(s) for s in seeds]
    if seeds != list(range(seeds[0], seeds[0] + len(seeds))):
        raise ValueError(f"trial seeds must be consecutive, got {seeds}")
    summary = evaluate(
        run_dir,
        task,
        trials=len(seeds),
        seed=seeds[0],
        workers=1,
        videos=videos,
        out_dir=out / "eval",
        progress=False,
    )
    return {
        "trials": summary.trials_path,
        "videos": [str(v) for v in summary.videos],
        "trials_per_min": float(summary.trials_per_min),
    }


def merge_evaluation(task: str, chunks: Sequence[str], out: Path) -> dict:
    """Pool a run's trial chunks: summary.json with rates and 95% Wilson intervals."""
    from csdw_core.evaluate import summarise

    trials = pd.concat([pd.read_parquet(p) for p in chunks], ignore_index=True)
    trials = trials.sort_values("seed").reset_index(drop=True)
    path = out / "trials.parquet"
    trials.to_parquet(path, index=False)
    summary = summarise(trials, task)
    (out / "summary.json").write_text(json.dumps(summary, indent=2))
    return {"trials": path, "summary": out / "summary.json", "stages": summary}


# ---------------------------------------------------------------- localise


def localisation(dataset: str, weights: str) -> dict[str, float]:
    """AUROC of w_t for the simulator's constrained-contact frames, and the extra-weight share."""
    from csdw_core.constants import GT_PHASE
    from csdw_core.io.lerobot_io import iter_episode_frames, read_info
    from csdw_core.io.weights_io import read_weights
    from csdw_core.report import weight_localisation

    if GT_PHASE not in read_info(dataset).features:
        return {}
    phase = np.concatenate(
        [
            np.stack([f[GT_PHASE].reshape(-1), f["index"].reshape(-1)], axis=1)
            for _, f in iter_episode_frames(dataset, [GT_PHASE])
        ]
    )
    frame, _ = read_weights(weights)
    by_index = pd.Series(phase[:, 0], index=phase[:, 1].astype(np.int64))
    contact = by_index.reindex(frame["index"].to_numpy()).to_numpy() == PHASE_CONSTRAINED
    return weight_localisation(frame["weight"].to_numpy(), contact)


# ------------------------------------------------------------------ figures


def episode_figures(
    dataset: str, weights: str, channel_map: str | None, out: Path, episode: int | None = None
) -> list[Path]:
    """Weight timeline (paper Fig. 3/4) and Hybrid label timeline (Fig. 7) of one episode."""
    from csdw_core.io.lerobot_io import paired_episodes
    from csdw_core.io.weights_io import read_weights
    from csdw_core.plots import plot_episode, plot_hybrid_timeline

    frame, meta = read_weights(weights)
    episode = int(frame["episode_index"].iloc[0]) if episode is None else episode
    channels, source = paired_episodes(dataset, channel_map, [episode])
    ep = next(iter(source()))
    rows = frame[frame["episode_index"] == episode].sort_values("frame_index")
    timeline = out / f"weights_episode_{episode}.png"
    plot_episode(
        ep.command, ep.state, channels.names, rows, timeline, gamma=float(meta.get("gamma", 1.0))
    )
    hybrid = out / "hybrid_timeline.png"
    first = sorted(int(e) for e in frame["episode_index"].unique())[:8]
    plot_hybrid_timeline(frame, hybrid, episodes=first)
    return [timeline, hybrid]
