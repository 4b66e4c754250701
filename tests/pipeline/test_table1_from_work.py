"""benchmarks.table1_from_work: tables from the finished tasks of a work directory."""

from __future__ import annotations

import json

import numpy as np
import pandas as pd

from benchmarks.table1_from_work import complete_tasks, finished_trials, main


def _policy(work, task, setting, seed, n, rate, finished=True):
    train = work / task / f"train-{setting}{seed}"
    (train / "policy").mkdir(parents=True)
    (train / "train_config.json").write_text(json.dumps({"train_config": {"seed": seed}}))
    ev = work / task / f"evaluate-{setting}{seed}"
    (ev / "eval").mkdir(parents=True)
    meta = {"task": task, "setting": setting, "policy_dir": str(train / "policy")}
    (ev / "eval" / "eval.json").write_text(json.dumps(meta))
    ok = np.arange(n) < round(rate * n)
    pd.DataFrame(
        {"trial": np.arange(n), "seed": 10000 + np.arange(n), "alignment": ok, "full_insertion": ok}
    ).to_parquet(ev / "eval" / "trials.parquet")
    if finished:
        (ev / "_SUCCESS.json").write_text("{}")


def test_only_tasks_with_every_policy_finished_are_tabled(tmp_path):
    work = tmp_path / "work"
    for seed in (0, 1):
        _policy(work, "cable_insertion", "state", seed, 20, 0.0)
        _policy(work, "cable_insertion", "command", seed, 20, 0.9)
    _policy(work, "connector_mating", "state", 0, 20, 0.1)
    _policy(work, "connector_mating", "command", 0, 20, 0.5, finished=False)
    trials = finished_trials(work)
    assert set(trials.task) == {"cable_insertion", "connector_mating"}
    assert complete_tasks(trials, 20) == ["cable_insertion"]
    assert main([str(work), str(tmp_path / "out")]) == 0
    md = (tmp_path / "out" / "table.md").read_text()
    assert "Cable insertion (2x20)" in md and "Connector" not in md
    # 18 of 20 trials on both seeds only for Command: the paired test supports it
    paired = pd.read_csv(tmp_path / "out" / "paired.csv")
    row = paired[
        (paired.a == "command") & (paired.b == "state") & (paired.stage == "full_insertion")
    ]
    assert bool(row.supported.iloc[0])


def test_usage_error_exits_2(capsys):
    assert main([]) == 2
    assert "Usage" in capsys.readouterr().err


def test_a_work_dir_without_finished_evaluations_exits_2_and_writes_nothing(tmp_path, capsys):
    out = tmp_path / "out"
    assert main([str(tmp_path), str(out)]) == 2
    assert "no finished evaluate stage" in capsys.readouterr().err
    assert not out.exists()
