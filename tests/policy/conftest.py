"""Tiny synthetic episodes, labels and weights for the policy tests (built here, no files needed)."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from csdw_core.constants import (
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


def synth_episodes(lengths=(23, 17, 30), d_s=4, d_e=3, seed=0):
    """Per-episode observations (what lerobot_io.iter_episode_frames yields) + labels + weights.

    Commands lead the state (a lagged, attenuated copy), so command and state targets differ.
    """
    rng = np.random.default_rng(seed)
    obs, lab_rows, w_rows = [], [], []
    start = 0
    for ep, t in enumerate(lengths):
        u = np.cumsum(rng.normal(0, 0.05, size=(t, d_s)), axis=0).astype(np.float32)
        s = np.vstack([u[:1], u[:-1]]) * 0.9
        env = rng.normal(0, 1, size=(t, d_e)).astype(np.float32)
        idx = np.arange(start, start + t)
        obs.append(
            (
                ep,
                {
                    OBS_STATE: s.astype(np.float32),
                    OBS_ENV_STATE: env,
                    INDEX: idx,
                    FRAME_INDEX: np.arange(t),
                },
            )
        )
        state_target = np.vstack([s[1:], s[-1:]])
        score = rng.uniform(0, 1, size=t)
        mask = score >= 0.6
        hybrid = np.where(mask[:, None], u, state_target)
        for f in range(t):
            lab_rows.append(
                {
                    INDEX: int(idx[f]),
                    EPISODE_INDEX: ep,
                    FRAME_INDEX: f,
                    ACTION_COMMAND: u[f].tolist(),
                    ACTION_STATE: state_target[f].tolist(),
                    ACTION_HYBRID: hybrid[f].tolist(),
                    HYBRID_MASK: bool(mask[f]),
                }
            )
            w_rows.append(
                {
                    INDEX: int(idx[f]),
                    EPISODE_INDEX: ep,
                    FRAME_INDEX: f,
                    "score": score[f],
                    "weight": 1 + score[f],
                }
            )
        start += t
    return obs, pd.DataFrame(lab_rows), pd.DataFrame(w_rows)


@pytest.fixture
def synth():
    return synth_episodes()
