"""flows/models.py against a sqlite MLflow store: a trained policy logged as a pyfunc model,
loaded back and asked for an action chunk; the best setting registered per task."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from conftest import synth_episodes

from csdw_core.constants import OBS_ENV_STATE, OBS_STATE
from csdw_core.policy.configuration import PolicyConfig, TrainConfig
from csdw_core.policy.data import build_training_set
from csdw_core.policy.trainer import fit

H = 5


def _run(tmp_path, name, setting):
    obs, labels, weights = synth_episodes(d_s=4, d_e=3)
    ts = build_training_set(obs, labels, weights, setting, H)
    cfg = TrainConfig(
        policy=PolicyConfig(chunk_size=H, n_action_steps=2, hidden_dim=16, num_layers=1),
        steps=3,
        batch_size=4,
        warmup_steps=0,
        device="cpu",
    )
    return fit(ts, tmp_path / name, cfg, progress=False), ts


@pytest.mark.slow
def test_log_load_predict_and_register_best(tmp_path):
    import mlflow

    from csdw_core.policy.checkpoint import load_policy
    from flows.models import MODEL_ARTIFACT, log_policy_model, register_best
    from flows.tracking import Tracker

    uri = f"sqlite:///{tmp_path / 'mlflow.db'}"
    tracker = Tracker(uri, (tmp_path / "artifacts").as_uri())
    mlflow.set_tracking_uri(uri)
    csdw, ts = _run(tmp_path, "csdw", "csdw")
    command, _ = _run(tmp_path, "command", "command")
    runs = {}
    for name, result in (("csdw", csdw), ("command", command)):
        runs[name] = tracker.start_run("csdw/test", f"test__{name}__0")
        model_uri = log_policy_model(
            tracker,
            runs[name],
            result.out_dir,
            "test-demos",
            "abc123",
            dataset_source=str(tmp_path / "ds"),
            task="cable_insertion",
            setting=name,
        )
        assert model_uri == f"runs:/{runs[name]}/{MODEL_ARTIFACT}"
        tracker.end_run(runs[name])

    model = mlflow.pyfunc.load_model(f"runs:/{runs['csdw']}/{MODEL_ARTIFACT}")
    sig = model.metadata.signature
    assert {s.name for s in sig.inputs.inputs} == {OBS_STATE, OBS_ENV_STATE}
    assert sig.outputs.inputs[0].shape[-2:] == (H, 4)
    assert model.metadata.metadata["dataset"]["digest"] == "abc123"
    batch = ts.get_batch([3, 11])
    obs = {k: batch[k].numpy() for k in (OBS_STATE, OBS_ENV_STATE)}
    chunk = model.predict(obs, params={"seed": 7})
    assert chunk.shape == (2, H, 4) and chunk.dtype == np.float32
    want = load_policy(csdw.policy_dir).sample_actions(
        {k: torch.from_numpy(v) for k, v in obs.items()}, generator=torch.Generator().manual_seed(7)
    )
    np.testing.assert_allclose(chunk, want.numpy(), rtol=1e-5, atol=1e-5)
    # the training dataset is the run's input
    inputs = tracker.client.get_run(runs["csdw"]).inputs.dataset_inputs
    assert [d.dataset.name for d in inputs] == ["test-demos"]

    # best setting: mean over seeds (command 0.5, csdw 0.75) -> the csdw run
    mv = register_best(
        tracker,
        "cable_insertion",
        [(runs["command"], "command", 0.5), (runs["csdw"], "csdw", 0.75)],
    )
    assert mv.tags["setting"] == "csdw" and mv.run_id == runs["csdw"]
    best = mlflow.pyfunc.load_model("models:/csdw-cable_insertion@best")
    np.testing.assert_allclose(best.predict(obs, params={"seed": 7}), chunk, rtol=1e-6)
    with pytest.raises(ValueError, match="rate"):
        register_best(tracker, "cable_insertion", [(runs["csdw"], "csdw", 1.5)])
    with pytest.raises(ValueError, match="no evaluated runs"):
        register_best(tracker, "cable_insertion", [])
