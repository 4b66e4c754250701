"""The servers of ``make serve`` probed as a hostile web page or local user would (issue 11, item 11).

Prefect: a request without the generated credentials is refused (401); a
cross-origin preflight from a foreign page is refused (400, no
``Access-Control-Allow-Origin``), and since the credentials travel in an
``Authorization`` header, a browser can never send them cross-origin without that
preflight; the UI's own origin passes. A deployment run with a parameter that
violates the flow's parameter schema is refused when it is created, and no run
is made. The secret lives only in ``env.sh`` / ``env.json`` / ``secrets.json``,
mode 0600. MLflow refuses a foreign ``Host``.
"""

from __future__ import annotations

import http.client
import json
import stat

import pytest

from flows.services import Ports, basic_auth_header, down, free_port, up

pytestmark = pytest.mark.slow

EVIL = "http://evil.example"


def _request(port: int, method: str, path: str, headers=None, body=None):
    conn = http.client.HTTPConnection("127.0.0.1", port, timeout=20)
    try:
        data = None if body is None else json.dumps(body)
        hdrs = {"Content-Type": "application/json", **(headers or {})}
        conn.request(method, path, body=data, headers=hdrs)
        resp = conn.getresponse()
        return resp.status, dict(resp.getheaders()), resp.read()
    finally:
        conn.close()


@pytest.fixture(scope="module")
def served(tmp_path_factory):
    state = tmp_path_factory.mktemp("serve")
    ports = Ports(prefect=free_port(), mlflow=free_port())
    try:
        info = up(state, ports, timeout=240)
        yield state, ports, info
    finally:
        down(state)


def test_secret_files_are_private(served):
    state, _, info = served
    auth = info["PREFECT_API_AUTH_STRING"]
    assert auth.startswith("csdw:") and len(auth) > 20
    for name in ("env.sh", "env.json", "secrets.json"):
        mode = stat.S_IMODE((state / name).stat().st_mode)
        assert mode == 0o600, f"{name} has mode {mode:o}"
    assert f"export PREFECT_API_AUTH_STRING={auth}" in (state / "env.sh").read_text()


def test_unauthenticated_and_cross_origin_requests_are_refused(served):
    _, ports, info = served
    p = ports.prefect
    auth = basic_auth_header(info["PREFECT_API_AUTH_STRING"])
    wrong = basic_auth_header("csdw:not-the-secret")

    assert _request(p, "POST", "/api/flow_runs/filter", body={})[0] == 401
    assert _request(p, "POST", "/api/flow_runs/filter", wrong, body={})[0] == 401
    status, _, _ = _request(p, "POST", "/api/flow_runs/filter", {"Origin": EVIL}, body={})
    assert status == 401
    assert _request(p, "POST", "/api/flow_runs/filter", auth, body={})[0] == 200

    def preflight(origin: str):
        return _request(
            p,
            "OPTIONS",
            "/api/flow_runs/filter",
            {
                "Origin": origin,
                "Access-Control-Request-Method": "POST",
                "Access-Control-Request-Headers": "authorization,content-type",
            },
        )

    status, headers, _ = preflight(EVIL)
    assert status == 400
    assert "access-control-allow-origin" not in {k.lower() for k in headers}
    ui = f"http://127.0.0.1:{p}"
    status, headers, _ = preflight(ui)
    assert status == 200
    assert {k.lower(): v for k, v in headers.items()}["access-control-allow-origin"] == ui


def _create_run(ports: Ports, info: dict, parameters: dict) -> tuple[int, bytes, int]:
    """POST a run of csdw/full-pipeline; return (status, body, runs of it afterwards)."""
    p = ports.prefect
    auth = basic_auth_header(info["PREFECT_API_AUTH_STRING"])
    status, _, body = _request(p, "GET", "/api/deployments/name/csdw/full-pipeline", auth)
    assert status == 200
    dep = json.loads(body)["id"]
    status, _, body = _request(
        p, "POST", f"/api/deployments/{dep}/create_flow_run", auth, {"parameters": parameters}
    )
    if status == 201:  # accepted after all: cancel it before the serving process starts it
        run = json.loads(body)["id"]
        cancel = {"state": {"type": "CANCELLED", "name": "Cancelled"}, "force": True}
        _request(p, "POST", f"/api/flow_runs/{run}/set_state", auth, cancel)
    flt = {
        "deployments": {"id": {"any_": [dep]}},
        "flow_runs": {"state": {"type": {"not_any_": ["CANCELLED"]}}},
    }
    _, _, runs = _request(p, "POST", "/api/flow_runs/filter", auth, flt)
    return status, body, len(json.loads(runs))


def test_invalid_parameter_is_refused_at_run_creation(served):
    _, ports, info = served
    status, body, runs = _create_run(
        ports, info, {"config": {"profile": "tiny", "max_workers": "many"}}
    )
    assert status in (409, 422), (status, body)
    assert b"max_workers" in body
    assert runs == 0


def test_out_of_range_parameter_is_refused_at_run_creation(served):
    _, ports, info = served
    status, body, runs = _create_run(ports, info, {"config": {"train": {"steps": -1}}})
    assert status in (409, 422), (status, body)
    assert runs == 0


def test_mlflow_refuses_a_foreign_host(served):
    """MLflow's Host check (DNS rebinding); ``/health`` and ``/version`` are exempt by design."""
    _, ports, _ = served
    m = ports.mlflow
    search = "/api/2.0/mlflow/experiments/search?max_results=1"
    assert _request(m, "GET", search, {"Host": f"127.0.0.1:{m}"})[0] == 200
    for path in (search, "/"):
        status, _, _ = _request(m, "GET", path, {"Host": "evil.example"})
        assert 400 <= status < 500, (path, status)
