"""Issue 11 items 3 and 6: pipeline configs and shared work directories (the lead's items).

``PipelineConfig`` has no ``csdw`` command (``python -m flows.run`` would start a
whole pipeline on an accepted config), so these cases call the config loader
in-process and expect a :class:`~csdw_core.errors.CsdwError` naming the field.
"""

from __future__ import annotations

import threading
import time

import pytest

from csdw_core.errors import CsdwError

_MCAP = {"kind": "mcap", "paths": ["x.mcap"], "topic_map": "topics.yaml"}
PIPELINE_CASES = {
    "unknown_profile": ({"profile": "no_such_profile"}, "profile"),
    "unknown_scoring_key": ({"scoring": {"gamma_typo": 1.0}}, "gamma_typo"),
    "unknown_train_key": ({"train": {"lrr": 0.1}}, "lrr"),
    "negative_gamma": ({"scoring": {"gamma": -1}}, "gamma"),
    "negative_lr": ({"train": {"lr": -1}}, "lr"),
    "mcap_source_fps_zero": ({"source": {**_MCAP, "fps": 0}}, "fps"),
    "source_name_escapes_work_dir": ({"source": {**_MCAP, "name": "../escape"}}, "name"),
}
REGRESSIONS = {"negative_steps": ({"train": {"steps": -1}}, "steps")}
"""Already refused before the fix; kept so they stay refused."""


@pytest.mark.parametrize("name", list(PIPELINE_CASES) + list(REGRESSIONS))
def test_pipeline_config_is_refused_when_built(name):
    from csdw_core.pipeline import load_pipeline_config

    data, field = {**PIPELINE_CASES, **REGRESSIONS}[name]
    with pytest.raises(CsdwError) as err:
        load_pipeline_config(None, **{"profile": "tiny", **data} if "profile" not in data else data)
    assert field in str(err.value)


def test_two_runs_sharing_a_stage_dir_do_not_clash(tmp_path):
    """The second run waits for or reuses the first's stage; it never deletes its staging."""
    from csdw_core.pipeline.stages.base import StageResult
    from csdw_core.pipeline.store import run_stage

    class Who(StageResult):
        who: str

    out = tmp_path / "work" / "stage-x"
    started = threading.Event()
    errors: list[BaseException] = []

    def body_a(tmp):
        (tmp / "a.txt").write_text("a")
        started.set()
        time.sleep(1.0)
        assert (tmp / "a.txt").read_text() == "a", "another run removed this run's staging"
        return Who(who="a")

    def body_b(tmp):
        (tmp / "b.txt").write_text("b")
        return Who(who="b")

    def run(body):
        try:
            run_stage(out, body, Who)
        except BaseException as exc:  # collected and re-raised below
            errors.append(exc)

    ta = threading.Thread(target=run, args=(body_a,))
    ta.start()
    started.wait(10)
    tb = threading.Thread(target=run, args=(body_b,))
    tb.start()
    ta.join(30)
    tb.join(30)
    assert not errors, errors
    files = sorted(p.name for p in out.iterdir() if not p.name.startswith("_"))
    assert files in (["a.txt"], ["b.txt"]), files
