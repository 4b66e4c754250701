"""Camera inputs: a small rendered sim dataset (PNG images and MP4 video) read into the training
set for all four settings, a policy trained on it, and a rollout that feeds it rendered pixels."""

from __future__ import annotations

import numpy as np
import pytest
from policy_fixtures import CAMERA, TASK, make_rendered_dataset

from csdw_core.constants import OBS_STATE
from csdw_core.errors import DatasetError
from csdw_core.policy.configuration import PolicyConfig, TrainConfig
from csdw_core.policy.data import load_training_set
from csdw_core.policy.images import resize_frames

PAPER_SETTINGS = ("state", "command", "hybrid", "csdw")

pytest.importorskip("mujoco")
S = 24
H = 4


def test_resize_frames_rule():
    rng = np.random.default_rng(0)
    hwc = rng.integers(0, 256, size=(3, 48, 64, 3), dtype=np.uint8)
    out = resize_frames(hwc, S)
    assert out.shape == (3, 3, S, S) and out.dtype == np.uint8
    np.testing.assert_array_equal(resize_frames(hwc.transpose(0, 3, 1, 2), S), out)
    flat = np.full((1, 48, 64, 3), 200, dtype=np.uint8)
    assert (resize_frames(flat, S) == 200).all()  # a constant image stays constant
    same = rng.integers(0, 256, size=(2, S, S, 3), dtype=np.uint8)
    np.testing.assert_array_equal(resize_frames(same, S), same.transpose(0, 3, 1, 2))
    with pytest.raises(ValueError, match="colour channels"):
        resize_frames(np.zeros((1, 8, 8, 4), np.uint8), S)


@pytest.fixture(scope="module")
def rendered(tmp_path_factory):
    root = tmp_path_factory.mktemp("pixels") / "ds"
    return make_rendered_dataset(root, episodes=2, steps=12, size=(48, 64))


@pytest.mark.slow
@pytest.mark.parametrize("setting", PAPER_SETTINGS)
def test_camera_frames_reach_the_training_set(rendered, setting):
    root, labels, weights, frames = rendered
    ts = load_training_set(root, labels, weights, setting, H, image_keys=(CAMERA,), image_size=S)
    images = ts.observations[CAMERA]
    assert images.shape == (24, 3, S, S) and images.dtype == np.uint8
    # PNG is lossless: exactly the rendered frames under the one resize rule
    np.testing.assert_array_equal(images, np.concatenate([resize_frames(f, S) for f in frames]))
    batch = ts.get_batch([0, 13])
    assert batch[CAMERA].shape == (2, 3, S, S)
    assert float(batch[CAMERA].max()) <= 1.0 and batch[CAMERA].dtype.is_floating_point
    assert CAMERA not in ts.norm_stats().features  # images are not mean/std normalised
    assert OBS_STATE in ts.norm_stats().features


@pytest.mark.slow
def test_video_camera_frames_decode_close_to_the_render(tmp_path):
    root, labels, weights, frames = make_rendered_dataset(
        tmp_path / "ds", episodes=1, steps=10, size=(48, 64), use_videos=True
    )
    ts = load_training_set(root, labels, weights, "command", H, image_keys=(CAMERA,), image_size=S)
    want = np.concatenate([resize_frames(f, S) for f in frames]).astype(np.int16)
    err = np.abs(ts.observations[CAMERA].astype(np.int16) - want)
    assert err.mean() < 6.0  # lossy codec, but the same frames in the same order
    shuffled = np.abs(ts.observations[CAMERA][::-1].astype(np.int16) - want).mean()
    assert err.mean() < shuffled


@pytest.mark.slow
def test_policy_with_camera_trains_and_rolls_out(rendered, tmp_path):
    from csdw_core.evaluate import rollout
    from csdw_core.policy.checkpoint import load_policy
    from csdw_core.policy.trainer import train

    root, labels, weights, _ = rendered
    lab_path = tmp_path / "labels.parquet"
    labels.to_parquet(lab_path)
    cfg = TrainConfig(
        policy=PolicyConfig(
            chunk_size=H,
            n_action_steps=2,
            hidden_dim=16,
            num_layers=1,
            image_keys=(CAMERA,),
            image_size=S,
            image_feature_dim=8,
        ),
        steps=3,
        batch_size=4,
        warmup_steps=0,
        device="cpu",
    )
    result = train(root, labels, weights, "csdw", tmp_path / "run", cfg, progress=False)
    policy = load_policy(result.policy_dir)
    assert list(policy.image_encoders) == [CAMERA.replace(".", "_")]
    rec = rollout(policy, TASK, seed=0, max_steps=3)
    assert rec["steps"] == 3 and rec["replans"] == 2


@pytest.mark.slow
def test_unknown_camera_is_refused(rendered):
    root, labels, weights, _ = rendered
    with pytest.raises(DatasetError, match=r"observation\.images\.side"):
        load_training_set(
            root, labels, weights, "command", H, image_keys=("observation.images.side",)
        )
