"""The refusal corpus of issue 11: malformed inputs through the real ``csdw`` console script.

Every case builds its inputs in its own ``tmp_path`` and points ``--out`` into
``tmp_path/o``; the test then checks: the exit code (2), no traceback, a message
naming the file or field, and ``o/`` byte-identical before and after (nothing
written at or beside ``--out``, an existing ``--out`` untouched). Cases whose fix
belongs to another item of the issue name that item (``fix``); all of them have landed.
"""

from __future__ import annotations

import json
import shutil
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path

import pyarrow as pa
import pyarrow.parquet as pq
import pytest
from lerobot_builders import make_lerobot_dataset
from refusal_support import Base, csdw, episodes, tree


@dataclass
class Case:
    id: str
    item: int
    build: Callable[[Path, Base], tuple[list, list[str]]]
    """``(workspace, base) -> (argv, needles)``: one needle must appear in the output."""
    fix: str | None = None
    """The item that fixes it when that is another engineer's (a strict xfail until then)."""
    slow: bool = False
    no_hint: bool = False
    """The message must not invite ``--overwrite``."""
    v30: bool = False
    marks: list = field(default_factory=list)


CASES: list[Case] = []


def case(item: int, *, fix: str | None = None, slow=False, no_hint=False, v30=False):
    def wrap(fn):
        CASES.append(Case(fn.__name__, item, fn, fix, slow, no_hint, v30))
        return fn

    return wrap


def _copy_ds(base: Base, dst: Path) -> Path:
    shutil.copytree(base.ds, dst)
    return dst


def _info_edit(ds: Path, edit: Callable[[dict], None]) -> Path:
    info_path = ds / "meta" / "info.json"
    info = json.loads(info_path.read_text())
    edit(info)
    info_path.write_text(json.dumps(info))
    return info_path


def _calib_edit(ws: Path, base: Base, edit: Callable[[dict], None]) -> Path:
    data = json.loads(base.calibration.read_text())
    edit(data)
    p = ws / "bad_calibration.json"
    p.write_text(json.dumps(data))
    return p


def _train(base: Base, out, *extra, weights=None, ds=None, setting="csdw"):
    return [
        "train", ds or base.ds, "--weights", weights or base.weights, "--setting", setting,
        "--out", out, "--config", base.train_cfg, "--steps", "2", *extra,
    ]  # fmt: skip


def _copy_run(base: Base, ws: Path) -> Path:
    return Path(shutil.copytree(base.run, ws / "o" / "run", symlinks=True))


# ------------------------------------------------------------ item 1: --overwrite owns only csdw outputs


@case(1, no_hint=True)
def train_overwrite_on_a_dataset(ws, base):
    ds = _copy_ds(base, ws / "o" / "ds")
    return _train(base, ds, "--calibration", base.calibration, "--overwrite"), [
        "not a csdw training run"
    ]


@case(1, no_hint=True)
def train_into_a_dataset_writes_no_labels(ws, base):
    ds = _copy_ds(base, ws / "o" / "ds")
    return _train(base, ds, "--calibration", base.calibration), [str(ds)]


@case(1, no_hint=True)
def train_overwrite_on_a_foreign_dir(ws, base):
    d = ws / "o" / "mine"
    d.mkdir()
    (d / "notes.txt").write_text("my notes")
    return _train(base, d, "--labels", base.labels, "--overwrite"), ["not a csdw training run"]


@case(1)
def train_out_is_a_regular_file(ws, base):
    f = ws / "o" / "run.txt"
    f.write_text("x")
    return _train(base, f, "--labels", base.labels), ["not a directory"]


@case(1, no_hint=True)
def score_overwrite_a_dataset_file(ws, base):
    ds = _copy_ds(base, ws / "o" / "ds")
    target = ds / "meta" / "info.json"
    argv = ["score", ds, "--calibration", base.calibration, "--out", target, "--overwrite"]
    return argv, ["info.json"]


@case(1, no_hint=True)
def score_overwrite_a_foreign_parquet(ws, base):
    target = ws / "o" / "theirs.parquet"
    pq.write_table(pa.table({"a": [1, 2, 3]}), target)
    argv = ["score", base.ds, "--calibration", base.calibration, "--out", target, "--overwrite"]
    return argv, ["theirs.parquet"]


