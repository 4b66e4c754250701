# Team setup with Docker: a shared Prefect server and MLflow server on Postgres,
# artifacts in an S3-compatible store (SeaweedFS), and one Prefect worker serving a
# process pool with the deployment csdw/full-pipeline registered to it.
#   cp infra/shared.env.example infra/shared.env   # fill in the secrets
#   docker compose -f infra/compose.yaml --env-file infra/shared.env up -d --build
# Without Docker, `make team-up` starts the same stack natively (flows/team.py).
# Every port binds to 127.0.0.1: put a reverse proxy with TLS in front to share it.
# The Prefect, MLflow and worker containers all run the project image built from
# infra/Dockerfile (packages from uv.lock: Prefect, MLflow, psycopg 3, boto3).
name: csdw

x-csdw-image: &csdw-image
  image: ${CSDW_IMAGE:-csdw:latest}
  build:
    context: ..
    dockerfile: infra/Dockerfile

services:
  postgres:
    image: postgres:16.4-bookworm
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

  seaweedfs:
    # S3 gateway with a master, a volume server and a filer in one process.
    image: chrislusf/seaweedfs:3.80
    entrypoint: ["/bin/sh", "-c"]
    command:
      - >
        printf '{"identities":[{"name":"csdw","credentials":[{"accessKey":"%s","secretKey":"%s"}],"actions":["Admin","Read","Write","List","Tagging"]}]}'
        "$$AWS_ACCESS_KEY_ID" "$$AWS_SECRET_ACCESS_KEY" > /tmp/s3.json &&
        exec weed server -dir=/data -s3 -s3.port=8333 -s3.config=/tmp/s3.json -master.volumeSizeLimitMB=1024
    environment:
      AWS_ACCESS_KEY_ID: ${AWS_ACCESS_KEY_ID:?set AWS_ACCESS_KEY_ID}
      AWS_SECRET_ACCESS_KEY: ${AWS_SECRET_ACCESS_KEY:?set AWS_SECRET_ACCESS_KEY}
    ports: ["127.0.0.1:8333:8333"]
    volumes: [seaweedfs:/data]
    healthcheck:
      test: ["CMD-SHELL", "wget -q -O /dev/null http://127.0.0.1:9333/cluster/status || exit 1"]
      interval: 5s
      retries: 30

  create-bucket:
    <<: *csdw-image
    depends_on:
      seaweedfs: {condition: service_healthy}
    command:
      - python
      - -c
      - |
        import os, time, boto3
        s3 = boto3.client("s3", endpoint_url=os.environ["MLFLOW_S3_ENDPOINT_URL"], region_name="us-east-1")
        for _ in range(60):
            try:
                if os.environ["MLFLOW_BUCKET"] not in [b["Name"] for b in s3.list_buckets()["Buckets"]]:
                    s3.create_bucket(Bucket=os.environ["MLFLOW_BUCKET"])
                break
            except Exception:
                time.sleep(2)
        else:
            raise SystemExit("S3 gateway never answered")
    environment:
      MLFLOW_S3_ENDPOINT_URL: http://seaweedfs:8333
      MLFLOW_BUCKET: ${MLFLOW_BUCKET:-csdw-mlflow}
      AWS_ACCESS_KEY_ID: ${AWS_ACCESS_KEY_ID}
      AWS_SECRET_ACCESS_KEY: ${AWS_SECRET_ACCESS_KEY}

  prefect-server:
    <<: *csdw-image
    command: ["prefect", "server", "start", "--host", "0.0.0.0", "--port", "4200"]
    depends_on:
      postgres: {condition: service_healthy}
    environment:
      PREFECT_API_DATABASE_CONNECTION_URL: postgresql+asyncpg://${POSTGRES_USER:-csdw}:${POSTGRES_PASSWORD}@postgres:5432/prefect
      PREFECT_SERVER_API_AUTH_STRING: ${PREFECT_API_AUTH_STRING:?set PREFECT_API_AUTH_STRING (user:password)}
      PREFECT_SERVER_API_CORS_ALLOWED_ORIGINS: ${PREFECT_UI_ORIGIN:-http://127.0.0.1:4200}
      PREFECT_SERVER_ANALYTICS_ENABLED: "false"
      # task-run events in batches (flows.services.RECORDER_SETTINGS)
      PREFECT_SERVER_SERVICES_TASK_RUN_RECORDER_BATCH_SIZE: "100"
      PREFECT_SERVER_SERVICES_TASK_RUN_RECORDER_FLUSH_INTERVAL: "1"
    ports: ["127.0.0.1:4200:4200"]
    healthcheck:
      test: ["CMD", "python", "-c", "import urllib.request; urllib.request.urlopen('http://127.0.0.1:4200/api/ready')"]
      interval: 5s
      retries: 30

  mlflow-server:
    <<: *csdw-image
    command: ["mlflow", "server", "--host", "0.0.0.0", "--port", "5000", "--workers", "1",
              "--allowed-hosts", "localhost,127.0.0.1,mlflow-server,localhost:5000,127.0.0.1:5000,mlflow-server:5000"]
    depends_on:
      postgres: {condition: service_healthy}
      create-bucket: {condition: service_completed_successfully}
    environment:
      # SQLAlchemy 2 maps postgresql+psycopg:// to psycopg 3 (in uv.lock); no psycopg2 needed.
      MLFLOW_BACKEND_STORE_URI: postgresql+psycopg://${POSTGRES_USER:-csdw}:${POSTGRES_PASSWORD}@postgres:5432/mlflow
      MLFLOW_ARTIFACTS_DESTINATION: s3://${MLFLOW_BUCKET:-csdw-mlflow}
      MLFLOW_S3_ENDPOINT_URL: http://seaweedfs:8333
      AWS_ACCESS_KEY_ID: ${AWS_ACCESS_KEY_ID}
      AWS_SECRET_ACCESS_KEY: ${AWS_SECRET_ACCESS_KEY}
      AWS_DEFAULT_REGION: us-east-1
      MLFLOW_SERVER_ENABLE_JOB_EXECUTION: "false"
    ports: ["127.0.0.1:5000:5000"]
    healthcheck:
      test: ["CMD", "python", "-c", "import urllib.request; urllib.request.urlopen('http://127.0.0.1:5000/health')"]
      interval: 5s
      retries: 30

  worker:
    <<: *csdw-image
    command: ["prefect", "worker", "start", "--pool", "csdw-process", "--type", "process"]
    depends_on:
      prefect-server: {condition: service_healthy}
      mlflow-server: {condition: service_healthy}
    environment: &client-env
      PREFECT_API_URL: http://prefect-server:4200/api
      PREFECT_API_AUTH_STRING: ${PREFECT_API_AUTH_STRING}
      MLFLOW_TRACKING_URI: http://mlflow-server:5000
      MLFLOW_S3_ENDPOINT_URL: http://seaweedfs:8333
      CSDW_CHECKOUT: ${CSDW_CHECKOUT:-/opt/csdw}
      CSDW_IMAGE: ${CSDW_IMAGE:-csdw:latest}
      PREFECT_SERVER_ANALYTICS_ENABLED: "false"

  deploy:
    # One shot: the work pool and the deployments of infra/prefect.yaml (idempotent).
    <<: *csdw-image
    depends_on:
      prefect-server: {condition: service_healthy}
    command:
      - sh
      - -c
      - >
        prefect work-pool create csdw-process --type process --overwrite &&
        prefect --no-prompt deploy --prefect-file infra/prefect.yaml --name full-pipeline
    environment: *client-env

volumes:
  postgres: {}
  seaweedfs: {}
