"""Trained policies as MLflow models, and the best setting per task in the model registry.

:func:`log_policy_model` logs a run's policy as an MLflow ``pyfunc`` model under the
run's artifact path ``policy_model``::

    policy_model/
      MLmodel                    signature: observation -> action chunk, params {seed}
      input_example.json         one observation of the training data
      artifacts/lerobot_policy/  the LeRobot form (config, safetensors, processors)
      python_model.pkl           CsdwPolicyModel (MLflow's own wrapper, no policy weights)

``mlflow.pyfunc.load_model("runs:/<run>/policy_model").predict({"observation.state":
(B, D_s) float32, ...})`` returns the ``(B, H, D)`` float32 action chunk in joint units:
the LeRobot pre-processor normalises, :class:`CsdwFlowPolicy` integrates the flow from
noise drawn with ``params={"seed": ...}``, the post-processor unnormalises. The weights
stay in safetensors; the pickle holds only the wrapper class.

:func:`register_best` registers, for one task, the run of the best setting (highest mean
success rate over its seeds, then the best seed) as a new version of ``csdw-<task>`` with
the alias ``best``.
"""

from __future__ import annotations

import json
import tempfile
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import mlflow
import numpy as np
from mlflow.entities import Dataset, DatasetInput, InputTag
from mlflow.models import infer_signature
from mlflow.tracking import MlflowClient

from flows.tracking import log_inputs, retry_duplicate

MODEL_ARTIFACT = "policy_model"
"""Artifact path of the logged model inside its run."""
LEROBOT_ARTIFACT = "lerobot_policy"
"""Name of the LeRobot policy directory among the model's artifacts."""
BEST_ALIAS = "best"


def registered_name(task: str) -> str:
    """Model-registry name of a task's policy: ``csdw-<task>``."""
    return f"csdw-{task}"


class CsdwPolicyModel(mlflow.pyfunc.PythonModel):
    """pyfunc wrapper: ``{feature: (B, ...) float32}`` -> ``(B, H, D)`` action chunk."""

    def load_context(self, context) -> None:
        import csdw_core.policy.lerobot_policy  # noqa: F401  (registers csdw_flow)
        from csdw_core.policy.lerobot_policy.convert import load_lerobot_policy

        self.policy, self.pre, self.post = load_lerobot_policy(context.artifacts[LEROBOT_ARTIFACT])

    def predict(self, context, model_input, params=None):
        """``model_input``: feature -> ``(B, ...)`` array; returns the ``(B, H, D)`` float32 chunk."""
        import torch

        seed = int((params or {}).get("seed", 0))
        batch = {
            k: torch.as_tensor(np.asarray(v, dtype=np.float32)) for k, v in model_input.items()
        }
        batch = self.pre(batch)
        chunk = self.policy.predict_action_chunk(
            batch, generator=torch.Generator().manual_seed(seed)
        )
        return self.post(chunk).cpu().numpy().astype(np.float32)


def _client(client_or_tracker) -> MlflowClient:
    return getattr(client_or_tracker, "client", client_or_tracker)


def _input_example(policy, means: dict[str, list[float]]) -> dict[str, np.ndarray]:
    """One observation (batch of 1): the training split's mean vectors, images mid-grey."""
    example: dict[str, np.ndarray] = {}
    for key, ft in policy.config.input_features.items():
        if ft.type.value == "VISUAL":
            example[key] = np.full((1, *ft.shape), 0.5, dtype=np.float32)
        else:
            example[key] = np.asarray(means[key], dtype=np.float32).reshape(1, *ft.shape)
    return example