@case(1)
def calibrate_overwrite_a_directory(ws, base):
    d = ws / "o" / "calib_dir"
    d.mkdir()
    (d / "keep.txt").write_text("keep")
    return ["calibrate", base.ds, "--out", d, "--overwrite"], ["is a directory"]


@case(1)
def score_existing_output_without_overwrite(ws, base):
    target = ws / "o" / "weights.parquet"
    shutil.copy(base.weights, target)
    return ["score", base.ds, "--calibration", base.calibration, "--out", target], ["--overwrite"]


@case(1, no_hint=True)
def ingest_lerobot_overwrite_a_foreign_dir(ws, base):
    d = ws / "o" / "mine"
    d.mkdir()
    (d / "notes.txt").write_text("my notes")
    return ["ingest", "lerobot", base.ds, "--out", d, "--overwrite"], [str(d)]


@case(1)
def plot_episode_overwrite_a_directory(ws, base):
    d = ws / "o" / "fig"
    d.mkdir()
    argv = ["plot-episode", base.ds, "--weights", base.weights, "--episode", "0", "--out", d]
    return [*argv, "--overwrite"], ["is a directory"]


# ------------------------------------------------------------ item 2: the resume key


@case(2, slow=True)
def resume_with_other_weights(ws, base):
    run = _copy_run(base, ws)
    cfg = ws / "gamma.yaml"
    cfg.write_text("gamma: 2.0\n")
    other = ws / "weights2.parquet"
    assert (
        csdw(
            "score", base.ds, "--calibration", base.calibration, "--out", other, "--config", cfg
        ).returncode
        == 0
    )
    return _train(base, run, "--calibration", base.calibration, weights=other), ["weights ("]


@case(2, slow=True)
def resume_with_other_calibration(ws, base):
    run = _copy_run(base, ws)
    other = _calib_edit(ws, base, lambda d: d["channels"][0].update(hi_command=0.95))
    return _train(base, run, "--calibration", other), ["calibration ("]


@case(2, slow=True)
def resume_with_other_setting(ws, base):
    run = _copy_run(base, ws)
    return _train(base, run, "--calibration", base.calibration, setting="state"), ["setting ("]


@case(2, slow=True)
def resume_with_other_config(ws, base):
    run = _copy_run(base, ws)
    cfg = ws / "lr.yaml"
    cfg.write_text(base.train_cfg.read_text() + "lr: 0.01\n")
    argv = _train(base, run, "--calibration", base.calibration)
    argv[argv.index("--config") + 1] = cfg
    return argv, ["config.lr"]


@case(2, slow=True)
def resume_with_given_labels_instead_of_built(ws, base):
    run = _copy_run(base, ws)
    other = ws / "labels.parquet"
    shutil.copy(base.labels, other)
    return _train(base, run, "--labels", other), ["labels (", "calibration ("]


@case(2, slow=True)
def resume_on_another_dataset(ws, base):
    run = _copy_run(base, ws)
    ds = _copy_ds(base, ws / "ds2")
    f = ds / "meta" / "tasks.jsonl"
    f.write_text(f.read_text().replace("test task", "another task"))
    return _train(base, run, "--calibration", base.calibration, ds=ds), ["dataset ("]


@case(2, no_hint=True)
def stale_labels_of_a_failed_run_are_not_reused(ws, base):
    d = ws / "o" / "run"
    d.mkdir()
    shutil.copy(base.labels, d / "labels.parquet")  # what the old `csdw train` left on failure
    return _train(base, d, "--calibration", base.calibration), ["not a csdw training run"]


# ------------------------------------------------------------ item 5: calibration values


def _score_with(ws, base, edit):
    p = _calib_edit(ws, base, edit)
    return ["score", base.ds, "--calibration", p, "--out", ws / "o" / "w.parquet"]


@case(5, fix="item 5")
def calibration_equal_command_range(ws, base):
    def edit(d):
        d["channels"][0]["hi_command"] = d["channels"][0]["lo_command"]

    return _score_with(ws, base, edit), ["hi_command", "lo_command"]


