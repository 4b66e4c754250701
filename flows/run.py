"""Run the pipeline flow once, in this process (``make run``, ``make reproduce-table1``).

With no ``PREFECT_API_URL`` Prefect starts a temporary local API for the run; with
no ``MLFLOW_TRACKING_URI`` MLflow writes ``mlruns/mlflow.db`` and ``mlruns/artifacts``.

    python -m flows.run --profile small
    python -m flows.run --profile quick --report-dir reports --set train.steps=500
    python -m flows.run --config my_pipeline.yaml
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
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

    from flows.pipeline import full_pipeline

    result = full_pipeline(config)
    print()
    print(result["markdown"])
    print(f"Report: {result['report_dir']}/table.md (and .csv, figures)")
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
