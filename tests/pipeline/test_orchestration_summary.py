"""The orchestration benchmark's summary of repeated invocations (``--repeat``)."""

from benchmarks.bench_orchestration import repeat_summary


def _run(flow_s: float, same: bool = True) -> dict:
    return {
        "wall_s": {"direct-pool": 50.0, "flow": flow_s},
        "ratio flow / direct-pool (the orchestration alone)": round(flow_s / 50.0, 3),
        "identical trial outcomes flow / direct-pool": same,
    }


def test_each_ratio_gets_its_median_and_range_over_the_runs():
    s = repeat_summary([_run(60.0), _run(55.0), _run(70.0)])
    r = s["ratio flow / direct-pool (the orchestration alone)"]
    assert s["runs"] == 3
    assert r == {"median": 1.2, "min": 1.1, "max": 1.4, "per run": [1.2, 1.1, 1.4]}
    assert s["identical trial outcomes in every run"] is True
    assert s["wall_s per run"][2] == {"direct-pool": 50.0, "flow": 70.0}


def test_one_run_with_other_outcomes_fails_the_outcome_check():
    s = repeat_summary([_run(60.0), _run(55.0, same=False)])
    assert s["identical trial outcomes in every run"] is False


def test_the_flows_overhead_splits_into_fixed_costs_and_costs_with_the_stages():
    from benchmarks.bench_orchestration import overhead_parts

    base = {"imports": 3.0, "interpreter teardown": 1.5, "stage bodies": 40.0}
    flow = {
        "imports": 5.0,
        "interpreter teardown": 2.5,
        "flow start-up (flow runs, task runner, stage pool)": 1.0,
        "stage bodies": 44.0,
        "not in the sum: mlflow hooks on the background thread (overlap the stages)": 7.0,
    }
    out = overhead_parts({"flow": flow, "direct-pool": base}, 50.0)
    assert out["flow over direct-pool (s)"] == {"fixed": 4.0, "with the stages": 4.0}
    assert out["flow over direct-pool by part (s)"]["stage bodies"] == 4.0
    assert out["ratio flow's fixed costs over direct-pool / direct-pool wall"] == 0.08
