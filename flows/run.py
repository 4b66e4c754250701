"""Run the pipeline flow once, in this process (``make run``, ``make reproduce-table1``).

With no ``PREFECT_API_URL`` Prefect starts a temporary local API for the run
(``--api local``: a local server in its own process, started once and reused); with
no ``MLFLOW_TRACKING_URI`` MLflow writes ``mlruns/mlflow.db`` and ``mlruns/artifacts``.

    python -m flows.run --profile small
    python -m flows.run --profile quick --report-dir reports --set train.steps=500
    python -m flows.run --config my_pipeline.yaml
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import shutil
import sys
import time
from pathlib import Path

from csdw_core.errors import CsdwError
from csdw_core.pipeline import PROFILES, deep_merge, load_pipeline_config


def _override(spec: str) -> dict:
    key, sep, value = spec.partition("=")
    if not sep:
        raise SystemExit(f"--set expects KEY=VALUE, got {spec!r}")
    try:
        parsed = json.loads(value)
    except json.JSONDecodeError:
        parsed = value
    out: dict = {}
    cur = out
    parts = key.split(".")
    for p in parts[:-1]:
        cur = cur.setdefault(p, {})
    cur[parts[-1]] = parsed
    return out


SMOKE_PROFILES = ("tiny", "small")
"""Profiles that exercise every stage but are too small to measure supervision."""


def _prefect_logs_to_file(path: Path) -> Path:
    """Send Prefect's console logging to ``path`` (set before Prefect is imported).

    Prefect's own logging config with its console handler replaced by a file, so
    the terminal shows one progress display instead of a line per task run.
    """
    import importlib.util

    import yaml

    if "prefect" in sys.modules:
        return path
    spec = importlib.util.find_spec("prefect")
    default = Path(next(iter(spec.submodule_search_locations))) / "logging" / "logging.yml"
    settings = yaml.safe_load(default.read_text())
    path.parent.mkdir(parents=True, exist_ok=True)
    settings["handlers"]["console"] = {
        "level": 0,
        "class": "logging.FileHandler",
        "formatter": "standard",
        "filename": str(path.resolve()),
    }
    conf = path.with_suffix(".logging.yml")
    conf.write_text(yaml.safe_dump(settings))
    os.environ["PREFECT_LOGGING_SETTINGS_PATH"] = str(conf.resolve())
    return path


def _run_with_progress(config) -> dict:
    """The flow with one rich progress bar of its stages and policies on stderr."""
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

    from csdw_core.progress import stderr
    from flows.pipeline import full_pipeline
    from flows.progress import LISTENERS, planned_steps

    # after mlflow's import has configured its loggers: its INFO lines would drown the bar
    logging.getLogger("mlflow").setLevel(logging.ERROR)

    columns = (
        TextColumn("[bold]pipeline[/]"),
        BarColumn(),
        MofNCompleteColumn(),
        TimeElapsedColumn(),
        TextColumn("{task.description}"),
    )
    with Progress(*columns, console=stderr) as bar:
        job = bar.add_task(
            "starting (the first stages simulate and ingest)", total=planned_steps(config)
        )

        def listener(done: int, total: int, label: str) -> None:
            bar.update(job, completed=done, total=total, description=label)

        LISTENERS.append(listener)
        try:
            return full_pipeline(config)
        finally:
            LISTENERS.remove(listener)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m flows.run",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument(
        "--profile",
        default=None,
        help=f"one of {sorted(PROFILES)} (default: the config file's, else small)",
    )
    parser.add_argument(
        "--config", type=Path, help="PipelineConfig as YAML or JSON (profile fields below it)"
    )
    parser.add_argument("--report-dir", help="where table.md/.csv and figures go")
    parser.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="override a config field (dotted key, JSON value), repeatable",
    )
    parser.add_argument(
        "--api",
        choices=["ephemeral", "local"],
        default="ephemeral",
        help="with no PREFECT_API_URL: Prefect's temporary API for this run (ephemeral), or a "
        "local server in its own process started once and reused by later runs (local; "
        "stop it with `python -m flows.services api-down` or `make down`)",
    )
    args = parser.parse_args(argv)

    overrides: dict = {} if args.profile is None else {"profile": args.profile}
    for spec in args.set:
        overrides = deep_merge(overrides, _override(spec))
    if args.report_dir:
        overrides["report_dir"] = args.report_dir
    try:
        if args.config:
            from csdw_core.io.configs import read_mapping

            data = deep_merge(read_mapping(args.config), overrides)
            config = load_pipeline_config(None, **data)
        else:
            config = load_pipeline_config(None, **{"profile": "small", **overrides})
    except CsdwError as exc:
        print(f"error ({type(exc).__name__}): {exc}", file=sys.stderr)
        return exc.exit_code

    local_api_url = None
    if args.api == "local" and not os.environ.get("PREFECT_API_URL"):
        from flows.services import ServiceError, local_api

        try:
            os.environ.update(local_api())
        except ServiceError as exc:
            print(f"error: {exc}", file=sys.stderr)
            return exc.exit_code
        local_api_url = os.environ["PREFECT_API_URL"]
    log = _prefect_logs_to_file(Path(".state/logs") / time.strftime("run-%Y%m%d-%H%M%S.log"))
    os.environ.setdefault("MLFLOW_ENABLE_ARTIFACTS_PROGRESS_BAR", "false")
    result = _run_with_progress(config)
    print()
    print(result["markdown"])
    print(f"Report: {result['report_dir']}/table.md (and .csv, figures, index.html)")
    if config.profile in SMOKE_PROFILES:
        print(
            f"Note: the {config.profile} profile is a smoke run of the whole pipeline (few "
            "demonstrations, one training seed, few trials); its rates measure nothing. The "
            "measured Table 1 is `make reproduce-table1` (reports/table1.md; figures in "
            "BENCHMARKS.md, 'Table 1 in simulation')."
        )
    print(f"Prefect log: {log}")
    if local_api_url:
        print(
            f"Prefect API (kept for the next run): {local_api_url.removesuffix('/api')}   "
            "stop: python -m flows.services api-down"
        )
    print(f"MLflow pipeline run: {result['pipeline_run_url']}")
    uri = result["tracking_uri"]
    if uri.startswith("sqlite:"):
        print(
            f"MLflow UI: {shutil.which('mlflow') or '.venv/bin/mlflow'} ui --backend-store-uri {uri} "
            "--host 127.0.0.1 --port 5000   (then open http://127.0.0.1:5000)"
        )
    else:
        print(f"MLflow UI: {uri}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
