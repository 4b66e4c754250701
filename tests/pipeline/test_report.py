"""Table 1 layout, hierarchical intervals, paired tests and weight localisation (csdw_core.report)."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest
from PIL import Image

from csdw_core.report import (
    PAPER_TABLE1,
    auroc,
    cell_table,
    overlap_table,
    paired_table,
    plot_gains,
    plot_seed_rates,
    table1_markdown,
    weight_localisation,
)


def test_auroc_perfect_inverse_and_ties():
    pos = np.array([0, 0, 1, 1], dtype=bool)
    assert auroc(np.array([0.1, 0.2, 0.8, 0.9]), pos) == 1.0
    assert auroc(np.array([0.9, 0.8, 0.2, 0.1]), pos) == 0.0
    assert auroc(np.ones(4), pos) == 0.5
    assert np.isnan(auroc(np.ones(3), np.zeros(3, bool)))


def test_weight_localisation_share_of_extra_weight():
    w = np.array([1.0, 1.0, 1.5, 2.0, 1.5])
    contact = np.array([0, 0, 1, 1, 0], dtype=bool)
    loc = weight_localisation(w, contact)
    assert loc["extra_weight_share_in_contact"] == pytest.approx(1.5 / 2.0)
    assert loc["contact_frame_share"] == pytest.approx(0.4)
    assert 0.5 < loc["auroc"] <= 1.0


def _trials() -> pd.DataFrame:
    """3 training seeds x 50 paired trials with a known answer on cable insertion.

    Full insertion: State never, CSDW always, Command and Hybrid identical coin flips.
    Alignment: every setting always.
    """
    rng = np.random.default_rng(0)
    coin = rng.random((3, 50)) < 0.5
    final = {"state": np.zeros((3, 50), bool), "command": coin, "hybrid": coin}
    final["csdw"] = np.ones((3, 50), bool)
    rows = []
    for setting, outcome in final.items():
        for seed in range(3):
            for trial in range(50):
                rows.append(
                    {
                        "task": "cable_insertion",
                        "setting": setting,
                        "train_seed": seed,
                        "seed": 10_000 + trial,
                        "alignment": True,
                        "full_insertion": bool(outcome[seed, trial]),
                    }
                )
    return pd.DataFrame(rows)


def test_cells_average_seeds_with_hierarchical_intervals():
    cells = cell_table(_trials(), ["cable_insertion"])
    assert set(cells.setting) == {"state", "command", "hybrid", "csdw"}
    c = cells.set_index(["setting", "stage"])
    assert c.loc[("csdw", "full_insertion"), ["rate", "ci_low", "ci_high"]].tolist() == [1, 1, 1]
    assert c.loc[("state", "full_insertion"), "ci_high"] == 0.0
    cmd = c.loc[("command", "full_insertion")]
    assert cmd.seeds == 3 and cmd.trials == 150 and len(cmd.seed_rates) == 3
    assert cmd.ci_low < cmd.rate < cmd.ci_high
    assert cmd.paper_rate == pytest.approx(PAPER_TABLE1["command"]["cable_insertion"][1] / 100)


def test_report_flags_are_computed_from_the_trials(tmp_path):
    trials = _trials()
    cells = cell_table(trials, ["cable_insertion"])
    paired = paired_table(trials, ["cable_insertion"])
    assert len(paired) == 8  # 4 comparisons x 2 stages, Holm over all 8
    by = paired.set_index(["stage", "a", "b"])
    for a, b in [("csdw", "state"), ("csdw", "command"), ("csdw", "hybrid"), ("command", "state")]:
        assert by.loc[("full_insertion", a, b), "supported"], (a, b)
        assert not by.loc[("alignment", a, b), "supported"]
        assert by.loc[("alignment", a, b), "p"] == 1.0
    assert by.loc[("full_insertion", "csdw", "state"), "diff"] == 1.0
    assert by.loc[("full_insertion", "csdw", "state"), "only_a"] == 150
    overlaps = overlap_table(cells)
    apart = overlaps[~overlaps.overlap]
    # everything apart at full insertion except Command vs Hybrid (identical outcomes)
    assert len(apart) == 5 and set(apart.stage) == {"full_insertion"}
    assert not ((apart.a == "command") & (apart.b == "hybrid")).any()
    md = table1_markdown(cells, paired, ["cable_insertion"])
    assert "Cable insertion (3x50): Full insertion" in md
    assert "Intervals that do not overlap (5 of 12 pairs)" in md
    assert "Supported differences (4 of 8)" in md
    assert (
        "Cable insertion, CSDW - State: paper +68.6 pp, ours +100.0 pp: same direction, supported"
        in md
    )
    # Command (coin flips, ~50 %) against the paper's Command row (77.1 / 60.0 %), computed.
    cmd = cells.set_index(["setting", "stage"]).loc[("command", "full_insertion")]
    assert cmd.rate < cmd.paper_rate
    verdict = "inside our interval" if cmd.ci_high >= cmd.paper_rate else "above our interval"
    assert (
        f"Cable insertion full insertion {100 * cmd.rate:.1f}% vs 60.0%: below, the paper's "
        f"rate {verdict}" in md
    )
    assert "Cable insertion alignment 100.0% vs 77.1%: at or above" in md
    # The paper's published figure for State full insertion stands in the paper table.
    assert f"{PAPER_TABLE1['state']['cable_insertion'][1]:.1f}%" in md
    for name, draw in (("gains.png", plot_gains), ("seeds.png", plot_seed_rates)):
        arg = paired if draw is plot_gains else cells
        png = draw(arg, ["cable_insertion"], tmp_path / name)
        with Image.open(png) as im:
            assert im.size[0] > 500


def test_a_single_setting_report_has_no_paired_figure(tmp_path):
    """One trained setting: cells and strip plot, no paired differences (and no crash)."""
    from csdw_core.pipeline.stages import report

    trials = _trials()
    one = trials[trials.setting == "csdw"].drop(columns=["task", "setting", "train_seed"])
    path = tmp_path / "trials.parquet"
    one[one.index < one.index[0] + 50].to_parquet(path)
    params = report.Params(
        title="one setting",
        policies=(
            report.PolicyTrials(task="cable_insertion", setting="csdw", train_seed=0, trials=path),
        ),
    )
    res = report.run(params, tmp_path / "out")
    names = {p.name for p in res.files}
    assert "seed_rates.png" in names and "gains.png" not in names
    assert "No paired" not in res.markdown and "CSDW" in res.markdown
