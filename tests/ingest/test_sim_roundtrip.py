"""Round trip: ``csdw simulate``'s MCAP logs, ingested with its own ``topics.yaml``, equal the
simulator's ground truth within the resampling tolerance."""

from __future__ import annotations

import numpy as np
import pytest
import yaml
from ingest_helpers import FPS, read_dataset

from csdw_core.constants import ACTION, GT_PHASE, OBS_ENV_STATE, OBS_STATE

pytest.importorskip("mujoco")


def _frame_or_previous(got: np.ndarray, truth: np.ndarray, atol: float) -> np.ndarray:
    """Per frame and column: equal to the truth at the same frame or at the frame before
    (each arm's topic has its own transport delay)."""
    same = np.abs(got - truth) <= atol
    prev = np.zeros_like(same)
    prev[1:] = np.abs(got[1:] - truth[:-1]) <= atol
    return same | prev


@pytest.mark.slow
@pytest.mark.parametrize("time_source", ["header_stamp", "log_time"])
def test_simulated_logs_round_trip(tmp_path, time_source):
    from csdw_core.ingest import ingest_mcap
    from csdw_core.sim.recorder import write_mcap, write_topic_map
    from csdw_core.sim.teleop import run_demo

    logs = tmp_path / "logs"
    logs.mkdir()
    demo = run_demo("cable_insertion", 0)
    write_mcap(demo, logs / "ep0.mcap")
    map_path = write_topic_map(logs, "cable_insertion")
    if time_source != "log_time":  # the recorder's map uses log time; also check header stamps
        data = yaml.safe_load(map_path.read_text())
        data["time_source"] = time_source
        map_path = tmp_path / "topics_stamped.yaml"
        map_path.write_text(yaml.safe_dump(data))
    out = tmp_path / "ds"
    report = ingest_mcap([str(logs / "*.mcap")], map_path, out, FPS, progress=False)
    assert [e.status for e in report.episodes] == ["kept"]
    assert report.episodes[0].task and "cable" in report.episodes[0].task.lower()
    assert report.episodes[0].seed == demo.seed == 0  # recorded, so evaluation can avoid it

    d = read_dataset(out)
    u = np.stack(d[ACTION]).astype(np.float64)
    s = np.stack(d[OBS_STATE]).astype(np.float64)
    e = np.stack(d[OBS_ENV_STATE]).astype(np.float64)
    phase = np.asarray(d[GT_PHASE]).reshape(-1)
    n = len(u)
    assert demo.num_frames - 1 <= n <= demo.num_frames  # both streams present to the end
    gt_u, gt_s, gt_e = demo.commands[:n], demo.states[:n], demo.env_state[:n]
    # resampling tolerance of the 100 Hz jittered state stream: one sample period of motion
    tol_s = np.abs(np.diff(demo.state_samples, axis=0)).max()
    if time_source == "header_stamp":
        # commands are stamped at the frame they were issued: sample-and-hold is exact
        np.testing.assert_allclose(u, gt_u, rtol=0, atol=1e-6)
    else:
        # log time adds up to 1.5 ms transport delay: a command may land one frame late
        ok = _frame_or_previous(u, gt_u, 1e-6)
        assert ok.all()
        assert np.mean(np.abs(u - gt_u) <= 1e-6) > 0.8
    assert np.abs(s - gt_s).max() <= tol_s
    assert np.abs(e - gt_e).max() <= 1e-3
    assert _frame_or_previous(phase[:, None], demo.phases[:n, None].astype(float), 0).all()
