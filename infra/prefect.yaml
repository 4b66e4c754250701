# Prefect deployments of the csdw flow for a shared server.
#   prefect work-pool create csdw-process --type process
#   prefect deploy --prefect-file infra/prefect.yaml --all
# then `prefect deployment run csdw/full-pipeline` from anywhere that can reach the API.
name: csdw
prefect-version: 3.9.4

pull:
  - prefect.deployments.steps.set_working_directory:
      directory: "{{ $CSDW_CHECKOUT }}"

deployments:
  - name: full-pipeline
    entrypoint: flows/pipeline.py:full_pipeline
    description: Simulate or ingest, calibrate, score, label, train the four settings, evaluate, report.
    work_pool:
      name: csdw-process
      job_variables:
        env:
          MLFLOW_TRACKING_URI: "{{ $MLFLOW_TRACKING_URI }}"
    parameters:
      config:
        profile: quick

  - name: ablations
    entrypoint: flows/ablations.py:ablations_flow
    description: The controlled sweeps of issue 13 (mechanism replay and learned, weighting variants).
    work_pool:
      name: csdw-process
      job_variables:
        env:
          MLFLOW_TRACKING_URI: "{{ $MLFLOW_TRACKING_URI }}"
    parameters:
      plan:
        profile: quick

  - name: full-pipeline-k8s
    entrypoint: flows/pipeline.py:full_pipeline
    description: The same flow on a Kubernetes work pool (one pod per flow run).
    work_pool:
      name: csdw-k8s
      job_variables:
        image: "{{ $CSDW_IMAGE }}"
        namespace: csdw
        env:
          MLFLOW_TRACKING_URI: "{{ $MLFLOW_TRACKING_URI }}"
          MLFLOW_S3_ENDPOINT_URL: "{{ $MLFLOW_S3_ENDPOINT_URL }}"
    parameters:
      config:
        profile: full
        runner: dask
