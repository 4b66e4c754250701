"""Eq. 7: per-target weights, padding, plain B*H mean, exact equivalences between settings."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from csdw_core.constants import INDEX
from csdw_core.errors import ConfigError, DatasetError
from csdw_core.policy.configuration import PolicyConfig
from csdw_core.policy.data import build_training_set
from csdw_core.policy.loss import weighted_flow_loss
from csdw_core.policy.modeling import ACTION_IS_PAD, ACTION_WEIGHT, FlowMatchingPolicy

H = 8


def _policy(ts, seed=0):
    torch.manual_seed(seed)
    return FlowMatchingPolicy(
        PolicyConfig(chunk_size=H, n_action_steps=4, hidden_dim=32), ts.norm_stats()
    )


def _grads(policy, loss):
    policy.zero_grad(set_to_none=True)
    loss.backward()
    return [p.grad.detach().clone() for p in policy.parameters()]


def _loss(policy, ts, rows, setting_weights=True, seed=0):
    batch = ts.get_batch(rows)
    g = torch.Generator().manual_seed(seed)
    per_target = policy.compute_loss(batch, generator=g)
    w = batch[ACTION_WEIGHT] if setting_weights else None
    return weighted_flow_loss(per_target, w, batch[ACTION_IS_PAD])


def test_csdw_with_unit_weights_equals_command_loss_exactly(synth):
    obs, lab, w = synth
    w = w.assign(weight=1.0)
    ts_csdw = build_training_set(obs, lab, w, "csdw", H)
    ts_cmd = build_training_set(obs, lab, None, "command", H)
    rows = np.arange(len(ts_cmd))  # every chunk, including the padded ones at episode ends
    policy = _policy(ts_cmd)
    l_csdw = _loss(policy, ts_csdw, rows, setting_weights=True)
    l_cmd = _loss(policy, ts_cmd, rows, setting_weights=False)
    assert torch.equal(l_csdw, l_cmd)
    assert torch.isfinite(l_cmd) and l_cmd > 0
    g_csdw = _grads(policy, _loss(policy, ts_csdw, rows, True))
    g_cmd = _grads(policy, _loss(policy, ts_cmd, rows, False))
    assert all(torch.equal(a, b) for a, b in zip(g_csdw, g_cmd, strict=True))


def test_doubling_one_frame_weight_doubles_exactly_its_targets_gradient(synth):
    obs, lab, w = synth
    ts = build_training_set(obs, lab, w, "csdw", H)
    rows = np.array([0, 1, 2, 3, 5, 30])  # frame 5 of episode 0: chunks 0, 1, 2, 3, 5 (n = 5..0)
    q = 5
    policy = _policy(ts)

    def grads_with(weight_vec, only_q=False):
        ts.weight = weight_vec
        batch = ts.get_batch(rows)
        wb = batch[ACTION_WEIGHT]
        if only_q:
            wb = torch.where(batch["target_index"] == ts.index[q], wb, torch.zeros_like(wb))
        per_target = policy.compute_loss(batch, generator=torch.Generator().manual_seed(1))
        return _grads(policy, weighted_flow_loss(per_target, wb, batch[ACTION_IS_PAD]))

    w0 = ts.weight.copy()
    w1 = w0.copy()
    w1[q] *= 2.0
    contrib_before = grads_with(w0, only_q=True)
    contrib_after = grads_with(w1, only_q=True)
    total_before = grads_with(w0)
    total_after = grads_with(w1)
    n_targets = int((ts.get_batch(rows)["target_index"] == ts.index[q]).sum())
    assert n_targets == 5
    for cb, ca, tb, ta in zip(
        contrib_before, contrib_after, total_before, total_after, strict=True
    ):
        assert torch.equal(ca, 2.0 * cb)  # that target's contribution doubles exactly
        # ... and nothing else changes: the total moves by exactly one more copy of it
        torch.testing.assert_close(ta - tb, cb, rtol=1e-4, atol=1e-7)
    assert any(float(c.abs().sum()) > 0 for c in contrib_before)


def test_target_weight_is_its_own_frame_weight_in_every_chunk(synth):
    obs, lab, w = synth
    ts = build_training_set(obs, lab, w, "csdw", H)
    batch = ts.get_batch(np.arange(len(ts)))
    by_index = w.set_index(INDEX)["weight"]
    tidx = batch["target_index"].numpy()
    pad = batch[ACTION_IS_PAD].numpy()
    expected = by_index.reindex(tidx.ravel()).to_numpy().reshape(tidx.shape)
    got = batch[ACTION_WEIGHT].numpy()
    np.testing.assert_allclose(got[~pad], expected[~pad], rtol=1e-6)
    assert (got[pad] == 0).all()
    # overlapping chunks: frame 10 of episode 0 appears in chunks 3..10, always with one weight
    hits = got[tidx == ts.index[10]]
    assert len(hits) == H and np.all(hits == hits[0])
    # padding exactly past each episode end (episodes of 23, 17, 30 frames)
    assert pad[22].tolist() == [False] + [True] * (H - 1)
    assert pad[22 - H + 1].tolist() == [False] * H


def test_padded_targets_contribute_nothing_and_mean_is_over_b_times_h():
    torch.manual_seed(0)
    per_target = torch.rand(4, 5, requires_grad=True)
    w = 1 + torch.rand(4, 5)
    is_pad = torch.zeros(4, 5, dtype=torch.bool)
    is_pad[1, 3:] = True
    is_pad[3, 1:] = True
    loss = weighted_flow_loss(per_target, w, is_pad)
    expected = (w * per_target * (~is_pad)).sum() / 20  # plain mean over B*H = 20
    torch.testing.assert_close(loss, expected)
    loss.backward()
    assert (per_target.grad[is_pad] == 0).all()
    assert (per_target.grad[~is_pad] > 0).all()
    # padded values never matter
    changed = per_target.detach().clone()
    changed[is_pad] = 1e6
    assert torch.equal(weighted_flow_loss(changed, w, is_pad), loss.detach())
    # no renormalisation by the weights: scaling every weight scales the loss
    torch.testing.assert_close(
        weighted_flow_loss(per_target.detach(), 3 * w, is_pad), 3 * loss.detach()
    )


def test_weights_receive_no_gradient():
    per_target = torch.rand(2, 3, requires_grad=True)
    w = torch.full((2, 3), 2.0, requires_grad=True)
    weighted_flow_loss(per_target, w).backward()
    assert w.grad is None


def test_settings_pick_their_targets(synth):
    obs, lab, _w = synth
    for setting, col in [
        ("state", "action.state"),
        ("command", "action.command"),
        ("hybrid", "action.hybrid"),
    ]:
        ts = build_training_set(obs, lab, None, setting, H)
        np.testing.assert_allclose(ts.targets, np.stack(lab[col].to_numpy()), rtol=0)
        assert (ts.weight == 1).all()
    assert not np.allclose(
        build_training_set(obs, lab, None, "state", H).targets,
        build_training_set(obs, lab, None, "command", H).targets,
    )


def test_training_split_only_and_stats_from_it(synth):
    obs, lab, w = synth
    ts = build_training_set(obs, lab, w, "csdw", H, episodes=[0, 2])
    assert ts.episodes == [0, 2] and len(ts) == 23 + 30
    stats = ts.norm_stats()
    mean = np.concatenate([obs[0][1]["observation.state"], obs[2][1]["observation.state"]]).mean(0)
    np.testing.assert_allclose(stats.features["observation.state"]["mean"], mean, rtol=1e-5)


def test_bad_inputs_raise_typed_errors(synth):
    obs, lab, w = synth
    with pytest.raises(ConfigError) as e:
        build_training_set(obs, lab, None, "csdw", H)
    assert e.value.field == "weights"
    with pytest.raises(ConfigError):
        build_training_set(obs, lab, w, "bogus", H)
    with pytest.raises(DatasetError) as e:
        build_training_set(obs, lab[lab.episode_index != 1], w, "command", H)
    assert e.value.episode == 1 and e.value.field == "action.command"
    bad_w = w.copy()
    bad_w.loc[bad_w.episode_index == 2, "weight"] = np.nan
    with pytest.raises(DatasetError) as e:
        build_training_set(obs, lab, bad_w, "csdw", H)
    assert e.value.episode == 2 and e.value.field == "weight"
    with pytest.raises(DatasetError) as e:
        build_training_set(obs, lab.drop(columns=["action.state"]), w, "state", H)
    assert e.value.field == "action.state"
