"""Distributed work on existing engines: Dask vs threads for scoring, gloo data parallelism.

* **Scoring 200 episodes** (``--quick``: 40): the ``score`` stage mapped over the
  episodes in chunks of 10, as the pipeline maps it
  (:class:`flows.pipeline.PrefectExecutor`), once on Prefect's thread runner
  (``max_workers=2``) and once on prefect-dask's ``DaskTaskRunner`` with a
  ``distributed.LocalCluster`` of 2 worker processes of 1 thread
  (:func:`flows.pipeline.make_task_runner`, ``runner: dask``). Both against one local
  Prefect server in its own process (:func:`flows.services.local_api`), fresh work
  directories each time, interleaved repetitions in this run. Each flow maps the
  episodes twice: ``cold`` (Dask's worker processes import the stage on their first
  task) and ``warm``. Reported: medians of both maps and of the whole flow (the Dask
  cluster's start and stop included), the ratios Dask / threads, and that both score
  every frame identically.
* **Gloo data-parallel training on CPU** (:mod:`csdw_core.policy.distributed`): the
  default policy (H=20, 3x256 MLP) on a synthetic 14-joint dataset, global batch 64,
  CSDW setting: two gloo processes of 1 torch thread each (32 rows per rank) against
  one process of the same code with 1 thread and with 2 threads; global samples/s
  over the steps (process start and rendezvous excluded), interleaved repetitions.

    .venv/bin/python -m benchmarks distributed [--quick]
"""

from __future__ import annotations

import json
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

_TESTS = Path(__file__).resolve().parents[1] / "tests"
if str(_TESTS) not in sys.path:
    sys.path.insert(0, str(_TESTS))

CHUNK = 10
"""Episodes per score task run (the small and quick profiles' ``chunk_episodes``)."""


# ------------------------------------------------------------------ scoring
def _dataset(root: Path, episodes: int) -> tuple[Path, Path, object]:
    """A tracking dataset (1,500 frames x 14 channels per episode, the paper's scale) and its calibration."""
    from lerobot_builders import make_lerobot_dataset, tracking_episode

    from csdw_core.config import CsdwConfig
    from csdw_core.pipeline.stages import calibrate

    ds = make_lerobot_dataset(
        root / "ds",
        [tracking_episode(1500, 14, seed=s) for s in range(episodes)],
        fps=30,
        version="v2.1",  # written directly as parquet (lerobot's v3.0 writer: ~4 s an episode)
    )
    scoring = CsdwConfig()
    out = root / "calib"
    out.mkdir()
    cal = calibrate.run(calibrate.Params(dataset=ds, scoring=scoring), out)
    return ds, Path(cal.calibration), scoring


def _score_once(runner: str, work: Path, params: list) -> tuple[dict[str, float], list[Path]]:
    """Walls (s) of one scoring flow on ``runner``, and the warm map's score files.

    The flow maps the episodes twice, into two work directories (nothing cached):
    ``cold`` (the Dask workers import the stage on their first task) and ``warm``.
    """
    from prefect import flow

    from csdw_core.pipeline import PipelineConfig
    from flows.pipeline import PrefectExecutor, make_task_runner

    cfg = PipelineConfig(profile="tiny", runner=runner, max_workers=2)

    @flow(name=f"bench-score-{runner}", task_runner=make_task_runner(cfg))
    def mapped() -> tuple[dict[str, float], list[str]]:
        walls = {}
        for kind in ("cold", "warm"):
            t0 = time.perf_counter()
            results = PrefectExecutor().map("score", str(work / kind), "bench", params)
            walls[f"{kind} map"] = time.perf_counter() - t0
        return walls, [str(r.scores) for r in results]

    t0 = time.perf_counter()
    walls, files = mapped()
    walls["flow"] = time.perf_counter() - t0
    return walls, [Path(f) for f in files]


