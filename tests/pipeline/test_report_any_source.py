"""The any-source report's pieces: intervals, tables, the held-out split, seeds, sources, HTML."""

from __future__ import annotations

import json

import numpy as np
import pandas as pd
import pytest
from PIL import Image

from csdw_core.errors import ConfigError, CsdwError, DatasetError
from csdw_core.pipeline.config import LeRobotSource, PipelineConfig
from csdw_core.pipeline.driver import held_out_episodes, resolve_lerobot_root
from csdw_core.report import (
    calibration_markdown,
    offline_markdown,
    offline_table,
    plot_offline_errors,
    weighted_mean_bootstrap,
)
from csdw_core.report_html import write_html


def test_weighted_mean_bootstrap_known_answer():
    # one seed: episodes with errors 1 and 3 over 1 and 3 targets -> pooled 2.5
    est = weighted_mean_bootstrap([(np.array([1.0, 3.0]), np.array([1, 3]))])
    assert est.value == pytest.approx(2.5)
    assert 1.0 <= est.low < est.value < est.high <= 3.0
    # two seeds: the mean over seeds of their pooled errors; NaN units are dropped
    est = weighted_mean_bootstrap(
        [(np.array([1.0, np.nan]), np.array([2, 5])), (np.array([3.0]), np.array([4]))]
    )
    assert est.value == pytest.approx(2.0)
    assert est.low <= 2.0 <= est.high
    assert np.isnan(weighted_mean_bootstrap([(np.array([np.nan]), np.array([3]))]).value)
    # a single unit: a zero-width interval at the value, never a made-up spread
    one = weighted_mean_bootstrap([(np.array([0.7]), np.array([9]))])
    assert (one.value, one.low, one.high) == pytest.approx((0.7, 0.7, 0.7))


def _errors() -> pd.DataFrame:
    rows = []
    for setting, base in (("command", 1.0), ("csdw", 0.5)):
        for seed in (0, 1):
            for ep in (8, 9):
                for target in ("command", "state"):
                    for subset in ("all", "high_weight", "contact"):
                        empty = subset == "contact"
                        rows.append(
                            {
                                "setting": setting,
                                "train_seed": seed,
                                "episode_index": ep,
                                "target": target,
                                "subset": subset,
                                "mse": np.nan if empty else base + 0.1 * seed + 0.01 * ep,
                                "targets": 0 if empty else 10,
                            }
                        )
    return pd.DataFrame(rows)


def test_offline_table_means_over_seeds_and_marks_empty_subsets(tmp_path):
    table = offline_table(_errors())
    r = table[(table.setting == "csdw") & (table.target == "state") & (table.subset == "all")]
    # seed 0: mean(0.58, 0.59) = 0.585; seed 1: 0.685 -> mean over seeds 0.635
    assert r.iloc[0]["mse"] == pytest.approx(0.635)
    assert r.iloc[0]["ci_low"] <= 0.635 <= r.iloc[0]["ci_high"]
    assert (r.iloc[0]["seeds"], r.iloc[0]["episodes"], r.iloc[0]["targets"]) == (2, 2, 40)
    assert table[table.subset == "contact"]["mse"].isna().all()
    md = offline_markdown(table, [8, 9])
    assert "| CSDW | 0.635 [" in md and "n/a (no such frames)" in md and "[8, 9]" in md
    png = plot_offline_errors(table, tmp_path / "offline.png")
    img = np.asarray(Image.open(png).convert("L"))
    assert img.std() > 5  # drawn, not blank


def test_calibration_markdown_names_inactive_channels():
    ch = {
        "name": "left_wrist",
        "gripper": False,
        "active": True,
        "inactive_reason": None,
        "lo_command": -1.0,
        "hi_command": 1.0,
        "lo_state": -0.9,
        "hi_state": 0.95,
        "polarity": 1,
        "response_frames": 4,
        "response_s": 4 / 30,
        "response_corr": 0.98,
        "noise_floor": 0.002,
    }
    dead = ch | {"name": "left_gripper", "gripper": True, "active": False, "polarity": -1}
    dead["inactive_reason"] = "range below epsilon"
    md = calibration_markdown(
        {"channels": [ch, dead], "fps": 30.0, "k_bar": 4, "episodes": [0, 1, 2]}
    )
    assert "| left_wrist | no | [-1, 1] | [-0.9, 0.95] | +1 | 4 / 0.133 |" in md
    assert "| left_gripper | yes |" in md and "no: range below epsilon |" in md
    assert "calibrated on 3 episodes" in md


