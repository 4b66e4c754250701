# The project image: the worker, and the Prefect and MLflow servers of infra/compose.yaml.
# Every Python package comes from uv.lock (uv sync --frozen), so the servers run the same
# Prefect and MLflow versions as the flow, with psycopg 3 and boto3 for Postgres and S3.
#   docker build -f infra/Dockerfile -t csdw:latest .
FROM python:3.12.8-slim-bookworm

# MuJoCo's offscreen rendering (EGL) and video encoding for evaluation rollouts.
RUN apt-get update \
 && apt-get install -y --no-install-recommends libegl1 libgl1 libglib2.0-0 ffmpeg \
 && rm -rf /var/lib/apt/lists/*

COPY --from=ghcr.io/astral-sh/uv:0.13.15 /uv /usr/local/bin/uv

ENV UV_COMPILE_BYTECODE=1 UV_LINK_MODE=copy UV_PYTHON_DOWNLOADS=never \
    UV_PYTHON=/usr/local/bin/python3.12 \
    MUJOCO_GL=egl MPLBACKEND=Agg HF_HUB_OFFLINE=1 PREFECT_SERVER_ANALYTICS_ENABLED=false \
    DO_NOT_TRACK=true MLFLOW_DISABLE_TELEMETRY=true

WORKDIR /opt/csdw
# Dependencies first (cached while only the sources change), then the project itself.
COPY pyproject.toml uv.lock README.md ./
RUN uv sync --frozen --no-dev --no-install-project
COPY csdw_core ./csdw_core
COPY flows ./flows
COPY infra ./infra
COPY schemas ./schemas
RUN uv sync --frozen --no-dev

RUN useradd --create-home --uid 1000 csdw && chown -R csdw /opt/csdw
USER csdw
ENV PATH=/opt/csdw/.venv/bin:$PATH CSDW_CHECKOUT=/opt/csdw
CMD ["prefect", "worker", "start", "--pool", "csdw-process", "--type", "process"]
