# Team setup: a shared Prefect server and MLflow server on Postgres, artifacts in
# an S3-compatible store (MinIO), and one Prefect worker serving a process pool.
# The same pipeline code runs against it once the variables in shared.env are set.
#   docker compose -f infra/compose.yaml --env-file infra/shared.env up -d
# Every port binds to 127.0.0.1: put a reverse proxy with auth in front to share it.
name: csdw

services:
  postgres:
    image: postgres:16
    environment:
      POSTGRES_USER: ${POSTGRES_USER:-csdw}
      POSTGRES_PASSWORD: ${POSTGRES_PASSWORD:?set POSTGRES_PASSWORD}
    volumes:
      - postgres:/var/lib/postgresql/data
      - ./postgres-init.sql:/docker-entrypoint-initdb.d/init.sql:ro
    healthcheck:
      test: ["CMD-SHELL", "pg_isready -U ${POSTGRES_USER:-csdw}"]
      interval: 5s
      retries: 20

  minio:
    image: minio/minio:latest
    command: server /data --console-address :9001
    environment:
      MINIO_ROOT_USER: ${AWS_ACCESS_KEY_ID:?set AWS_ACCESS_KEY_ID}
      MINIO_ROOT_PASSWORD: ${AWS_SECRET_ACCESS_KEY:?set AWS_SECRET_ACCESS_KEY}
    ports: ["127.0.0.1:9000:9000", "127.0.0.1:9001:9001"]
    volumes: [minio:/data]

  create-bucket:
    image: minio/mc:latest
    depends_on: [minio]
    entrypoint: >
      sh -c "mc alias set local http://minio:9000 $$AWS_ACCESS_KEY_ID $$AWS_SECRET_ACCESS_KEY &&
             mc mb --ignore-existing local/${MLFLOW_BUCKET:-csdw-mlflow}"
    environment:
      AWS_ACCESS_KEY_ID: ${AWS_ACCESS_KEY_ID}
      AWS_SECRET_ACCESS_KEY: ${AWS_SECRET_ACCESS_KEY}

  prefect-server:
    image: prefecthq/prefect:3.9-python3.12
    command: prefect server start --host 0.0.0.0
    depends_on:
      postgres: {condition: service_healthy}
    environment:
      PREFECT_API_DATABASE_CONNECTION_URL: postgresql+asyncpg://${POSTGRES_USER:-csdw}:${POSTGRES_PASSWORD}@postgres:5432/prefect
      PREFECT_SERVER_ANALYTICS_ENABLED: "false"
    ports: ["127.0.0.1:4200:4200"]

  mlflow-server:
    image: ghcr.io/mlflow/mlflow:v3.18.0
    command: >
      sh -c "pip install --quiet psycopg2-binary boto3 &&
             mlflow server --host 0.0.0.0 --port 5000 --workers 2
             --backend-store-uri postgresql://${POSTGRES_USER:-csdw}:${POSTGRES_PASSWORD}@postgres:5432/mlflow
             --artifacts-destination s3://${MLFLOW_BUCKET:-csdw-mlflow}"
    depends_on:
      postgres: {condition: service_healthy}
      create-bucket: {condition: service_completed_successfully}
    environment:
      MLFLOW_S3_ENDPOINT_URL: http://minio:9000
      AWS_ACCESS_KEY_ID: ${AWS_ACCESS_KEY_ID}
      AWS_SECRET_ACCESS_KEY: ${AWS_SECRET_ACCESS_KEY}
      MLFLOW_SERVER_ENABLE_JOB_EXECUTION: "false"
    ports: ["127.0.0.1:5000:5000"]

  worker:
    # The project image: `docker build -t csdw .` from a Dockerfile that runs `make setup`.
    image: ${CSDW_IMAGE:-csdw:latest}
    command: .venv/bin/prefect worker start --pool csdw-process --type process
    depends_on: [prefect-server, mlflow-server]
    environment:
      PREFECT_API_URL: http://prefect-server:4200/api
      MLFLOW_TRACKING_URI: http://mlflow-server:5000
      PREFECT_SERVER_ANALYTICS_ENABLED: "false"

volumes:
  postgres: {}
  minio: {}
