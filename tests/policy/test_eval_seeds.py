"""Evaluation never silently reuses the training demonstrations' seeds (issue 14)."""

from __future__ import annotations

import json

from csdw_core.cli.app import run_app
from csdw_core.evaluate import DEFAULT_TRIAL_SEED, demo_seeds


def _run_dir(tmp_path, seeds):
    ds = tmp_path / "ds"
    (ds / "meta").mkdir(parents=True)
    episodes = [{"source": f"s{s}.mcap", "status": "kept", "seed": s} for s in seeds]
    episodes.append({"source": "bad.mcap", "status": "rejected", "seed": 999})
    (ds / "meta" / "csdw_ingest.json").write_text(json.dumps({"report": {"episodes": episodes}}))
    run = tmp_path / "run"
    run.mkdir()
    (run / "train_config.json").write_text(json.dumps({"dataset_root": str(ds)}))
    return run


def test_demo_seeds_come_from_the_training_dataset(tmp_path):
    run = _run_dir(tmp_path, [0, 1, 2])
    assert demo_seeds(run) == {0, 1, 2}  # the rejected episode's seed is not a training seed
    assert demo_seeds(run / "policy") == {0, 1, 2}
    assert demo_seeds(tmp_path / "nowhere") == set()


def test_evaluate_refuses_trial_seeds_that_repeat_demonstrations(tmp_path, capsys):
    run = _run_dir(tmp_path, [0, 1, 2])
    argv = ["evaluate", str(run), "--task", "cable_insertion", "--trials", "5", "--seed", "2"]
    assert run_app(argv) == 2
    err = " ".join(capsys.readouterr().err.split())
    assert "repeat 1 seed(s)" in err and "--seed" in err and "--allow-demo-seeds" in err
    assert not (run / "eval").exists()
    assert DEFAULT_TRIAL_SEED > 2  # the default range is apart from csdw simulate's seeds
