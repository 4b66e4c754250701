"""Builders for the LeRobot-policy tests: a small rendered sim dataset, its labels and weights.

``make_rendered_dataset`` steps the real benchmark env with ``obs_type="pixels_agent_pos"``
(MuJoCo offscreen rendering, ``MUJOCO_GL=egl``) around its home pose and writes what it saw
as a LeRobot v3.0 dataset through lerobot's own writer, camera ``observation.images.top``
stored as PNG images or as an MP4 video. It returns the rendered frames too, so a test can
compare what the policy's data loader reads with what the renderer produced.
"""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np
import pandas as pd

from csdw_core.constants import (
    ACTION,
    ACTION_COMMAND,
    ACTION_HYBRID,
    ACTION_STATE,
    EPISODE_INDEX,
    FRAME_INDEX,
    HYBRID_MASK,
    INDEX,
    OBS_ENV_STATE,
    OBS_STATE,
)

CAMERA = "observation.images.top"
TASK = "cable_insertion"


def make_rendered_dataset(
    root: Path,
    *,
    episodes: int = 2,
    steps: int = 16,
    size: tuple[int, int] = (48, 64),
    use_videos: bool = False,
    seed: int = 0,
) -> tuple[Path, pd.DataFrame, pd.DataFrame, list[np.ndarray]]:
    """``(dataset root, labels, weights, [(T, h, w, 3) uint8 frames per episode])``.

    Actions are the home pose plus a slow per-joint sinusoid (so commands and states
    differ); labels: command = action, state = next measured state, hybrid = command
    where the (random) score >= 0.6; weights ``1 + score``.
    """
    import csdw_core.sim as sim

    logging.getLogger("lerobot.utils.import_utils").setLevel(logging.ERROR)
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    env = sim.make_env(TASK, obs_type="pixels_agent_pos", image_size=size)
    obs, _ = env.reset(seed=seed)
    d_s, d_e = len(obs["agent_pos"]), len(obs["environment_state"])
    features = {
        OBS_STATE: {"dtype": "float32", "shape": (d_s,), "names": [f"j{i}" for i in range(d_s)]},
        OBS_ENV_STATE: {"dtype": "float32", "shape": (d_e,), "names": None},
        ACTION: {"dtype": "float32", "shape": (d_s,), "names": [f"j{i}" for i in range(d_s)]},
        CAMERA: {
            "dtype": "video" if use_videos else "image",
            "shape": (size[0], size[1], 3),
            "names": ["height", "width", "channels"],
        },
    }
    ds = LeRobotDataset.create(
        repo_id=f"test/{root.name}", fps=30, features=features, root=root, use_videos=use_videos
    )
    rng = np.random.default_rng(seed)
    lab_rows, w_rows, all_frames = [], [], []
    index = 0
    try:
        for ep in range(episodes):
            obs, _ = env.reset(seed=seed + ep)
            home = np.asarray(obs["agent_pos"], dtype=np.float32)
            phase = rng.uniform(0, 2 * np.pi, size=d_s)
            states, actions, frames = [], [], []
            for t in range(steps):
                action = (home + 0.05 * np.sin(0.3 * t + phase)).astype(np.float32)
                frame = np.asarray(obs["pixels"]["top"])
                ds.add_frame(
                    {
                        OBS_STATE: np.asarray(obs["agent_pos"], dtype=np.float32),
                        OBS_ENV_STATE: np.asarray(obs["environment_state"], dtype=np.float32),
                        ACTION: action,
                        CAMERA: frame,
                        "task": "insert the cable",
                    }
                )
                states.append(np.asarray(obs["agent_pos"], dtype=np.float32))
                actions.append(action)
                frames.append(frame.copy())
                obs, *_ = env.step(action)
            ds.save_episode()
            states = np.stack(states)
            state_target = np.vstack([states[1:], states[-1:]])
            score = rng.uniform(0, 1, size=steps)
            for f in range(steps):
                mask = bool(score[f] >= 0.6)
                lab_rows.append(
                    {
                        INDEX: index,
                        EPISODE_INDEX: ep,
                        FRAME_INDEX: f,
                        ACTION_COMMAND: actions[f].tolist(),
                        ACTION_STATE: state_target[f].tolist(),
                        ACTION_HYBRID: (actions[f] if mask else state_target[f]).tolist(),
                        HYBRID_MASK: mask,
                    }
                )
                w_rows.append(
                    {
                        INDEX: index,
                        EPISODE_INDEX: ep,
                        FRAME_INDEX: f,
                        "score": score[f],
                        "weight": 1.0 + score[f],
                    }
                )
                index += 1
            all_frames.append(np.stack(frames))
    finally:
        env.close()
    ds.finalize()
    return root, pd.DataFrame(lab_rows), pd.DataFrame(w_rows), all_frames
