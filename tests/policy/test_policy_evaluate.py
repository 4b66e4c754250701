"""Wilson intervals (known answers) and rollouts in the real benchmark env."""

from __future__ import annotations

import json
import math

import numpy as np
import pandas as pd
import pytest
import torch

from csdw_core.errors import ConfigError, CsdwError, OutputExistsError
from csdw_core.evaluate import evaluate, summarise, wilson_interval


@pytest.mark.parametrize(
    ("k", "n", "lo", "hi"),
    [
        # reference values: Wilson (1927) score interval, z = 1.96 (e.g. statsmodels' "wilson")
        (0, 10, 0.0, 0.277540),
        (1, 10, 0.017876, 0.404156),
        (5, 10, 0.236590, 0.763410),
        (10, 10, 0.722460, 1.0),
    ],
)
def test_wilson_interval_known_answers(k, n, lo, hi):
    got = wilson_interval(k, n)
    assert got == pytest.approx((lo, hi), abs=2e-6)


@pytest.mark.parametrize(("k", "n"), [(0, 3), (2, 9), (8, 20), (81, 263), (499, 500)])
def test_wilson_interval_matches_scipy(k, n):
    from scipy.stats import binomtest, norm

    ref = binomtest(k, n).proportion_ci(confidence_level=0.95, method="wilson")
    assert wilson_interval(k, n, z=float(norm.ppf(0.975))) == pytest.approx(
        (ref.low, ref.high), abs=1e-9
    )


def test_wilson_interval_properties():
    for n in (1, 7, 30):
        for k in range(n + 1):
            lo, hi = wilson_interval(k, n)
            assert 0 <= lo <= k / n <= hi <= 1
    # symmetric in successes/failures, narrower with more trials, wider with larger z
    lo, hi = wilson_interval(3, 10)
    assert wilson_interval(7, 10) == pytest.approx((1 - hi, 1 - lo))
    assert np.diff(wilson_interval(30, 100)) < np.diff(wilson_interval(3, 10))
    assert np.diff(wilson_interval(3, 10, z=2.576)) > np.diff(wilson_interval(3, 10))
    assert wilson_interval(0, 0) == (0.0, 1.0)
    with pytest.raises(ValueError):
        wilson_interval(5, 4)


def test_summarise_counts_stage_successes():
    trials = pd.DataFrame(
        {"alignment": [True, True, False, True], "full_insertion": [True, False, False, False]}
    )
    s = summarise(trials, "cable_insertion")
    assert s["alignment"]["rate"] == 0.75 and s["alignment"]["successes"] == 3
    assert s["full_insertion"]["trials"] == 4
    assert (s["full_insertion"]["ci_low"], s["full_insertion"]["ci_high"]) == wilson_interval(1, 4)


def test_evaluate_refuses_bad_arguments(tmp_path):
    with pytest.raises(CsdwError):
        evaluate(tmp_path, "cable_insertion", trials=1)  # no policy there
    with pytest.raises(ConfigError):
        evaluate(tmp_path, "cable_insertion", trials=0)
    with pytest.raises(ConfigError):
        evaluate(tmp_path, "no_such_task", trials=1)


def _home_policy(tmp_path):
    """An untrained policy whose normalisation centres its actions on the home pose."""
    import csdw_core.sim as sim
    from csdw_core.policy.checkpoint import save_policy
    from csdw_core.policy.configuration import PolicyConfig
    from csdw_core.policy.modeling import FlowMatchingPolicy, NormStats

    env = sim.make_env("cable_insertion")
    obs, _ = env.reset(seed=0)
    home = env.home_action()
    env.close()
    rng = np.random.default_rng(0)
    stats = NormStats.compute(
        {
            "observation.state": obs["agent_pos"] + 0.01 * rng.normal(size=(50, 14)),
            "observation.environment_state": obs["environment_state"]
            + 0.01 * rng.normal(size=(50, len(obs["environment_state"]))),
            "action": home + 1e-3 * rng.normal(size=(50, 14)),
        }
    )
    torch.manual_seed(0)
    policy = FlowMatchingPolicy(PolicyConfig(chunk_size=10, n_action_steps=5, hidden_dim=32), stats)
    run = tmp_path / "run"
    save_policy(run / "policy", policy)
    (run / "train_config.json").write_text(json.dumps({"setting": "command"}))
    return run