@case(5, fix="item 5")
def calibration_nan_lo_command(ws, base):
    return _score_with(ws, base, lambda d: d["channels"][0].update(lo_command=float("nan"))), [
        "lo_command"
    ]


@case(5, fix="item 5")
def calibration_infinite_hi_state(ws, base):
    return _score_with(ws, base, lambda d: d["channels"][1].update(hi_state=float("inf"))), [
        "hi_state"
    ]


@case(5, fix="item 5")
def calibration_huge_k_bar(ws, base):
    return _score_with(ws, base, lambda d: d.update(k_bar=100000)), ["k_bar"]


@case(5, fix="item 5")
def calibration_response_longer_than_episodes(ws, base):
    return _score_with(ws, base, lambda d: d["channels"][0].update(response_frames=5000)), [
        "response_frames"
    ]


@case(5, fix="item 5")
def calibration_fps_of_another_dataset(ws, base):
    return _score_with(ws, base, lambda d: d.update(fps=1000.0)), ["fps"]


@case(5)
def calibration_missing_channel(ws, base):
    return _score_with(ws, base, lambda d: d["channels"].pop()), ["channel"]


@case(5)
def calibration_not_json(ws, base):
    p = ws / "c.json"
    p.write_text("{not json")
    return ["score", base.ds, "--calibration", p, "--out", ws / "o" / "w.parquet"], ["c.json"]


@case(5)
def calibration_missing(ws, base):
    p = ws / "absent.json"
    return ["score", base.ds, "--calibration", p, "--out", ws / "o" / "w.parquet"], ["absent.json"]


# ------------------------------------------------------------ item 7: too-short episodes


def _short_ds(ws, frames):
    eps = episodes(num=3, frames=frames)
    return make_lerobot_dataset(ws / f"short{frames}", eps, fps=30, version="v2.1")


@case(7, fix="item 7")
def calibrate_only_two_frame_episodes(ws, base):
    return ["calibrate", _short_ds(ws, 2), "--out", ws / "o" / "c.json"], ["episode"]


@case(7)
def calibrate_only_one_frame_episodes(ws, base):
    return ["calibrate", _short_ds(ws, 1), "--out", ws / "o" / "c.json"], ["episode"]


# ------------------------------------------------------------ item 8: usage errors


@case(8)
def usage_unknown_option(ws, base):
    return ["score", base.ds, "--fps", "abc", "--out", ws / "o" / "w.parquet"], ["--fps"]


@case(8)
def usage_missing_out(ws, base):
    return ["calibrate", base.ds], ["--out"]


@case(8)
def usage_unknown_command(ws, base):
    return ["calibrat", base.ds, "--out", ws / "o" / "c.json"], ["calibrat"]


@case(8)
def usage_missing_argument(ws, base):
    return ["calibrate", "--out", ws / "o" / "c.json"], ["dataset_root"]


@case(8)
def usage_episode_not_an_int(ws, base):
    argv = ["plot-episode", base.ds, "--weights", base.weights, "--episode", "abc"]
    return [*argv, "--out", ws / "o" / "p.png"], ["--episode"]


@case(8)
def usage_trials_not_an_int(ws, base):
    argv = ["evaluate", base.run, "--task", "cable_insertion", "--trials", "abc"]
    return argv, ["--trials"]


@case(8)
def usage_steps_not_an_int(ws, base):
    argv = _train(base, ws / "o" / "run", "--labels", base.labels)
    argv[argv.index("--steps") + 1] = "abc"
    return argv, ["--steps"]


@case(8)
def usage_ingest_fps_not_an_int(ws, base):
    argv = ["ingest", "mcap", ws / "x.mcap", "--map", ws / "m.yaml", "--out", ws / "o" / "ds"]
    return [*argv, "--fps", "abc"], ["--fps"]


@case(8)
def usage_option_without_value(ws, base):
    return ["score", base.ds, "--out", ws / "o" / "w.parquet", "--calibration"], ["--calibration"]


@case(8)
def usage_bad_setting(ws, base):
    return _train(base, ws / "o" / "run", "--labels", base.labels, setting="bogus"), ["setting"]


# ------------------------------------------------------------ item 9: OS errors (no namespace needed)


