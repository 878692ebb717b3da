"""Who may read and write, and CORS, on real uvicorn processes configured two ways:
reads closed with a key and one CORS origin; and no key at all (writes refused)."""

from __future__ import annotations

from collections.abc import Iterator

import httpx
import pytest

from tests.test_api_support import KEY, ApiServer

ORIGIN = "https://fleet.example"


@pytest.fixture(scope="module")
def closed() -> Iterator[httpx.Client]:
    with ApiServer(key=KEY, reads_open=False, cors_origins=[ORIGIN]) as server:
        yield server.client


@pytest.fixture(scope="module")
def keyless() -> Iterator[httpx.Client]:
    with ApiServer() as server:
        yield server.client


def _error(r: httpx.Response, status: int, error: str) -> None:
    assert r.status_code == status, r.text
    assert r.json()["error"] == error, r.text


@pytest.mark.parametrize(
    "path",
    ["/models", "/scenarios", "/boilers", "/scenarios/runs", "/models/seed/structure", "/alarms"],
)
def test_closed_reads_need_the_key(closed: httpx.Client, path: str) -> None:
    r = closed.get(path)
    _error(r, 401, "unauthorized")
    assert r.json()["field"] == "header.X-API-Key"
    assert r.headers["www-authenticate"] == "X-API-Key"
    _error(closed.get(path, headers={"X-API-Key": KEY + "x"}), 401, "unauthorized")
    _error(closed.get(path, headers={"X-API-Key": ""}), 401, "unauthorized")
    assert closed.get(path, headers={"X-API-Key": KEY}).status_code == 200


@pytest.mark.parametrize("path", ["/health", "/metrics", "/openapi.json", "/docs"])
def test_health_metrics_and_docs_stay_open(closed: httpx.Client, path: str) -> None:
    assert closed.get(path).status_code == 200


def test_writes_need_the_right_key(closed: httpx.Client) -> None:
    _error(closed.post("/scenarios/paper/runs"), 401, "unauthorized")
    _error(
        closed.post("/scenarios/paper/runs", headers={"X-API-Key": "guess"}), 401, "unauthorized"
    )
    _error(closed.delete("/scenarios/runs/abc"), 401, "unauthorized")
    r = closed.delete("/scenarios/runs/abc", headers={"X-API-Key": KEY})
    _error(r, 404, "unknown_run")


def test_cors_allows_the_configured_origin_only(closed: httpx.Client) -> None:
    pre = {"Origin": ORIGIN, "Access-Control-Request-Method": "POST"}
    pre["Access-Control-Request-Headers"] = "X-API-Key, Content-Type"
    r = closed.options("/scenarios/runs", headers=pre)
    assert r.status_code == 200
    assert r.headers["access-control-allow-origin"] == ORIGIN
    assert "x-api-key" in r.headers["access-control-allow-headers"].lower()
    r = closed.get("/health", headers={"Origin": ORIGIN})
    assert r.headers["access-control-allow-origin"] == ORIGIN
    r = closed.options("/scenarios/runs", headers={**pre, "Origin": "https://elsewhere.example"})
    assert "access-control-allow-origin" not in r.headers
    r = closed.get("/health", headers={"Origin": "https://elsewhere.example"})
    assert "access-control-allow-origin" not in r.headers


def test_without_a_configured_key_writes_are_refused_and_reads_open(keyless: httpx.Client) -> None:
    r = keyless.post("/scenarios/paper/runs", headers={"X-API-Key": "anything"})
    _error(r, 403, "writes_disabled")
    assert "BOILER_TWIN_API_KEY" in r.json()["message"]
    _error(keyless.post("/scenarios/paper/runs"), 403, "writes_disabled")
    assert keyless.get("/models").status_code == 200
    r = keyless.get("/health", headers={"Origin": ORIGIN})
    assert "access-control-allow-origin" not in r.headers
