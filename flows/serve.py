"""Serve deployment ``csdw/full-pipeline`` from this process (``make serve`` starts it).

Needs ``PREFECT_API_URL`` pointing at a running Prefect server; then
``prefect deployment run csdw/full-pipeline [--param config='{"profile": "tiny"}']``
creates a run that this process picks up and executes.
"""

from __future__ import annotations

from flows.pipeline import full_pipeline


def main() -> None:
    full_pipeline.serve(
        name="full-pipeline",
        description="Simulate or ingest, calibrate, score, label, train State/Command/Hybrid/CSDW, evaluate, report.",
        tags=["csdw"],
        limit=1,
    )


if __name__ == "__main__":
    main()
