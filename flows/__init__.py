"""Prefect flows and MLflow tracking of the CSDW pipeline (the only code that imports them)."""

import os

# No usage telemetry from the servers this package starts or the ephemeral API it uses
# (set here, before anything imports Prefect, so `python -m flows.run` needs no Makefile).
os.environ.setdefault("PREFECT_SERVER_ANALYTICS_ENABLED", "false")
