"""A fifth supervision setting through the registry alone (csdw_core.settings)."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest
from conftest import synth_episodes

from csdw_core.constants import ACTION_STATE, SETTINGS
from csdw_core.errors import ConfigError
from csdw_core.policy.configuration import PolicyConfig, TrainConfig
from csdw_core.policy.data import build_training_set
from csdw_core.policy.trainer import fit
from csdw_core.settings import (
    Setting,
    get_setting,
    register_setting,
    setting_names,
    unregister_setting,
)

H = 5


@pytest.fixture
def toy():
    """State targets, loss weighted by w_t: a setting the paper does not have."""
    spec = register_setting(Setting("toy", ACTION_STATE, weighted=True, title="Weighted State"))
    yield spec
    unregister_setting("toy")


def test_the_paper_settings_are_registered_in_table_order():
    assert setting_names()[:4] == SETTINGS
    assert [get_setting(s).weighted for s in SETTINGS] == [False, False, False, True]
    with pytest.raises(ConfigError, match="unknown setting 'telepathy'"):
        get_setting("telepathy")
    with pytest.raises(ValueError, match="target"):
        Setting("bad", "action.nowhere", weighted=False, title="Bad")


def test_a_fifth_setting_trains_with_its_targets_and_weights(toy, tmp_path):
    obs, labels, weights = synth_episodes()
    toy_set = build_training_set(obs, labels, weights, "toy", H)
    state_set = build_training_set(obs, labels, weights, "state", H)
    # the toy setting serves the State targets ...
    np.testing.assert_array_equal(toy_set.targets, state_set.targets)
    # ... weighted by w_t (State is not)
    np.testing.assert_allclose(toy_set.weight, weights["weight"].to_numpy(), rtol=1e-6)
    assert np.all(state_set.weight == 1.0)
    with pytest.raises(ConfigError, match="needs the weights"):
        build_training_set(obs, labels, None, "toy", H)

    cfg = TrainConfig(
        steps=4,
        batch_size=8,
        warmup_steps=1,
        checkpoint_every=4,
        log_every=1,
        policy=PolicyConfig(chunk_size=H, n_action_steps=2, hidden_dim=32, num_layers=2),
    )
    toy_run = fit(toy_set, tmp_path / "toy", cfg, progress=False)
    state_run = fit(state_set, tmp_path / "state", cfg, progress=False)
    assert toy_run.setting == "toy" and toy_run.steps == 4
    toy_loss = pd.read_csv(toy_run.losses_csv)["loss"].to_numpy()
    state_loss = pd.read_csv(state_run.losses_csv)["loss"].to_numpy()
    # same seed, same targets, same first batch: weights >= 1 (> 1 on most frames) make the
    # first eq. 7 loss larger than the unweighted one
    assert toy_loss[0] > state_loss[0]


def test_pipeline_config_and_report_accept_a_registered_setting(toy):
    from csdw_core.pipeline.config import PipelineConfig

    cfg = PipelineConfig(profile="tiny", train={"settings": ["state", "toy"]})
    assert cfg.train.settings == ("state", "toy")
    with pytest.raises(ValueError, match="unknown setting"):
        PipelineConfig(profile="tiny", train={"settings": ["state", "toy2"]})
