"""Write the JSON Schemas of every user-facing config and map to ``schemas/``.

``make schemas`` runs this; ``tests/pipeline/test_schemas.py`` fails when a
committed schema no longer matches its pydantic model.
"""

from __future__ import annotations

import importlib
import json
import sys
from pathlib import Path

MODELS = {
    "pipeline_config": "csdw_core.pipeline.config:PipelineConfig",
    "csdw_config": "csdw_core.config:CsdwConfig",
    "channel_map": "csdw_core.channels:ChannelMap",
    "topic_map": "csdw_core.ingest.topic_map:TopicMap",
    "sim_config": "csdw_core.sim.config:SimConfig",
    "policy_config": "csdw_core.policy.configuration:PolicyConfig",
    "train_config": "csdw_core.policy.configuration:TrainConfig",
    "calibration": "csdw_core.calibration_model:Calibration",
}
"""File stem -> ``module:Model`` of each exported schema."""


def schema_text(target: str) -> str:
    module, name = target.split(":")
    model = getattr(importlib.import_module(module), name)
    return json.dumps(model.model_json_schema(), indent=2, sort_keys=True) + "\n"


def export(out_dir: Path) -> list[Path]:
    out_dir.mkdir(parents=True, exist_ok=True)
    written = []
    for stem, target in MODELS.items():
        path = out_dir / f"{stem}.schema.json"
        path.write_text(schema_text(target))
        written.append(path)
    return written


if __name__ == "__main__":
    for p in export(Path(sys.argv[1] if len(sys.argv) > 1 else "schemas")):
        print(p)
