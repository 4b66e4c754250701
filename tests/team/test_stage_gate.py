"""``CSDW_STAGE_GATE`` holds one stage's first task run until the test opens the gate."""

from __future__ import annotations

import os
import threading


def test_gate_holds_the_first_run_of_its_stage_until_go(tmp_path, monkeypatch):
    from flows.pipeline import STAGE_GATE_ENV, stage_gate

    gate = tmp_path / "gate"
    gate.mkdir()
    monkeypatch.setenv(STAGE_GATE_ENV, f"train:{gate}")
    held = threading.Thread(target=stage_gate, args=("train", "train t csdw seed 0"))
    held.start()
    for _ in range(100):
        if (gate / "attempts").exists():
            break
        held.join(0.05)
    assert (gate / "attempts").read_text().split() == [str(os.getpid())]
    assert (gate / "claimed").read_text() == "train t csdw seed 0"
    # other stages and other runs of the gated stage pass straight through
    stage_gate("evaluate", "evaluate t csdw seed 0")
    stage_gate("train", "train t command seed 0")
    assert held.is_alive()
    # a rerun of the held label (after its worker was killed) registers a second attempt
    rerun = threading.Thread(target=stage_gate, args=("train", "train t csdw seed 0"))
    rerun.start()
    for _ in range(100):
        if len((gate / "attempts").read_text().split()) == 2:
            break
        rerun.join(0.05)
    assert len((gate / "attempts").read_text().split()) == 2
    (gate / "go").touch()
    held.join(5)
    rerun.join(5)
    assert not held.is_alive() and not rerun.is_alive()


def test_no_gate_without_the_variable_or_with_a_malformed_one(monkeypatch):
    from flows.pipeline import STAGE_GATE_ENV, stage_gate

    for value in (None, "", "train"):  # unset, empty, no directory part
        if value is None:
            monkeypatch.delenv(STAGE_GATE_ENV, raising=False)
        else:
            monkeypatch.setenv(STAGE_GATE_ENV, value)
        t = threading.Thread(target=stage_gate, args=("train", "train t csdw seed 0"))
        t.start()
        t.join(5)
        assert not t.is_alive(), f"{STAGE_GATE_ENV}={value!r} held the stage"