def scoring(episodes: int, reps: int) -> dict:
    import pandas as pd

    from csdw_core.pipeline.stages import score
    from flows.services import local_api, local_api_down

    with tempfile.TemporaryDirectory(prefix="csdw-bench-dist-") as tmp:
        root = Path(tmp)
        ds, cal, scoring_cfg = _dataset(root, episodes)
        params = [
            score.Params(
                dataset=ds,
                calibration=cal,
                scoring=scoring_cfg,
                episodes=tuple(range(i, i + CHUNK)),
            )
            for i in range(0, episodes, CHUNK)
        ]
        api_state = root / "prefect-api"
        saved = {k: os.environ.get(k) for k in ("PREFECT_API_URL", "PREFECT_API_AUTH_STRING")}
        try:
            os.environ.update(local_api(api_state, timeout=180))
            walls: dict[str, dict[str, list[float]]] = {"thread": {}, "dask": {}}
            frames: dict[str, pd.DataFrame] = {}
            for rep in range(reps):
                for runner in ("thread", "dask"):
                    got, files = _score_once(runner, root / f"{runner}-{rep}", params)
                    for k, v in got.items():
                        walls[runner].setdefault(k, []).append(v)
                    frames[runner] = pd.concat(
                        [pd.read_parquet(f) for f in files], ignore_index=True
                    )
        finally:
            local_api_down(api_state)
            for k, v in saved.items():
                if v is None:
                    os.environ.pop(k, None)
                else:
                    os.environ[k] = v
    med = {r: {k: statistics.median(v) for k, v in w.items()} for r, w in walls.items()}
    return {
        "episodes": episodes,
        "task_runs": len(params),
        "repetitions": reps,
        "median_s": {r: {k: round(v, 2) for k, v in m.items()} for r, m in med.items()},
        "ratio_dask_over_thread": {
            k: round(med["dask"][k] / med["thread"][k], 3) for k in med["thread"]
        },
        "all_s": {r: {k: [round(x, 2) for x in v] for k, v in w.items()} for r, w in walls.items()},
        "identical_scores": bool(frames["thread"].equals(frames["dask"])),
        "frames_scored": len(frames["thread"]),
    }


# ----------------------------------------------------------------- training
def training(steps: int, reps: int) -> dict:
    import torch

    from benchmarks.bench_training import _training_set
    from csdw_core.policy.configuration import TrainConfig
    from csdw_core.policy.distributed import run_local, train_data_parallel

    ts = _training_set("csdw")
    cfg = TrainConfig(steps=steps, batch_size=64, num_threads=1)
    rates: dict[str, list[float]] = {"1 process x 1 thread": [], "1 process x 2 threads": []}
    rates["2 gloo processes x 1 thread"] = []
    old = torch.get_num_threads()
    with tempfile.TemporaryDirectory(prefix="csdw-bench-ddp-") as tmp:
        for rep in range(reps):
            for threads in (1, 2):
                one = train_data_parallel(ts, cfg.model_copy(update={"num_threads": threads}))
                rates[f"1 process x {threads} thread{'s' if threads > 1 else ''}"].append(
                    one.samples_per_s
                )
            _, _, two = run_local(ts, cfg, world=2, workdir=Path(tmp) / f"ddp-{rep}")
            rates["2 gloo processes x 1 thread"].append(two)
    torch.set_num_threads(old)
    med = {k: statistics.median(v) for k, v in rates.items()}
    return {
        "global_batch": cfg.batch_size,
        "steps": steps,
        "repetitions": reps,
        "samples_per_s": {k: round(v) for k, v in med.items()},
        "all_samples_per_s": {k: [round(x) for x in v] for k, v in rates.items()},
        "ratio_2proc_over_1proc_1thread": round(
            med["2 gloo processes x 1 thread"] / med["1 process x 1 thread"], 3
        ),
        "ratio_2proc_over_1proc_2threads": round(
            med["2 gloo processes x 1 thread"] / med["1 process x 2 threads"], 3
        ),
    }


def main(quick: bool = False) -> dict:
    import signal

    # `timeout` or a kill sends SIGTERM: exit through the `finally` that stops the server
    signal.signal(signal.SIGTERM, lambda *_: sys.exit(143))
    load = [round(x, 2) for x in os.getloadavg()]
    out = {
        "load_avg_before": load,
        "scoring": scoring(40 if quick else 200, 1 if quick else 2),
        "training": training(50 if quick else 300, 1 if quick else 3),
    }
    out["load_avg_after"] = [round(x, 2) for x in os.getloadavg()]
    return out


if __name__ == "__main__":
    print(json.dumps(main(quick="--quick" in sys.argv), indent=2))
