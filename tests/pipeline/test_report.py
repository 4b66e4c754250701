"""Table 1 layout, Wilson intervals and weight localisation (csdw_core.report)."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest
from PIL import Image

from csdw_core.report import (
    PAPER_TABLE1,
    auroc,
    plot_gains,
    pool_trials,
    table1_frame,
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
    rows = []
    rng = np.random.default_rng(0)
    for setting, p_final in {"state": 0.2, "command": 0.6, "hybrid": 0.6, "csdw": 0.9}.items():
        for seed in (0, 1):
            for trial in range(10):
                rows.append(
                    {
                        "task": "cable_insertion",
                        "setting": setting,
                        "seed": seed,
                        "trial": trial,
                        "alignment": True,
                        "full_insertion": bool(rng.random() < p_final),
                    }
                )
    return pd.DataFrame(rows)


def test_table_pools_seeds_and_shows_paper_numbers(tmp_path):
    trials = _trials()
    cells = pool_trials(trials)
    cell = cells[("cable_insertion", "csdw", "full_insertion")]
    assert cell.trials == 20
    assert cell.successes == int(trials[(trials.setting == "csdw")]["full_insertion"].sum())
    df = table1_frame(cells, ["cable_insertion"])
    assert set(df.setting) == {"state", "command", "hybrid", "csdw"}
    md = table1_markdown(df, ["cable_insertion"])
    assert "Cable insertion (20): Full insertion" in md
    # The paper's published figure for State full insertion stands in the paper table.
    assert f"{PAPER_TABLE1['state']['cable_insertion'][1]:.1f}%" in md
    png = plot_gains(df, ["cable_insertion"], tmp_path / "gains.png")
    with Image.open(png) as im:
        assert im.size[0] > 500
