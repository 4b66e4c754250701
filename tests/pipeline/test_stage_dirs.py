"""Keyed stage directories: results, resume after a kill, cached reuse, locks (pipeline.store)."""

from __future__ import annotations

import json
import threading
from pathlib import Path

import pytest
from pydantic import Field

from csdw_core.pipeline.config import PipelineConfig
from csdw_core.pipeline.stages.base import StageResult
from csdw_core.pipeline.store import (
    SUCCESS,
    chunks,
    code_version,
    fingerprint,
    input_identity,
    run_stage,
    stage_key,
)


class Out(StageResult):
    file: Path | None = None
    files: list[Path] = Field(default_factory=list)
    n: int = 0


def _body(calls: list[int]):
    def body(tmp: Path) -> Out:
        calls.append(1)
        (tmp / "out.txt").write_text("x")
        return Out(file=tmp / "out.txt", files=[tmp / "out.txt"], n=3)

    return body


def test_paths_are_absolute_in_fresh_and_cached_results(tmp_path):
    calls: list[int] = []
    out = tmp_path / "stage-abc"
    first = run_stage(out, _body(calls), Out)
    second = run_stage(out, _body(calls), Out)
    assert calls == [1], "a finished stage ran again"
    assert first.cached is False and second.cached is True
    for result in (first, second):
        assert result.file == out / "out.txt"
        assert result.files == [out / "out.txt"]
        assert result.file.read_text() == "x"
        assert result.n == 3
    # The marker stores paths relative to the stage directory, so it can move.
    assert json.loads((out / SUCCESS).read_text())["file"] == "@/out.txt"


def test_a_failed_stage_leaves_nothing_that_looks_finished(tmp_path):
    out = tmp_path / "stage-x"

    def boom(tmp: Path) -> Out:
        (tmp / "half.bin").write_bytes(b"half")
        raise RuntimeError("killed")

    with pytest.raises(RuntimeError):
        run_stage(out, boom, Out)
    assert not out.exists()
    calls: list[int] = []
    run_stage(out, _body(calls), Out)  # a rerun starts from an empty directory
    assert calls == [1] and not (out / "half.bin").exists()


def test_resumable_stage_gets_back_its_partial_directory(tmp_path):
    out = tmp_path / "train-x"
    seen = []

    def first(tmp: Path) -> Out:
        (tmp / "ckpt").write_text("step 50")
        raise KeyboardInterrupt

    def second(tmp: Path) -> Out:
        seen.append((tmp / "ckpt").read_text())
        return Out()

    with pytest.raises(KeyboardInterrupt):
        run_stage(out, first, Out, resumable=True)
    run_stage(out, second, Out, resumable=True)
    assert seen == ["step 50"]


def test_concurrent_runs_of_one_stage_run_it_once(tmp_path):
    """Two runs sharing a work dir: the second waits for the first and reuses its result."""
    out = tmp_path / "stage-shared"
    calls: list[int] = []
    started, release = threading.Event(), threading.Event()

    def slow(tmp: Path) -> Out:
        calls.append(1)
        started.set()
        release.wait(10)
        (tmp / "out.txt").write_text("first")
        return Out(file=tmp / "out.txt")

    results: list[Out] = []
    first = threading.Thread(target=lambda: results.append(run_stage(out, slow, Out)))
    first.start()
    started.wait(10)
    second = threading.Thread(target=lambda: results.append(run_stage(out, _body(calls), Out)))
    second.start()
    second.join(0.3)
    assert second.is_alive(), "the second run did not wait for the first"
    release.set()
    first.join(10)
    second.join(10)
    assert calls == [1]
    assert sorted(r.cached for r in results) == [False, True]
    assert (out / "out.txt").read_text() == "first"
    assert sorted(p.name for p in tmp_path.iterdir() if not p.name.endswith(".lock")) == [
        "stage-shared"
    ]


def test_keys_change_with_config_and_inputs(tmp_path):
    f = tmp_path / "a.bin"
    f.write_bytes(b"1")
    k1 = stage_key("score", {"gamma": 1.0}, f)
    assert k1 == stage_key("score", {"gamma": 1.0}, f)
    assert k1 != stage_key("score", {"gamma": 2.0}, f)
    f.write_bytes(b"2")
    assert k1 != stage_key("score", {"gamma": 1.0}, f)
    assert fingerprint({"a": 1, "b": 2}) == fingerprint({"b": 2, "a": 1})


def test_inputs_inside_finished_stages_are_identified_by_the_stage(tmp_path):
    calls: list[int] = []
    a, b = tmp_path / "w1" / "stage-k", tmp_path / "w2" / "stage-k"
    run_stage(a, _body(calls), Out)
    run_stage(b, _body(calls), Out)
    # the same stage in two work dirs: the same identity, so keys downstream agree
    assert input_identity(a / "out.txt") == input_identity(b / "out.txt") == "stage-k/out.txt"
    loose = tmp_path / "loose.txt"
    loose.write_text("x")
    assert input_identity(loose) == fingerprint(loose)


def test_chunks_and_profiles():
    assert chunks(list(range(5)), 2) == [[0, 1], [2, 3], [4]]
    cfg = PipelineConfig(profile="tiny", train={"steps": 7})
    assert cfg.train.steps == 7 and cfg.source.episodes == 3  # profile fields fill the rest
    with pytest.raises(ValueError, match="unknown task"):
        PipelineConfig(source={"kind": "sim", "tasks": ["juggling"]})


def test_stage_keys_follow_the_code_they_depend_on(tmp_path, monkeypatch):
    from csdw_core.pipeline import store

    (tmp_path / "policy").mkdir()
    (tmp_path / "policy" / "model.py").write_text("A = 1\n")
    (tmp_path / "scoring.py").write_text("B = 1\n")
    monkeypatch.setattr(store, "PACKAGE", tmp_path)
    code_version.cache_clear()
    train0, score0 = code_version(("policy",)), code_version(("scoring.py",))
    (tmp_path / "policy" / "model.py").write_text("A = 2\n")
    code_version.cache_clear()
    assert code_version(("policy",)) != train0  # policy code changed: retrain
    assert code_version(("scoring.py",)) == score0  # scoring untouched: keep its outputs
    code_version.cache_clear()


def test_plots_key_only_the_diagnostics():
    """Editing plots.py or report.py re-runs diagnostics and the report, never scoring or training."""
    from csdw_core.pipeline.driver import STAGES

    for name, mod in STAGES.items():
        draws = any(c in ("plots.py", "report.py", "figures.py") for c in mod.CODE)
        assert draws == (name == "diagnostics"), name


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
    assert info.value.field.startswith(field)


def test_unreadable_config_file_is_a_config_error(tmp_path):
    from csdw_core.errors import ConfigError
    from csdw_core.pipeline import load_pipeline_config

    bad = tmp_path / "p.yaml"
    bad.write_bytes(b"\xff\xfe\x00binary")
    with pytest.raises(ConfigError) as info:
        load_pipeline_config(bad)
    assert info.value.file == str(bad)