def _file_parent(ws: Path) -> Path:
    f = ws / "o" / "afile"
    f.write_text("a regular file")
    return f


@case(9)
def score_out_below_a_regular_file(ws, base):
    out = _file_parent(ws) / "weights.parquet"
    return ["score", base.ds, "--calibration", base.calibration, "--out", out], ["afile"]


@case(9)
def calibrate_out_deep_below_a_regular_file(ws, base):
    out = _file_parent(ws) / "x" / "calibration.json"
    return ["calibrate", base.ds, "--out", out], ["afile"]


@case(9)
def train_out_below_a_regular_file(ws, base):
    out = _file_parent(ws) / "run"
    return _train(base, out, "--labels", base.labels), ["afile"]


@case(9)
def ingest_out_below_a_regular_file(ws, base):
    out = _file_parent(ws) / "ds"
    return ["ingest", "lerobot", base.ds, "--out", out], ["afile"]


@case(9)
def plot_out_below_a_regular_file(ws, base):
    out = _file_parent(ws) / "p.png"
    argv = ["plot-episode", base.ds, "--weights", base.weights, "--episode", "0", "--out", out]
    return argv, ["afile"]


@case(9)
def score_overwrite_onto_a_directory(ws, base):
    d = ws / "o" / "weights_dir"
    d.mkdir()
    (d / "keep.txt").write_text("keep")
    argv = ["score", base.ds, "--calibration", base.calibration, "--out", d, "--overwrite"]
    return argv, ["is a directory"]


@case(9)
def score_onto_a_directory(ws, base):
    d = ws / "o" / "weights_dir"
    d.mkdir()
    return ["score", base.ds, "--calibration", base.calibration, "--out", d], ["weights_dir"]


# ------------------------------------------------------------ item 9: malformed metadata


def _meta_case(ws, base, edit, command):
    ds = _copy_ds(base, ws / "ds")
    _info_edit(ds, edit)
    if command == "calibrate":
        return ["calibrate", ds, "--out", ws / "o" / "c.json"]
    return ["ingest", "lerobot", ds, "--out", ws / "o" / "ds"]


ALREADY_REFUSED = {"calibrate_v21_fps_zero"}
"""Metadata cases refused cleanly before the fix of item 9 (kept as regressions)."""


def _metadata_cases():
    edits = {
        "chunks_size_zero": (lambda i: i.update(chunks_size=0), ["chunks_size"]),
        "fps_not_a_number": (lambda i: i.update(fps="abc"), ["fps"]),
        "fps_zero": (lambda i: i.update(fps=0), ["fps"]),
        "features_as_list": (lambda i: i.update(features=list(i["features"])), ["features"]),
        "unknown_data_path_placeholder": (
            lambda i: i.update(data_path="data/{episode_chunk:03d}/{no_such_key}.parquet"),
            ["data_path"],
        ),
    }
    for command in ("calibrate", "ingest"):
        for name, (edit, needles) in edits.items():

            def build(ws, base, edit=edit, command=command, needles=needles):
                return _meta_case(ws, base, edit, command), needles

            build.__name__ = f"{command}_v21_{name}"
            already = build.__name__ in ALREADY_REFUSED
            case(9, fix=None if already else "item 9 (metadata)")(build)


_metadata_cases()


@case(9)
def ingest_mcap_fps_zero(ws, base):
    (ws / "x.mcap").write_bytes(b"")
    (ws / "m.yaml").write_text("{}\n")
    argv = ["ingest", "mcap", ws / "x.mcap", "--map", ws / "m.yaml", "--out", ws / "o" / "ds"]
    return [*argv, "--fps", "0"], ["fps"]


def _v30_meta(ws, v30: Path, edit, command):
    ds = Path(shutil.copytree(v30, ws / "ds30"))
    _info_edit(ds, edit)
    if command == "calibrate":
        return ["calibrate", ds, "--out", ws / "o" / "c.json"]
    return ["ingest", "lerobot", ds, "--out", ws / "o" / "ds"]


# ------------------------------------------------------------ item 10: containment


def _outside(info):
    info["data_path"] = (
        "../../outside/chunk-{episode_chunk:03d}/episode_{episode_index:06d}.parquet"
    )


