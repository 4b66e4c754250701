"""Prefect flows and MLflow tracking of the CSDW pipeline (the only code that imports them)."""

import os

NO_TELEMETRY = {
    "PREFECT_SERVER_ANALYTICS_ENABLED": "false",
    "DO_NOT_TRACK": "true",
    "MLFLOW_DISABLE_TELEMETRY": "true",
}
"""No usage telemetry from the servers this package starts, the ephemeral API it uses, or
the Prefect and MLflow clients in its processes. Prefect 3.9's SDK analytics (an Amplitude
client, in interactive terminals) and MLflow 3's usage telemetry (a thread that fetches its
config and posts records to the internet) are on by default outside CI; both honour
``DO_NOT_TRACK`` (MLflow only its value ``true``). Set here, before anything imports Prefect
or MLflow, so ``python -m flows.run`` needs no Makefile; a value already set wins."""
for _key, _value in NO_TELEMETRY.items():
    os.environ.setdefault(_key, _value)
