"""infra/compose.yaml checked without Docker (none on the CI machine).

What can be checked statically: it parses; images are pinned to versions (no
``latest``, no MinIO); every file it or the Dockerfile names exists; every
``${VAR}`` it reads is documented in ``shared.env.example``; every variable the
deployments of ``prefect.yaml`` template is passed to the worker and to the
service that registers them; Postgres is reached through psycopg 3 and asyncpg;
ports bind to 127.0.0.1 only; the image is built from ``uv.lock``.
"""

from __future__ import annotations

import re
from pathlib import Path

import yaml

INFRA = Path(__file__).resolve().parents[2] / "infra"
REPO = INFRA.parent
COMPOSE_TEXT = (INFRA / "compose.yaml").read_text()
COMPOSE = yaml.safe_load(COMPOSE_TEXT)
SERVICES = COMPOSE["services"]


def _env_example() -> set[str]:
    names = set()
    for line in (INFRA / "shared.env.example").read_text().splitlines():
        if line.strip() and not line.lstrip().startswith("#"):
            names.add(line.split("=", 1)[0].strip())
    return names


def test_images_are_pinned_and_exist_as_images():
    images = {name: svc["image"] for name, svc in SERVICES.items()}
    for name, image in images.items():
        if image.startswith("${CSDW_IMAGE"):
            assert "build" in SERVICES[name], f"{name} uses the project image but cannot build it"
            continue
        repo, _, tag = image.rpartition(":")
        assert repo and re.fullmatch(r"\d+(\.\d+)+(-[a-z0-9]+)?", tag), (
            f"{name}: {image} not pinned"
        )
    assert "minio" not in COMPOSE_TEXT.lower()
    assert any("seaweedfs" in i for i in images.values())


def test_every_referenced_file_exists():
    for name, svc in SERVICES.items():
        build = svc.get("build")
        if build:
            context = (INFRA / build["context"]).resolve()
            assert (context / build["dockerfile"]).is_file(), name
        for vol in svc.get("volumes", []):
            src = vol.split(":")[0]
            if src.startswith((".", "/")):
                assert (INFRA / src).exists(), f"{name}: {src}"
    dockerfile = (INFRA / "Dockerfile").read_text()
    for line in dockerfile.splitlines():
        if line.startswith("COPY") and "--from" not in line:
            for src in line.split()[1:-1]:
                assert (REPO / src).exists(), f"Dockerfile copies missing {src}"
    assert "uv sync --frozen" in dockerfile and "uv.lock" in dockerfile


def test_every_variable_is_documented_and_every_deployment_variable_passed():
    used = set(re.findall(r"\$\{([A-Z_][A-Z0-9_]*)", COMPOSE_TEXT))
    assert used <= _env_example(), used - _env_example()
    templated = set(
        re.findall(r"\{\{\s*\$([A-Z_][A-Z0-9_]*)\s*\}\}", (INFRA / "prefect.yaml").read_text())
    )
    assert templated  # the test reads the templates it claims to check
    for name in ("worker", "deploy"):
        env = SERVICES[name]["environment"]
        assert templated <= set(env), f"{name} lacks {templated - set(env)}"
        assert "PREFECT_API_AUTH_STRING" in env


def test_drivers_auth_and_loopback_ports():
    mlflow_env = SERVICES["mlflow-server"]["environment"]
    assert mlflow_env["MLFLOW_BACKEND_STORE_URI"].startswith("postgresql+psycopg://")
    assert mlflow_env["MLFLOW_SERVER_ENABLE_JOB_EXECUTION"] == "false"
    assert "psycopg2" not in yaml.safe_dump(COMPOSE)  # comments aside
    prefect_env = SERVICES["prefect-server"]["environment"]
    assert prefect_env["PREFECT_API_DATABASE_CONNECTION_URL"].startswith("postgresql+asyncpg://")
    assert "PREFECT_SERVER_API_AUTH_STRING" in prefect_env
    assert "PREFECT_SERVER_API_CORS_ALLOWED_ORIGINS" in prefect_env
    for name, svc in SERVICES.items():
        for port in svc.get("ports", []):
            assert port.startswith("127.0.0.1:"), f"{name} publishes {port} beyond loopback"