@pytest.mark.slow
def test_evaluate_rolls_out_in_the_real_env_with_paired_seeds(tmp_path):
    run = _home_policy(tmp_path)
    s = evaluate(run, "cable_insertion", trials=2, seed=5, workers=1, max_steps=60, progress=False)
    trials = pd.read_parquet(s.trials_path)
    assert trials["seed"].tolist() == [5, 6] and trials["steps"].tolist() == [60, 60]
    assert trials["replans"].tolist() == [12, 12]  # 60 steps / n_action_steps 5
    assert set(["alignment", "full_insertion", "time_to_alignment_s"]) <= set(trials.columns)
    # a policy that holds the home pose reaches no stage
    assert not trials["alignment"].any() and trials["time_to_alignment_s"].isna().all()
    summary = json.loads(s.summary_path.read_text())
    assert summary["alignment"] == {
        "rate": 0.0,
        "ci_low": 0.0,
        "ci_high": pytest.approx(wilson_interval(0, 2)[1]),
        "successes": 0,
        "trials": 2,
    }
    assert s.setting == "command" and s.out_dir == run / "eval" / "cable_insertion"
    with pytest.raises(OutputExistsError):
        evaluate(run, "cable_insertion", trials=2, seed=5, workers=1, max_steps=60, progress=False)
    # same seeds -> same trials (rollouts are reproducible, so settings meet the same resets)
    again = evaluate(
        run,
        "cable_insertion",
        trials=2,
        seed=5,
        workers=2,
        max_steps=60,
        progress=False,
        out_dir=tmp_path / "again",
    )
    cols = ["seed", "steps", "alignment", "full_insertion", "stages_reached"]
    pd.testing.assert_frame_equal(pd.read_parquet(again.trials_path)[cols], trials[cols])
    assert again.workers == 2 and math.isfinite(again.trials_per_min)


@pytest.mark.slow
def test_evaluate_writes_mp4_videos(tmp_path, monkeypatch):
    monkeypatch.setenv("MUJOCO_GL", "egl")
    run = _home_policy(tmp_path)
    s = evaluate(
        run, "cable_insertion", trials=1, workers=1, videos=1, max_steps=20, progress=False
    )
    if s.video_error:
        pytest.skip(f"offscreen rendering unavailable: {s.video_error}")
    import imageio.v3 as iio

    (video,) = s.videos
    frames = iio.imread(video, plugin="pyav")
    assert frames.shape[0] == 21 and frames.shape[-1] == 3 and frames.std() > 0


@pytest.mark.slow
def test_evaluate_with_temporal_ensembling_in_the_real_env(tmp_path):
    run = _home_policy(tmp_path)
    kw = dict(trials=2, seed=5, workers=1, max_steps=30, temporal_ensemble=0.01, progress=False)
    s = evaluate(run, "cable_insertion", **kw)
    trials = pd.read_parquet(s.trials_path)
    assert trials["replans"].tolist() == [30, 30]  # a chunk per step
    assert json.loads((s.out_dir / "eval.json").read_text())["temporal_ensemble"] == 0.01
    again = evaluate(run, "cable_insertion", out_dir=tmp_path / "again", **kw)
    assert s.trials_path.read_bytes() == again.trials_path.read_bytes()


@pytest.mark.slow
@pytest.mark.parametrize("coeff", [None, 0.01])
def test_rollout_many_matches_one_trial_at_a_time(tmp_path, coeff):
    """Lockstep trials (one policy call per step for all) reproduce the one-at-a-time records."""
    from csdw_core.evaluate import rollout, rollout_many
    from csdw_core.policy.checkpoint import load_policy

    policy = load_policy(_home_policy(tmp_path) / "policy")
    kw = dict(max_steps=25, temporal_ensemble=coeff)
    many = rollout_many(policy, "cable_insertion", [11, 12, 13], **kw)
    alone = [rollout(policy, "cable_insertion", s, **kw) for s in (11, 12, 13)]
    for a, b in zip(many, alone, strict=True):
        a.pop("wall_s"), b.pop("wall_s")
        assert a == pytest.approx(b, nan_ok=True)
    assert [r["replans"] for r in many] == ([25] * 3 if coeff else [5] * 3)
