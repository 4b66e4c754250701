"""The state-delta observation: built per episode for training, from the previous step at inference."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from csdw_core.constants import OBS_STATE
from csdw_core.policy.checkpoint import load_policy
from csdw_core.policy.configuration import PolicyConfig, TrainConfig
from csdw_core.policy.data import build_training_set, state_deltas
from csdw_core.policy.modeling import (
    OBS_STATE_DELTA,
    FlowMatchingPolicy,
    NormStats,
    RecedingHorizonController,
)
from csdw_core.policy.trainer import fit

H = 6


def test_state_deltas_restart_at_every_episode():
    state = np.array([[0.0, 1.0], [0.5, 1.0], [1.5, 0.0], [9.0, 9.0], [8.0, 9.5]], np.float32)
    delta = state_deltas(state, np.array([0, 3]))
    expected = [[0, 0], [0.5, 0], [1.0, -1.0], [0, 0], [-1.0, 0.5]]
    np.testing.assert_array_equal(delta, np.array(expected, np.float32))


def test_training_set_carries_the_delta_of_its_own_episodes(synth):
    obs, lab, w = synth
    ts = build_training_set(obs, lab, w, "command", H)
    delta = ts.observations[OBS_STATE_DELTA]
    state = ts.observations[OBS_STATE]
    first = np.r_[True, ts.episode_index[1:] != ts.episode_index[:-1]]
    assert (delta[first] == 0).all() and first.sum() == 3
    np.testing.assert_allclose(delta[~first], (state[1:] - state[:-1])[~first[1:]])
    assert OBS_STATE_DELTA in ts.norm_stats().features
    assert OBS_STATE_DELTA in ts.get_batch([0, 5])


def test_a_state_delta_policy_trains_saves_and_conditions_on_the_delta(synth, tmp_path):
    obs, lab, w = synth
    ts = build_training_set(obs, lab, w, "command", H)
    policy_cfg = PolicyConfig(chunk_size=H, n_action_steps=2, hidden_dim=16, state_delta=True)
    cfg = TrainConfig(steps=3, batch_size=4, warmup_steps=0, policy=policy_cfg)
    result = fit(ts, tmp_path / "run", cfg, progress=False)
    policy = load_policy(result.policy_dir)
    assert policy.config.state_delta and OBS_STATE_DELTA in policy.obs_keys
    # the delta is an input: changing it changes the chunk (same noise)
    batch = {k: v for k, v in ts.get_batch([7]).items() if k in policy.obs_keys}
    moved = {**batch, OBS_STATE_DELTA: batch[OBS_STATE_DELTA] + 1.0}
    a = policy.sample_actions(batch, generator=torch.Generator().manual_seed(0))
    b = policy.sample_actions(moved, generator=torch.Generator().manual_seed(0))
    assert not torch.equal(a, b)
    # a config that asks for the delta refuses statistics without it
    stats = NormStats({k: v for k, v in ts.norm_stats().features.items() if k != OBS_STATE_DELTA})
    with pytest.raises(ValueError, match="state_delta"):
        FlowMatchingPolicy(policy_cfg, stats)


def test_the_controller_feeds_the_change_since_the_previous_step(synth):
    obs, lab, w = synth
    ts = build_training_set(obs, lab, w, "command", H)
    cfg = PolicyConfig(chunk_size=H, n_action_steps=2, hidden_dim=16, state_delta=True)
    policy = FlowMatchingPolicy(cfg, ts.norm_stats())
    seen = []

    def spy(batch, generator=None, noise=None):
        seen.append(batch[OBS_STATE_DELTA][0].numpy().copy())
        return torch.zeros(1, H, ts.action_dim)

    policy.sample_actions = spy
    ctl = RecedingHorizonController(policy)
    d_s = ts.observations[OBS_STATE].shape[1]
    d_e = ts.observations["observation.environment_state"].shape[1]
    states = [np.full(d_s, v, np.float32) for v in (1.0, 1.5, 3.5, 4.0, 4.0)]
    for s in states:
        ctl.act({"agent_pos": s, "environment_state": np.zeros(d_e, np.float32)})
    # re-plans at steps 0, 2 and 4: zero on the first step, then the last step's change
    np.testing.assert_allclose(seen, [np.zeros(d_s), np.full(d_s, 2.0), np.zeros(d_s)])
    ctl.reset()
    ctl.act({"agent_pos": states[2], "environment_state": np.zeros(d_e, np.float32)})
    np.testing.assert_allclose(seen[-1], np.zeros(d_s))  # a reset forgets the previous step


def test_a_state_delta_policy_exports_to_lerobot_with_the_delta_as_an_input(synth, tmp_path):
    """The MLflow model of a pipeline run goes through this export: same chunks, delta included."""
    from csdw_core.policy.lerobot_policy.convert import export_lerobot_policy, load_lerobot_policy

    obs, lab, w = synth
    ts = build_training_set(obs, lab, w, "command", H)
    policy_cfg = PolicyConfig(chunk_size=H, n_action_steps=2, hidden_dim=16, state_delta=True)
    cfg = TrainConfig(steps=2, batch_size=4, warmup_steps=0, device="cpu", policy=policy_cfg)
    result = fit(ts, tmp_path / "run", cfg, progress=False)
    lerobot, pre, post = load_lerobot_policy(
        export_lerobot_policy(result.policy_dir, tmp_path / "lerobot")
    )
    assert lerobot.config.state_delta and OBS_STATE_DELTA in lerobot.config.input_features
    project = load_policy(result.policy_dir)
    batch = ts.get_batch([3, 11])
    inputs = {k: batch[k] for k in project.obs_keys}
    want = project.sample_actions(inputs, generator=torch.Generator().manual_seed(2))
    chunk = lerobot.predict_action_chunk(
        pre(dict(inputs)), generator=torch.Generator().manual_seed(2)
    )
    torch.testing.assert_close(post(chunk), want, rtol=1e-5, atol=1e-5)