@pytest.mark.parametrize(
    ("episodes", "held"),
    [(range(5), [4]), (range(10), [8, 9]), ([3, 1, 2, 0], [3]), ([0, 1], [1]), ([0], [])],
)
def test_held_out_split_is_the_last_episodes(episodes, held):
    assert held_out_episodes(list(episodes)) == held


def test_evaluation_seeds_must_not_be_demo_seeds():
    with pytest.raises(ValueError, match=r"overlap its demonstration seeds 9995\.\.10014"):
        PipelineConfig(source={"kind": "sim", "episodes": 20, "seed": 9995})
    with pytest.raises(ValueError, match=r"connector_mating overlap .* \(seeds 100\.\.104\)"):
        PipelineConfig(
            source={
                "kind": "sim",
                "episodes": {"cable_insertion": 5, "connector_mating": 105, "package_transfer": 5},
            },
            evaluation={"seed": 100, "trials": 5},
        )
    # disjoint ranges (and every shipped profile) are accepted
    PipelineConfig(source={"kind": "sim", "episodes": 20, "seed": 0}, evaluation={"seed": 20})
    for profile in ("tiny", "small", "quick", "full"):
        PipelineConfig(profile=profile)
    # other sources record their own seeds: not checked here
    PipelineConfig(source={"kind": "lerobot", "root": "x"}, evaluation={"seed": 0})


def test_lerobot_source_by_repo_id_from_lerobot_cache(tmp_path, monkeypatch):
    with pytest.raises(ValueError, match="root, its repo_id"):
        LeRobotSource()
    with pytest.raises(ValueError, match="repo_id"):
        LeRobotSource(repo_id="../escape")
    home = tmp_path / "lerobot_home"
    (home / "someone" / "so101" / "meta").mkdir(parents=True)
    (home / "someone" / "so101" / "meta" / "info.json").write_text("{}")
    monkeypatch.setenv("HF_LEROBOT_HOME", str(home))
    assert resolve_lerobot_root(LeRobotSource(repo_id="someone/so101")) == home / "someone/so101"
    assert resolve_lerobot_root(LeRobotSource(repo_id="a/b", root="/data/x")).as_posix() == (
        "/data/x"
    )


def test_lerobot_source_by_repo_id_from_hub_cache_offline(tmp_path, monkeypatch):
    import huggingface_hub.constants as hf

    monkeypatch.setenv("HF_LEROBOT_HOME", str(tmp_path / "empty"))
    monkeypatch.setattr(hf, "HF_HUB_OFFLINE", True)
    monkeypatch.setattr(hf, "HF_HUB_CACHE", str(tmp_path / "hub"))
    repo = tmp_path / "hub" / "datasets--someone--so101"
    commit = "0123456789abcdef0123456789abcdef01234567"
    (repo / "refs").mkdir(parents=True)
    (repo / "refs" / "main").write_text(commit)
    (repo / "snapshots" / commit / "meta").mkdir(parents=True)
    (repo / "snapshots" / commit / "meta" / "info.json").write_text("{}")
    root = resolve_lerobot_root(LeRobotSource(repo_id="someone/so101"))
    assert root == repo / "snapshots" / commit
    with pytest.raises(DatasetError, match="'someone/absent' is neither in") as err:
        resolve_lerobot_root(LeRobotSource(repo_id="someone/absent"))
    assert err.value.field == "source.repo_id" and isinstance(err.value, CsdwError)


def test_html_page_lists_tables_figures_and_links(tmp_path):
    Image.new("RGB", (40, 30), (200, 30, 30)).save(tmp_path / "fig.png")
    page = write_html(
        tmp_path,
        "Report <1>",
        [("Weights", "| a | b |\n|---|---:|\n| x | 1.5 |\n", [("fig.png", "a figure")])],
        {"task__csdw__0": "http://127.0.0.1:5999/#/experiments/1/runs/abc"},
    )
    text = page.read_text()
    assert "<title>Report &lt;1&gt;</title>" in text
    assert "<td>x</td>" in text and '<img src="fig.png"' in text
    assert 'href="http://127.0.0.1:5999/#/experiments/1/runs/abc">task__csdw__0</a>' in text
    assert "http" not in text.replace("http://127.0.0.1:5999", "")  # nothing from the network
    with pytest.raises(ConfigError, match="not a file in the report folder"):
        write_html(tmp_path, "t", [("s", "", [("missing.png", "gone")])])
    with pytest.raises(ConfigError):
        write_html(tmp_path, "t", [("s", "", [("../fig.png", "outside")])])
    assert json.dumps(text)  # one self-contained string
