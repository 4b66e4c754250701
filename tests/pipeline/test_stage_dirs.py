"""Keyed stage directories: results, resume after a kill, cached reuse (csdw_core.pipeline)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from csdw_core.pipeline import (
    SUCCESS,
    PipelineConfig,
    chunks,
    fingerprint,
    run_stage,
    stage_key,
)


def _body(calls: list[int]):
    def body(tmp: Path) -> dict:
        calls.append(1)
        (tmp / "out.txt").write_text("x")
        return {"file": tmp / "out.txt", "nested": {"files": [str(tmp / "out.txt")]}, "n": 3}

    return body


def test_paths_are_absolute_in_fresh_and_cached_results(tmp_path):
    calls: list[int] = []
    out = tmp_path / "stage-abc"
    first = run_stage(out, _body(calls))
    second = run_stage(out, _body(calls))
    assert calls == [1], "a finished stage ran again"
    assert first["cached"] is False and second["cached"] is True
    for result in (first, second):
        assert result["file"] == str(out / "out.txt")
        assert result["nested"]["files"] == [str(out / "out.txt")]
        assert Path(result["file"]).read_text() == "x"
    # The marker stores paths relative to the stage directory, so it can move.
    assert json.loads((out / SUCCESS).read_text())["file"] == "@/out.txt"


def test_a_failed_stage_leaves_nothing_that_looks_finished(tmp_path):
    out = tmp_path / "stage-x"

    def boom(tmp: Path) -> dict:
        (tmp / "half.bin").write_bytes(b"half")
        raise RuntimeError("killed")

    with pytest.raises(RuntimeError):
        run_stage(out, boom)
    assert not out.exists()
    calls: list[int] = []
    run_stage(out, _body(calls))  # a rerun starts from an empty directory
    assert calls == [1] and not (out / "half.bin").exists()


def test_resumable_stage_gets_back_its_partial_directory(tmp_path):
    out = tmp_path / "train-x"
    seen = []

    def first(tmp: Path) -> dict:
        (tmp / "ckpt").write_text("step 50")
        raise KeyboardInterrupt

    def second(tmp: Path) -> dict:
        seen.append((tmp / "ckpt").read_text())
        return {}

    with pytest.raises(KeyboardInterrupt):
        run_stage(out, first, resumable=True)
    run_stage(out, second, resumable=True)
    assert seen == ["step 50"]


def test_keys_change_with_config_and_inputs(tmp_path):
    f = tmp_path / "a.bin"
    f.write_bytes(b"1")
    k1 = stage_key("score", {"gamma": 1.0}, f)
    assert k1 == stage_key("score", {"gamma": 1.0}, f)
    assert k1 != stage_key("score", {"gamma": 2.0}, f)
    f.write_bytes(b"2")
    assert k1 != stage_key("score", {"gamma": 1.0}, f)
    assert fingerprint({"a": 1, "b": 2}) == fingerprint({"b": 2, "a": 1})


def test_chunks_and_profiles():
    assert chunks(list(range(5)), 2) == [[0, 1], [2, 3], [4]]
    cfg = PipelineConfig(profile="tiny", train={"steps": 7})
    assert cfg.train.steps == 7 and cfg.source.episodes == 3  # profile fields fill the rest
    with pytest.raises(ValueError, match="unknown task"):
        PipelineConfig(source={"kind": "sim", "tasks": ["juggling"]})


def test_stage_keys_follow_the_code_they_depend_on(tmp_path, monkeypatch):
    from csdw_core import runner

    (tmp_path / "policy").mkdir()
    (tmp_path / "policy" / "model.py").write_text("A = 1\n")
    (tmp_path / "scoring.py").write_text("B = 1\n")
    monkeypatch.setattr(runner, "_PACKAGE", tmp_path)
    monkeypatch.setattr(runner, "STAGE_CODE", {"train": ("policy",), "score": ("scoring.py",)})
    runner.code_version.cache_clear()
    train0, score0 = runner.code_version("train"), runner.code_version("score")
    (tmp_path / "policy" / "model.py").write_text("A = 2\n")
    runner.code_version.cache_clear()
    assert runner.code_version("train") != train0  # policy code changed: retrain
    assert runner.code_version("score") == score0  # scoring untouched: keep its outputs
    runner.code_version.cache_clear()


@pytest.mark.parametrize(
    ("evaluation", "field"),
    [
        ({"trials": 0}, "evaluation.trials"),
        ({"chunk": 0}, "evaluation.chunk"),
        ({"videos": -1}, "evaluation.videos"),
    ],
)
def test_bad_evaluation_plans_name_the_field(evaluation, field):
    from csdw_core.errors import ConfigError
    from csdw_core.pipeline import load_pipeline_config

    with pytest.raises(ConfigError) as info:
        load_pipeline_config(None, profile="tiny", evaluation=evaluation)
    assert info.value.field == field


def test_unreadable_config_file_is_a_config_error(tmp_path):
    from csdw_core.errors import ConfigError
    from csdw_core.pipeline import load_pipeline_config

    bad = tmp_path / "p.yaml"
    bad.write_bytes(b"\xff\xfe\x00binary")
    with pytest.raises(ConfigError) as info:
        load_pipeline_config(bad)
    assert info.value.file == str(bad)
