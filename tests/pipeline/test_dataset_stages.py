"""Dataset-level helpers: calibrate/score/label a LeRobot dataset, and the plots."""

from __future__ import annotations

import imageio.v3 as iio
import numpy as np
import pytest
from lerobot_builders import make_lerobot_dataset, tracking_episode

from csdw_core.config import CsdwConfig
from csdw_core.errors import ChannelMapError, DatasetError, OutputExistsError
from csdw_core.io.calibration_io import load_calibration
from csdw_core.io.lerobot_io import paired_episodes
from csdw_core.io.weights_io import read_labels, read_weights, write_label_table, write_weights
from csdw_core.pipeline.stages import calibrate, score, weights
from csdw_core.pipeline.stages import labels as labels_stage
from csdw_core.plots import plot_episode, plot_hybrid_timeline
from csdw_core.scoring import score_episode

NAMES = ["left_shoulder", "left_elbow", "left_gripper"]


@pytest.fixture(scope="module")
def scored(tmp_path_factory):
    eps = [tracking_episode(60, 3, seed=i) for i in range(4)]
    eps[2]["observation.state"][20:45, 1] = eps[2]["observation.state"][20, 1]
    eps[2]["action"][20:45, 1] = eps[2]["observation.state"][20, 1] + 0.3
    root = make_lerobot_dataset(
        tmp_path_factory.mktemp("pc") / "ds",
        eps,
        names={"action": NAMES, "observation.state": NAMES},
    )
    cfg = CsdwConfig()
    work = tmp_path_factory.mktemp("stages")
    for name in ("cal", "sc", "w"):
        (work / name).mkdir()
    cal = calibrate.run(
        calibrate.Params(dataset=root, scoring=cfg, episodes=(0, 1, 2)), work / "cal"
    )
    channels, _ = paired_episodes(root)
    sc = score.run(
        score.Params(dataset=root, calibration=cal.calibration, scoring=cfg), work / "sc"
    )
    w = weights.run(
        weights.Params(parts=(sc.scores,), calibration=cal.calibration, scoring=cfg), work / "w"
    )
    table, meta = read_weights(w.weights)
    table.attrs.update(meta)
    calib = load_calibration(cal.calibration)
    return root, cfg, calib, channels, table, eps, cal.calibration, w.weights


@pytest.mark.slow  # the module fixture builds, calibrates and scores a dataset
def test_score_dataset_matches_score_episode(scored):
    root, cfg, calib, _, table, *_ = scored
    _, source = paired_episodes(root)
    for ep in source():
        fs = score_episode(ep, calib, cfg)
        rows = table[table["episode_index"] == ep.episode_index]
        np.testing.assert_array_equal(rows["index"], ep.index)
        for col in ("X", "E", "r", "C_r", "C_l", "C_e", "score", "weight"):
            np.testing.assert_array_equal(rows[col].to_numpy(), getattr(fs, col))


def test_threshold_uses_training_episodes_only(scored):
    _, cfg, calib, _, table, *_ = scored
    train = table[table["episode_index"].isin(calib.episodes)]["score"]
    assert table.attrs["threshold"] == pytest.approx(np.percentile(train, cfg.hybrid_percentile))
    assert table.attrs["config_hash"] == cfg.config_hash()
    assert table.attrs["gamma"] == cfg.gamma


def test_score_refuses_a_calibration_of_other_channels(scored, tmp_path):
    _, cfg, _, _, _, eps, calibration, _ = scored
    other = make_lerobot_dataset(tmp_path / "other", eps)  # default names joint_0..2
    with pytest.raises(ChannelMapError, match="channel map used to calibrate"):
        score.run(score.Params(dataset=other, calibration=calibration, scoring=cfg), tmp_path)


def test_label_dataset_builds_all_frames(scored, tmp_path):
    root, cfg, _, _, table, eps, calibration, wpath = scored
    (tmp_path / "lab").mkdir()
    params = labels_stage.Params(dataset=root, calibration=calibration, weights=wpath, scoring=cfg)
    labels = read_labels(labels_stage.run(params, tmp_path / "lab").labels)
    n = sum(len(e["action"]) for e in eps)
    assert labels.targets["action.command"].shape == (n, 3)
    np.testing.assert_allclose(
        labels.targets["action.command"],
        np.concatenate([e["action"] for e in eps]).astype(np.float32),
    )
    np.testing.assert_array_equal(labels.hybrid_mask, table.sort_values("index")["hybrid"])
    grip = NAMES.index("left_gripper")
    np.testing.assert_array_equal(
        labels.targets["action.state"][:, grip], labels.targets["action.command"][:, grip]
    )
    path = write_label_table(tmp_path / "labels.parquet", labels)
    back = read_labels(path)
    np.testing.assert_array_equal(back.index, labels.index)
    assert back.metadata["threshold"] == table.attrs["threshold"]
    partial = tmp_path / "partial.parquet"
    write_weights(partial, table[table["episode_index"] != 1], **table.attrs)
    (tmp_path / "lab2").mkdir()
    with pytest.raises(DatasetError) as err:
        labels_stage.run(
            params.model_copy(update={"weights": partial, "episodes": (0, 1)}), tmp_path / "lab2"
        )
    assert err.value.episode == 1


def test_plots_write_pngs_atomically(scored, tmp_path):
    root, _, _, channels, table, *_ = scored
    _, source = paired_episodes(root, episodes=[2])
    ep = next(iter(source()))
    rows = table[table["episode_index"] == 2]
    out = plot_episode(ep.command, ep.state, channels.names, rows, tmp_path / "ep.png", fps=30)
    assert iio.imread(out).ndim == 3
    with pytest.raises(OutputExistsError):
        plot_episode(ep.command, ep.state, channels.names, rows, out)
    with pytest.raises(DatasetError):
        plot_episode(ep.command, ep.state, channels.names, rows.iloc[:5], tmp_path / "bad.png")
    assert not (tmp_path / "bad.png").exists()
    timeline = plot_hybrid_timeline(table, tmp_path / "hybrid.png")
    img = iio.imread(timeline)
    assert img.ndim == 3
    # red (command targets) appears exactly when some frame is Hybrid
    rgb = img[..., :3].reshape(-1, 3).astype(int)
    has_red = bool(np.any((rgb[:, 0] > 180) & (rgb[:, 1] < 80) & (rgb[:, 2] < 80)))
    assert has_red == bool(table["hybrid"].any())
    assert sorted(p.name for p in tmp_path.iterdir()) == ["ep.png", "hybrid.png"]
