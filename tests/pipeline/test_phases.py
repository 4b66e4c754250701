"""Extra weight by ground-truth phase (csdw_core.phases)."""

from __future__ import annotations

import numpy as np
import pytest
from PIL import Image

from csdw_core.constants import PHASES
from csdw_core.phases import breakdown_markdown, phase_breakdown, plot_phase_breakdown


def test_breakdown_shares_have_a_known_answer(tmp_path):
    # 10 frames: 6 free (w = 1), 2 holding (w = 1.5), 2 in contact (w = 2)
    phase = np.array([0] * 6 + [2] * 2 + [3] * 2)
    weight = np.array([1.0] * 6 + [1.5] * 2 + [2.0] * 2)
    c_r = np.array([0.0] * 6 + [0.0] * 2 + [1.0] * 2)  # C_r only in contact
    c_l = np.array([0.0] * 6 + [1.0] * 2 + [1.0] * 2)  # C_l in holding and contact
    df = phase_breakdown(weight, phase, {"C_r": c_r, "C_l": c_l}).set_index("phase")
    assert list(df.index) == list(PHASES)
    assert df.loc["free", "frame_share"] == pytest.approx(0.6)
    assert df.loc["free", "extra_weight_share"] == 0.0
    assert df.loc["holding", "extra_weight_share"] == pytest.approx(1.0 / 3.0)
    assert df.loc["constrained_contact", "extra_weight_share"] == pytest.approx(2.0 / 3.0)
    assert df.loc["constrained_contact", "C_r_share"] == 1.0
    assert df.loc["holding", "C_l_share"] == pytest.approx(0.5)
    assert df.loc["constrained_contact", "auroc"] == 1.0
    assert df.loc["grasping", "frames"] == 0 and np.isnan(df.loc["grasping", "auroc"])
    md = breakdown_markdown({"toy": df.reset_index()})
    assert "| toy | constrained_contact | 20.0% | 66.7% | 1.000 |" in md
    assert "grasping" not in md  # phases without frames are left out
    png = plot_phase_breakdown({"toy": df.reset_index()}, tmp_path / "phases.png")
    with Image.open(png) as im:
        assert im.size[0] > 400


def test_uniform_weights_have_no_extra_share():
    df = phase_breakdown(np.ones(4), np.array([0, 1, 2, 3]))
    assert df["extra_weight_share"].isna().all()
    with pytest.raises(ValueError, match="differ"):
        phase_breakdown(np.ones(3), np.zeros(4))
