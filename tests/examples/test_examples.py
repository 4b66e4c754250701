"""The shipped examples/ configs run end to end on small fixtures the tests make.

The MCAP example on simulator-recorded bags (``record_episodes`` writes the MCAPs and
``topics.yaml``), the local LeRobot example on a dataset built by ``lerobot_builders``, and
the repo_id example resolved from a LeRobot cache; the report of the LeRobot run is opened
in headless Chromium.
"""

from __future__ import annotations

import json
import re
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from lerobot_builders import make_lerobot_dataset
from PIL import Image

from csdw_core.io.configs import read_mapping
from csdw_core.pipeline.config import PipelineConfig, deep_merge
from csdw_core.pipeline.driver import resolve_lerobot_root, run_direct

EXAMPLES = Path(__file__).resolve().parents[2] / "examples"
TINY = {
    "train": {
        "steps": 4,
        "batch_size": 8,
        "policy": {"chunk_size": 5, "n_action_steps": 2, "hidden_dim": 32, "num_layers": 1},
    },
}
NAMES = ["left_shoulder", "left_elbow", "left_gripper"]


def _config(example: str, tmp: Path, source: dict) -> PipelineConfig:
    data = deep_merge(read_mapping(EXAMPLES / example), TINY)
    data = deep_merge(
        data,
        {"source": source, "work_dir": str(tmp / "work"), "report_dir": str(tmp / "report")},
    )
    return PipelineConfig(**data)


def contact_episode(num_frames: int, seed: int, *, lag: int = 3, stall=(40, 60)) -> dict:
    """Commands a smooth motion; the state follows ``lag`` frames late but is blocked (holds
    still while the command moves on) during ``stall``: a contact-like segment."""
    rng = np.random.default_rng(seed)
    t = np.arange(num_frames + lag)[:, None]
    j = len(NAMES)
    u = 0.5 + 0.3 * np.sin(rng.uniform(0.03, 0.07, j) * t + rng.uniform(0, 6.28, j))
    command, state = u[lag:].copy(), u[:num_frames].copy()
    state[stall[0] : stall[1]] = state[stall[0]]
    return {"action": command, "observation.state": state + rng.normal(0, 1e-3, state.shape)}


@pytest.mark.parametrize("example", sorted(p.name for p in EXAMPLES.glob("*.yaml")))
def test_every_example_is_a_valid_config(example):
    config = PipelineConfig(**read_mapping(EXAMPLES / example))
    assert config.source.kind in ("mcap", "lerobot")
    assert config.eval_task(config.tasks()[0]) is None  # real data: offline evaluation


@pytest.mark.slow
def test_repo_id_example_resolves_from_the_lerobot_cache(tmp_path, monkeypatch):
    source = PipelineConfig(**read_mapping(EXAMPLES / "lerobot_hub.yaml")).source
    home = tmp_path / "lerobot"
    root = make_lerobot_dataset(
        home / source.repo_id,
        [contact_episode(70, 0)],
        names={"action": NAMES, "observation.state": NAMES},
    )
    monkeypatch.setenv("HF_LEROBOT_HOME", str(home))
    assert resolve_lerobot_root(source) == root


