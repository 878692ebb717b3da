"""Calibrations started over REST (api/routers/calibrations.py) on a real API process and
a real voyage store (the StoreWriter's samples of a simulated voyage, as the twin writes
them): the result is the document ``boiler-twin calibrate`` writes of the same store;
an operator's key may not start one; a voyage that determines nothing fails with the
calibration's own reason; no store is a 503; requests that break a rule are 422s."""

from __future__ import annotations

import json
import time
from collections.abc import Iterator
from pathlib import Path

import httpx
import pytest

from api.identities import hash_secret
from bench.calibrate import voyage_samples
from services.store import RunInfo, StoreWriter
from tests.processes import run_cli
from tests.test_api_support import ApiServer, free_port
from tests.test_calibrate import write_samples

RUN = "20270102T000000Z-cal001"
ENGINEER = "eng-1.abcdefghijklmnopqrstuvwxyz0123456789ABCDEF"
OP = "op-1.abcdefghijklmnopqrstuvwxyz0123456789ABCDEF"


def write_store(root: Path, seconds: float) -> None:
    """``seconds`` of two simulated boilers' samples (a short voyage, valves at 10 Hz)."""
    rec = voyage_samples(2, seconds, 9403, voyage_scale=0.5, valve_hz=10.0)
    w = StoreWriter(root, RunInfo(RUN, "twin", model="seed"), background=False)
    write_samples(w, rec, rec.names, 1_798_848_000.0)
    w.close()


def key_file(path: Path) -> Path:
    """An engineer's and an operator's key (the API's keys file, hashes only)."""
    keys = [("eng-1", "c.engineer", "engineer", ENGINEER), ("op-1", "bridge", "operator", OP)]
    lines = []
    for kid, owner, role, secret in keys:
        lines += ["[[keys]]", f'id = "{kid}"', f'owner = "{owner}"', f'role = "{role}"']
        lines += [f'hash = "{hash_secret(secret)}"', ""]
    path.write_text("\n".join(lines))
    return path


@pytest.fixture(scope="module")
def stores(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    """A voyage of 20 minutes, and one of 2 minutes (too short to determine anything)."""
    root = tmp_path_factory.mktemp("stores")
    write_store(root / "long", 1200.0)
    write_store(root / "short", 120.0)
    return root / "long", root / "short"


def _server(store: Path, keys: Path) -> ApiServer:
    return ApiServer(
        "--listen", f"tcp/127.0.0.1:{free_port()}", "--store", str(store), keys_file=keys
    )


@pytest.fixture(scope="module")
def api(
    stores: tuple[Path, Path], tmp_path_factory: pytest.TempPathFactory
) -> Iterator[httpx.Client]:
    keys = key_file(tmp_path_factory.mktemp("keys") / "keys.toml")
    with _server(stores[0], keys) as s:
        yield s.client


def _finished(client: httpx.Client, location: str, timeout_s: float = 240.0) -> dict:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        status = client.get(location).json()
        if status["state"] not in ("queued", "running"):
            return status
        time.sleep(0.5)
    raise AssertionError(f"{location} still {status['state']} after {timeout_s} s")


@pytest.mark.timeout(400)
def test_a_calibration_over_rest_is_the_commands(
    api: httpx.Client, stores: tuple[Path, Path], tmp_path: Path
) -> None:
    r = api.post("/v1/calibrations", json={"boilers": ["b1"]}, headers={"X-API-Key": ENGINEER})
    assert r.status_code == 202, r.text
    location = r.headers["Location"]
    assert location == f"/v1/calibrations/{r.json()['run_id']}"
    status = _finished(api, location)
    assert status["state"] == "succeeded", status
    assert sorted(status["determined"]) == ["b1"] and status["determined"]["b1"]
    doc = api.get(status["links"]["result"]).json()
    assert doc["schema"] == "boiler-twin/calibration/1" and doc["run"] == RUN
    out = tmp_path / "cli.json"
    done = run_cli("calibrate", str(stores[0]), "--out", str(out), "--boiler", "b1", timeout_s=300)
    assert done.returncode == 0, done.stderr
    cli = json.loads(out.read_text())
    assert doc["boilers"]["b1"]["params"] == pytest.approx(cli["boilers"]["b1"]["params"])
    listed = api.get("/v1/calibrations").json()["calibrations"]
    assert [c["run_id"] for c in listed] == [status["run_id"]]
    assert api.get("/v1/scenarios/runs").json()["runs"] == []  # not a scenario's run
    assert api.get(f"/v1/scenarios/runs/{status['run_id']}").status_code == 404
    gone = api.delete(location, headers={"X-API-Key": ENGINEER})
    assert gone.status_code == 200 and api.get(location).status_code == 404


def test_an_operator_may_not_start_one_and_bad_requests_name_their_field(
    api: httpx.Client,
) -> None:
    r = api.post("/v1/calibrations", json={}, headers={"X-API-Key": OP})
    assert r.status_code == 403 and r.json()["role"] == "engineer"
    assert api.post("/v1/calibrations", json={}).status_code == 401
    for body, field in (
        ({"tolerance": 0}, "body.tolerance"),
        ({"boilers": ["b/1"]}, "body.boilers[0]"),
        ({"hold": ["K"]}, "body.hold[0]"),
        ({"colour": "red"}, "body.colour"),
    ):
        r = api.post("/v1/calibrations", json=body, headers={"X-API-Key": ENGINEER})
        assert r.status_code == 422 and r.json()["field"] == field, (body, r.text)


@pytest.mark.timeout(300)
def test_a_voyage_that_determines_nothing_fails_with_the_reason(
    stores: tuple[Path, Path], tmp_path: Path
) -> None:
    with _server(stores[1], key_file(tmp_path / "keys.toml")) as s:
        r = s.client.post("/v1/calibrations", json={}, headers={"X-API-Key": ENGINEER})
        assert r.status_code == 202, r.text
        status = _finished(s.client, r.headers["Location"])
        assert status["state"] == "failed" and "determines no coefficient" in status["error"]
        assert s.client.get(status["links"]["result"]).status_code == 409
        r = s.client.post(
            "/v1/calibrations", json={"vessel": "nowhere"}, headers={"X-API-Key": ENGINEER}
        )
        time.sleep(10.0)  # not asked while it runs: it fails before anyone sees it running
        status = _finished(s.client, r.headers["Location"])
        assert status["state"] == "failed" and "nowhere" in status["error"]
        # it failed at once, maybe before it was seen running: its start is still known
        assert status["started_at"] is not None and status["finished_at"] >= status["started_at"]


def test_without_a_store_a_calibration_is_unavailable(tmp_path: Path) -> None:
    keys = key_file(tmp_path / "keys.toml")
    with ApiServer("--listen", f"tcp/127.0.0.1:{free_port()}", keys_file=keys) as s:
        r = s.client.post("/v1/calibrations", json={}, headers={"X-API-Key": ENGINEER})
        assert r.status_code == 503 and r.json()["error"] == "store_unavailable"
