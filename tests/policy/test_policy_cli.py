"""`csdw train` / `csdw evaluate` on a tiny LeRobot dataset built by the test."""

from __future__ import annotations

import json

import numpy as np
import pandas as pd
import pytest

from csdw_core.cli import run_app
from csdw_core.io.weights_io import write_labels, write_weights

T = (40, 30)


@pytest.fixture
def dataset(tmp_path, lerobot_dataset):
    rng = np.random.default_rng(0)
    episodes = []
    for t in T:
        u = np.cumsum(rng.normal(0, 0.05, (t, 4)), axis=0).astype(np.float32)
        s = np.vstack([u[:3], u[:-3]]).astype(np.float32)  # state lags the command by 3 frames
        episodes.append(
            {
                "action": u,
                "observation.state": s,
                "observation.environment_state": rng.normal(0, 1, (t, 3)).astype(np.float32),
            }
        )
    root = lerobot_dataset(tmp_path / "ds", episodes, fps=30)
    return root, episodes


def _write_tables(tmp_path, episodes):
    keys, cmd, st, w = [], [], [], []
    start = 0
    for ep, e in enumerate(episodes):
        t = len(e["action"])
        keys.append(
            pd.DataFrame(
                {
                    "index": np.arange(start, start + t),
                    "episode_index": ep,
                    "frame_index": np.arange(t),
                }
            )
        )
        cmd.append(e["action"])
        st.append(
            np.vstack([e["observation.state"][3:], np.repeat(e["observation.state"][-1:], 3, 0)])
        )
        w.append(1 + np.linspace(0, 1, t))
        start += t
    keys = pd.concat(keys, ignore_index=True)
    cmd, st, w = np.concatenate(cmd), np.concatenate(st), np.concatenate(w)
    mask = w > 1.6
    hybrid = np.where(mask[:, None], cmd, st)
    labels = write_labels(
        tmp_path / "labels.parquet",
        keys,
        {"action.command": cmd, "action.state": st, "action.hybrid": hybrid},
        mask,
        threshold=0.6,
    )
    frame = keys.assign(
        X=0.0, E=0.0, r=0.0, C_r=0.0, C_l=0.0, C_e=0.0, score=w - 1, weight=w, hybrid=mask
    )
    weights = write_weights(
        tmp_path / "weights.parquet",
        frame,
        threshold=0.6,
        gamma=1.0,
        percentile=60.0,
        config_hash="test",
    )
    return labels, weights


@pytest.mark.slow
def test_csdw_train_cli_trains_resumes_and_refuses_bad_input(tmp_path, dataset):
    root, episodes = dataset
    labels, weights = _write_tables(tmp_path, episodes)
    cfg = tmp_path / "train.yaml"
    cfg.write_text(
        "batch_size: 8\ncheckpoint_every: 2\nlog_every: 1\nwarmup_steps: 1\npolicy:\n  chunk_size: 6\n  n_action_steps: 3\n  hidden_dim: 32\n"
    )
    run = tmp_path / "run"
    args = [
        "train",
        str(root),
        "--weights",
        str(weights),
        "--labels",
        str(labels),
        "--out",
        str(run),
        "--config",
        str(cfg),
    ]
    assert run_app([*args, "--setting", "csdw", "--steps", "4"]) == 0
    meta = json.loads((run / "train_config.json").read_text())
    assert (
        meta["setting"] == "csdw"
        and meta["frames"] == sum(T)
        and meta["train_config"]["steps"] == 4
    )
    assert (run / "policy" / "model.safetensors").is_file() and (run / "loss.png").is_file()
    curve = pd.read_csv(run / "losses.csv")
    assert len(curve) == 4 and (curve["weight_mean"] > 1).all()
    # rerunning the finished run is a no-op; a different setting into the same dir is refused
    assert run_app([*args, "--setting", "csdw", "--steps", "4"]) == 0
    assert run_app([*args, "--setting", "state", "--steps", "4"]) == 2
    assert run_app([*args, "--setting", "bogus"]) == 2
    # the training split: episode 1 only
    r2 = tmp_path / "r2"
    argv = [
        "train",
        str(root),
        "--weights",
        str(weights),
        "--labels",
        str(labels),
        "--out",
        str(r2),
    ]
    assert (
        run_app(
            [*argv, "--config", str(cfg), "--setting", "state", "--steps", "2", "--episodes", "1"]
        )
        == 0
    )
    assert json.loads((r2 / "train_config.json").read_text())["frames"] == T[1]
    # labels neither given nor buildable
    assert (
        run_app(
            [
                "train",
                str(root),
                "--weights",
                str(weights),
                "--setting",
                "command",
                "--out",
                str(tmp_path / "r3"),
            ]
        )
        == 2
    )
    bad = tmp_path / "bad.yaml"
    bad.write_text("lr: -1\n")
    assert run_app([*args, "--setting", "command", "--config", str(bad)]) == 2


def test_csdw_evaluate_cli_refuses_a_run_without_policy(tmp_path):
    assert run_app(["evaluate", str(tmp_path), "--task", "cable_insertion", "--trials", "1"]) == 2