@case(10, fix="item 10")
def calibrate_v21_data_path_outside_root(ws, base):
    ds = _copy_ds(base, ws / "a" / "b" / "ds")
    shutil.copytree(ds / "data", ws / "a" / "outside")
    _info_edit(ds, _outside)
    return ["calibrate", ds, "--out", ws / "o" / "c.json"], ["data_path"]


@case(10, fix="item 10")
def ingest_v21_data_path_outside_root(ws, base):
    ds = _copy_ds(base, ws / "a" / "b" / "ds")
    shutil.copytree(ds / "data", ws / "a" / "outside")
    _info_edit(ds, _outside)
    return ["ingest", "lerobot", ds, "--out", ws / "o" / "ds"], ["data_path"]


# ------------------------------------------------------------ the runner


def _params():
    out = []
    for c in CASES:
        marks = []
        if c.slow:
            marks.append(pytest.mark.slow)
        out.append(pytest.param(c, id=f"item{c.item}-{c.id}", marks=marks))
    return out


def check_result(r, before, after, needles, *, no_hint=False, code=2) -> str:
    text = r.stdout + r.stderr
    assert r.returncode == code, text
    assert "Traceback" not in text, text
    flat = " ".join(text.split())  # rich wraps long messages
    assert any(n in flat or n in text for n in needles), (needles, text)
    if no_hint:
        assert "pass --overwrite" not in flat, text
    assert after == before, "something was written at or beside --out"
    return text


def run_case(ws: Path, argv: list):
    before = tree(ws / "o")
    r = csdw(*argv)
    return r, before, tree(ws / "o")


@pytest.fixture(scope="session")
def corpus_runs(request, base, tmp_path_factory):
    """Every selected case, built and run up front by 3 threads (the cases are independent
    processes; this keeps the corpus's wall time down on a shared machine)."""
    selected = [
        item.callspec.params["c"]
        for item in request.session.items
        if getattr(item, "originalname", None) == "test_refusal"
    ]
    root = tmp_path_factory.mktemp("corpus")

    def one(c: Case):
        ws = root / c.id
        (ws / "o").mkdir(parents=True)
        argv, needles = c.build(ws, base)
        return (*run_case(ws, argv), needles)

    pool = ThreadPoolExecutor(max_workers=3)
    futures = {c.id: pool.submit(one, c) for c in selected}
    pool.shutdown(wait=False)
    return futures


@pytest.mark.parametrize("c", _params())
def test_refusal(c: Case, corpus_runs):
    r, before, after, needles = corpus_runs[c.id].result(timeout=600)
    check_result(r, before, after, needles, no_hint=c.no_hint)


def _outside30(info):
    info["data_path"] = "../outside/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"


V30_CASES = {
    "calibrate_chunks_size_zero": (lambda i: i.update(chunks_size=0), "calibrate", ["chunks_size"], None),
    "ingest_features_as_list": (lambda i: i.update(features=list(i["features"])), "ingest", ["features"], "item 9 (metadata)"),
    "calibrate_data_path_outside_root": (_outside30, "calibrate", ["data_path"], "item 10"),
    "ingest_data_path_outside_root": (_outside30, "ingest", ["data_path"], "item 10"),
}  # fmt: skip


@pytest.mark.slow
@pytest.mark.parametrize(
    "name",
    [
        pytest.param(
            n,
            marks=[],
        )
        for n, v in V30_CASES.items()
    ],
)
def test_refusal_v30(name, tmp_path, v30):
    edit, command, needles, _ = V30_CASES[name]
    (tmp_path / "o").mkdir()
    shutil.copytree(v30 / "data", tmp_path / "outside")
    argv = _v30_meta(tmp_path, v30, edit, command)
    check_result(*run_case(tmp_path, argv), needles)


def test_corpus_size():
    """The acceptance asks for at least 60 malformed inputs (here and in the other files)."""
    from test_os_faults import OS_CASES
    from test_pipeline_inputs import PIPELINE_CASES

    total = len(CASES) + len(V30_CASES) + len(OS_CASES) + len(PIPELINE_CASES)
    assert total >= 60, total
    assert {c.item for c in CASES} | {9} >= {1, 2, 5, 7, 8, 9, 10}