def log_policy_model(
    client_or_tracker,
    run_id: str,
    run_dir: str | Path,
    dataset_name: str,
    dataset_digest: str,
    *,
    dataset_source: str | None = None,
    task: str | None = None,
    setting: str | None = None,
    seed: int = 0,
    temporal_ensemble: float | None = None,
) -> str:
    """Log ``run_dir``'s trained policy to run ``run_id`` as an MLflow pyfunc model.

    Args:
        client_or_tracker: an :class:`mlflow.MlflowClient` or a ``flows.tracking.Tracker``.
        run_id: the (open) training run to log to.
        run_dir: a training run directory (``policy/``) or a policy directory.
        dataset_name, dataset_digest: the training dataset, recorded as the run's
            ``training`` input and in the model's metadata.
        dataset_source: where the dataset lives (default: unknown).
        task, setting: recorded in the model's metadata.
        seed: flow-noise seed of the input example's prediction.
        temporal_ensemble: how the run's trials executed the policy (None = receding
            horizon), stored in the LeRobot config so ``select_action`` does the same.

    Returns:
        The model URI ``runs:/<run_id>/policy_model``.
    """
    import torch

    from csdw_core.evaluate import policy_dir_of
    from csdw_core.policy.lerobot_policy.convert import export_lerobot_policy, load_lerobot_policy
    from csdw_core.policy.modeling import NormStats

    client = _client(client_or_tracker)
    policy_dir = policy_dir_of(run_dir)
    with tempfile.TemporaryDirectory(prefix="csdw-model-") as tmp:
        lerobot_dir = export_lerobot_policy(
            policy_dir, Path(tmp) / LEROBOT_ARTIFACT, temporal_ensemble=temporal_ensemble
        )
        policy, pre, post = load_lerobot_policy(lerobot_dir)
        stats = NormStats.from_json((policy_dir / "stats.json").read_text())
        example = _input_example(policy, {k: v["mean"] for k, v in stats.features.items()})
        batch = pre({k: torch.from_numpy(v) for k, v in example.items()})
        chunk = policy.predict_action_chunk(batch, generator=torch.Generator().manual_seed(seed))
        output = post(chunk).cpu().numpy().astype(np.float32)
        signature = infer_signature(example, output, params={"seed": 0})
        metadata = {
            "task": task,
            "setting": setting,
            "dataset": {"name": dataset_name, "digest": dataset_digest, "source": dataset_source},
            "chunk_size": policy.config.chunk_size,
            "n_action_steps": policy.config.n_action_steps,
            "temporal_ensemble_coeff": policy.config.temporal_ensemble_coeff,
            "lerobot_policy_type": policy.config.type,
        }
        model_dir = Path(tmp) / MODEL_ARTIFACT
        mlflow.pyfunc.save_model(
            path=str(model_dir),
            python_model=CsdwPolicyModel(),
            artifacts={LEROBOT_ARTIFACT: str(lerobot_dir)},
            signature=signature,
            input_example=example,
            metadata=metadata,
            pip_requirements=_requirements(),
        )
        client.log_artifacts(run_id, str(model_dir), MODEL_ARTIFACT)
    dataset = Dataset(
        name=dataset_name,
        digest=str(dataset_digest)[:36],
        source_type="local",
        source=json.dumps({"uri": dataset_source or dataset_name}),
    )
    log_inputs(
        client, run_id, [DatasetInput(dataset, tags=[InputTag("mlflow.data.context", "training")])]
    )
    client.set_tag(run_id, "csdw.model_uri", f"runs:/{run_id}/{MODEL_ARTIFACT}")
    return f"runs:/{run_id}/{MODEL_ARTIFACT}"


def _requirements() -> list[str]:
    from importlib.metadata import version

    return [f"{pkg}=={version(pkg)}" for pkg in ("csdw", "lerobot", "torch", "mlflow")]


@dataclass(frozen=True)
class RunRate:
    """One trained policy's evaluation: its MLflow run, setting and success rate."""

    run_id: str
    setting: str
    rate: float
    """Success rate of the task's final stage in [0, 1]."""


def register_best(tracker, task: str, runs_with_rates: Sequence[RunRate | tuple[str, str, float]]):
    """Register the best setting's policy of ``task`` as a version of ``csdw-<task>`` (alias ``best``).

    The best setting has the highest mean rate over its runs (seeds); among its runs the
    one with the highest rate is registered (the first on ties). Every run must have a
    model logged by :func:`log_policy_model`.

    Returns:
        The new :class:`mlflow.entities.model_registry.ModelVersion` (tags: task, setting,
        rate, setting_mean_rate).
    """
    client = _client(tracker)
    rows = [r if isinstance(r, RunRate) else RunRate(*r) for r in runs_with_rates]
    if not rows:
        raise ValueError(f"no evaluated runs for task {task!r}")
    for r in rows:
        if not np.isfinite(r.rate) or not 0.0 <= r.rate <= 1.0:
            raise ValueError(f"run {r.run_id}: rate must be in [0, 1], got {r.rate}")
    means: dict[str, float] = {}
    for setting in dict.fromkeys(r.setting for r in rows):
        means[setting] = float(np.mean([r.rate for r in rows if r.setting == setting]))
    best_setting = max(means, key=means.__getitem__)
    best = max((r for r in rows if r.setting == best_setting), key=lambda r: r.rate)
    run = client.get_run(best.run_id)
    source = f"{run.info.artifact_uri}/{MODEL_ARTIFACT}"
    name = registered_name(task)
    try:
        client.get_registered_model(name)
    except mlflow.exceptions.MlflowException:
        try:
            client.create_registered_model(
                name, description=f"CSDW flow-matching policy for {task}: best setting by success"
            )
        except mlflow.exceptions.MlflowException:  # another flow run created it meanwhile
            client.get_registered_model(name)
    tags: dict[str, Any] = {
        "task": task,
        "setting": best.setting,
        "rate": f"{best.rate:.6g}",
        "setting_mean_rate": f"{means[best_setting]:.6g}",
    }
    mv = client.create_model_version(name, source=source, run_id=best.run_id, tags=tags)
    # an upsert on the server, but two flow runs finishing at once can race on its insert
    retry_duplicate(client.set_registered_model_alias, name, BEST_ALIAS, mv.version)
    return mv