@pytest.fixture(scope="module")
def lerobot_run(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("lerobot_example")
    names = {"action": NAMES, "observation.state": NAMES}
    root = make_lerobot_dataset(
        tmp / "dataset", [contact_episode(90, seed=i) for i in range(5)], names=names
    )
    config = _config("lerobot_local.yaml", tmp, {"root": str(root)})
    return config, run_direct(config), tmp


def _nonblank(path: Path) -> bool:
    img = np.asarray(Image.open(path).convert("L"), dtype=float)
    return img.std() > 5


@pytest.mark.slow
def test_lerobot_example_report(lerobot_run):
    config, report, tmp = lerobot_run
    md = report.markdown
    assert "No rollouts were run" in md  # and yet the report is full:
    for heading in (
        "### Calibration (per channel)",
        "### Weight distribution and Hybrid fraction",
        "### Training (eq. 7 loss per setting)",
        "### Offline evaluation on held-out episodes",
    ):
        assert heading in md
    assert "calibrated on 4 episodes" in md and "Held-out episodes (never trained on): [4]" in md
    for name in NAMES:
        assert f"| {name} |" in md
    # the last episode is held out from every training run and from calibration
    work = Path(config.work_dir) / "my_so101"
    runs = sorted(work.glob("train-*"))
    assert len(runs) == 4
    for run in runs:
        meta = json.loads((run / "train_config.json").read_text())
        assert meta["train_config"]["train_episodes"] == [0, 1, 2, 3]
    calib = json.loads(next(work.glob("calibrate-*/calibration.json")).read_text())
    assert calib["episodes"] == [0, 1, 2, 3]
    # offline errors: every setting, both targets, finite where the subset has frames
    off = pd.DataFrame(report.offline)
    assert set(off.setting) == {"state", "command", "hybrid", "csdw"}
    assert set(off.target) == {"command", "state"}
    assert set(off.subset) == {"all", "high_weight", "contact"}
    has = off[off.targets > 0]
    assert np.isfinite(has[["mse", "ci_low", "ci_high"]].to_numpy()).all()
    assert (has.ci_low <= has.mse).all() and (has.mse <= has.ci_high).all()
    # the stall makes weights above 1 and Hybrid frames, all in the report
    weights = pd.read_parquet(next(work.glob("weights-*/weights.parquet")))
    frac = weights["hybrid"].mean()
    assert 0 < frac < 1 and weights["weight"].max() > 1.2
    assert f"| {100 * frac:.1f}% |" in md
    assert off[(off.subset == "contact")].targets.gt(0).all()
    for f in report.files:
        assert f.is_file() and f.parent == Path(config.report_dir)
        if f.suffix == ".png":
            assert _nonblank(f), f
    # a policy is never evaluated on an episode it trained on
    from csdw_core.errors import DatasetError
    from csdw_core.pipeline.stages import offline_eval

    trained_on = offline_eval.Params(
        run_dir=runs[0],
        dataset=next(work.glob("ingest-*/dataset")),
        labels=next(work.glob("labels-*/labels.parquet")),
        weights=next(work.glob("weights-*/weights.parquet")),
        episodes=(3, 4),
        setting="csdw",
    )
    with pytest.raises(DatasetError, match=r"held-out episodes \[3\] were used to train"):
        offline_eval.run(trained_on, tmp / "refused")
    names = {f.name for f in report.files}
    assert {
        "my_so101_weights_hist.png",
        "my_so101_weight_terms.png",
        "my_so101_training.png",
        "my_so101_offline.png",
        "my_so101_offline.csv",
        "index.html",
        "table.md",
    } <= names


@pytest.mark.slow
def test_html_report_renders_in_headless_chromium(lerobot_run):
    browser = shutil.which("chromium") or shutil.which("chromium-browser")
    if browser is None:
        pytest.skip("chromium is not installed (.ci/run installs it)")
    _, report, tmp = lerobot_run
    page = report.html
    args = [browser, "--headless", "--no-sandbox", "--disable-gpu", "--hide-scrollbars"]
    shot = tmp / "page.png"
    subprocess.run(
        [*args, f"--screenshot={shot}", "--window-size=1280,4000", page.as_uri()],
        check=True,
        capture_output=True,
        timeout=120,
    )
    dom = subprocess.run(
        [*args, "--dump-dom", page.as_uri()],
        check=True,
        capture_output=True,
        text=True,
        timeout=120,
    ).stdout
    # the DOM holds the tables' rows and an <img> per figure, each a file beside the page
    assert "<td>left_gripper</td>" in dom and "<td>CSDW</td>" in dom
    srcs = re.findall(r'<img src="([^"]+)"', dom)
    assert len(srcs) == 4
    for src in srcs:
        assert (page.parent / src).is_file()
    # the screenshot shows them: not blank, and the figures' colours are on it
    img = np.asarray(Image.open(shot).convert("RGB"), dtype=int)
    assert img.std() > 10
    red = (img[..., 0] > 180) & (img[..., 1] < 110) & (img[..., 2] < 110)
    assert red.sum() > 500  # CSDW's bars and the Hybrid frames are drawn in red
    rows = np.flatnonzero(red.any(axis=1))
    assert rows.max() - rows.min() > 1000  # in more than one figure down the page


@pytest.mark.slow
def test_mcap_example_on_recorded_bags(tmp_path):
    from csdw_core.sim.recorder import record_episodes

    bags = tmp_path / "bags"
    files = record_episodes("package_transfer", [0, 1, 2], bags, progress=False)
    assert len(files) == 3 and (bags / "topics.yaml").is_file()
    config = _config(
        "mcap_bag.yaml",
        tmp_path,
        {"paths": [str(bags / "*.mcap")], "topic_map": str(bags / "topics.yaml")},
    )
    report = run_direct(config)
    md = report.markdown
    assert "Held-out episodes (never trained on): [2]" in md
    assert "| left_gripper | yes |" in md and "### Weight distribution" in md
    off = pd.DataFrame(report.offline)
    assert len(off) == 4 * 2 * 3 and set(off.setting) == {"state", "command", "hybrid", "csdw"}
    assert np.isfinite(off[off.subset == "all"].mse).all()
    assert report.html is not None and report.html.is_file()
