"""Named API keys and roles on a real uvicorn process over the stand-in twin: a keys
file made by ``boiler-twin api-key new`` (hashes only), each role allowed and refused on
a read, an alarm action and a run, the owner an alarm command acts for, the single key
of before beside them, failed authentications limited per address (429, Retry-After,
/metrics) in bounded memory, and a bad keys file refused at start in one line."""

from __future__ import annotations

import re
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import httpx
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from api.auth_limit import FailureLimiter
from api.identities import ROLES, load_keys_file, verify
from tests.test_api_support import AUTH, REPO, ApiServer, FakeTwin, api_with_fake_twin, child_env

MAX_FAILURES = 3
WINDOW_S = 3.0
MAX_CLIENTS = 5
ACK = "/v1/alarms/aurora/b1/LAH-drum/acknowledge"


def boiler_twin(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "boiler_twin", *args],
        capture_output=True,
        text=True,
        cwd=REPO,
        env=child_env(),
        timeout=60,
    )


def new_key(path: Path, key_id: str, owner: str, role: str) -> str:
    done = boiler_twin("api-key", "new", "--id", key_id, "--owner", owner, "--role", role,
                       "--file", str(path))  # fmt: skip
    assert done.returncode == 0, done.stderr
    secret = done.stdout.strip()
    assert secret.startswith(key_id + ".") and len(secret) > len(key_id) + 40
    return secret


@pytest.fixture(scope="module")
def secrets_(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict[str, str]]:
    path = tmp_path_factory.mktemp("keys") / "keys.toml"
    made = {role: new_key(path, f"{role}-1", f"{role}.desk", role) for role in ROLES}
    return path, made


@pytest.fixture(scope="module")
def live(secrets_: tuple[Path, dict[str, str]]) -> Iterator[tuple[ApiServer, FakeTwin]]:
    with api_with_fake_twin(
        keys_file=secrets_[0],
        reads_open=False,
        auth_max_failures=MAX_FAILURES,
        auth_window_s=WINDOW_S,
        auth_max_clients=MAX_CLIENTS,
    ) as pair:
        yield pair


def _as(secret: str, address: str = "127.0.0.1") -> dict[str, str]:
    """The key's header; ``address``: the client as a proxy on loopback names it (uvicorn
    trusts X-Forwarded-For from 127.0.0.1)."""
    return {"X-API-Key": secret, "X-Forwarded-For": address}


def _metric(client: httpx.Client, name: str) -> float:
    text = client.get("/metrics").text
    found = re.search(rf"^{re.escape(name)} (\S+)$", text, re.M)
    return float(found.group(1)) if found else 0.0


def test_the_keys_file_holds_hashes_only(secrets_: tuple[Path, dict[str, str]]) -> None:
    path, made = secrets_
    text = path.read_text()
    assert path.stat().st_mode & 0o777 == 0o600
    for secret in made.values():
        assert secret not in text and secret.partition(".")[2] not in text
    entries = {e.id: e for e in load_keys_file(path)}
    assert sorted(entries) == sorted(f"{r}-1" for r in ROLES)
    for role, secret in made.items():
        entry = entries[f"{role}-1"]
        assert entry.role == role and entry.owner == f"{role}.desk"
        assert entry.hash.startswith("scrypt$16384$8$1$")
        assert verify(secret, entry.hash) and not verify(secret + "x", entry.hash)
    again = boiler_twin("api-key", "new", "--id", "viewer-1", "--owner", "x", "--role", "viewer",
                        "--file", str(path))  # fmt: skip
    assert again.returncode == 2 and again.stdout == ""  # no secret shown for nothing
    assert again.stderr.count("\n") == 1 and "'viewer-1' is there already" in again.stderr
    bad = boiler_twin("api-key", "new", "--id", "x", "--owner", "x", "--role", "boss")
    assert bad.returncode == 2 and "--role" in bad.stderr and bad.stderr.count("\n") == 1


# the role each representative route needs, and what it answers a key that has it
ROUTES = [
    ("GET", "/v1/models", None, "viewer", 200),
    ("POST", ACK, {"comment": "seen"}, "operator", 200),
    ("DELETE", "/v1/scenarios/runs/0123abcd", None, "engineer", 404),
]


@pytest.mark.parametrize(("method", "path", "body", "needs", "ok"), ROUTES)
@pytest.mark.parametrize("role", ROLES)
def test_each_role_is_allowed_or_refused(
    live: tuple[ApiServer, FakeTwin],
    secrets_: tuple[Path, dict[str, str]],
    role: str,
    method: str,
    path: str,
    body: dict[str, str] | None,
    needs: str,
    ok: int,
) -> None:
    client = live[0].client
    r = client.request(method, path, json=body, headers=_as(secrets_[1][role]))
    if ROLES.index(role) >= ROLES.index(needs):
        assert r.status_code == ok, r.text
        return
    assert r.status_code == 403, r.text
    assert r.headers["content-type"] == "application/problem+json"
    problem = r.json()
    assert problem["error"] == "role_required" and problem["role"] == needs
    assert problem["key_id"] == f"{role}-1"
    assert f"needs the {needs} role; key '{role}-1' has {role}" in problem["detail"]


def test_no_key_or_an_unknown_one_is_401(live: tuple[ApiServer, FakeTwin]) -> None:
    client = live[0].client
    for headers in ({}, _as("viewer-1.nope", "10.0.0.1"), _as("nobody.x", "10.0.0.1")):
        r = client.get("/v1/models", headers=headers)
        assert r.status_code == 401 and r.json()["error"] == "unauthorized", r.text
        assert r.headers["www-authenticate"] == "X-API-Key"
    assert client.get("/v1/health").status_code == 200  # always open


def test_the_document_names_each_operations_role(live: tuple[ApiServer, FakeTwin]) -> None:
    doc = live[0].client.get("/openapi.json").json()
    ops = {op["operationId"]: op for item in doc["paths"].values() for op in item.values()}
    assert ops["acknowledgeAlarm"]["x-role"] == "operator"
    assert ops["shelveAlarm"]["x-role"] == "operator"
    assert ops["startRun"]["x-role"] == "engineer" and ops["deleteRun"]["x-role"] == "engineer"
    assert ops["listModels"]["x-role"] == "viewer"  # reads are closed here
    assert "getHealth" in ops and "x-role" not in ops["getHealth"]
    assert "**Role:** `operator` or above" in ops["acknowledgeAlarm"]["description"]
    assert "429" in ops["acknowledgeAlarm"]["responses"]


def test_an_alarm_command_acts_for_the_keys_owner(
    live: tuple[ApiServer, FakeTwin], secrets_: tuple[Path, dict[str, str]]
) -> None:
    server, twin = live
    made = secrets_[1]
    r = server.client.post(ACK, json={"comment": "seen"}, headers=_as(made["operator"]))
    assert r.status_code == 200 and r.json()["user"] == "operator.desk (key operator-1)", r.text
    note = {"user": "c.engineer", "comment": "seen"}
    r = server.client.post(ACK, json=note, headers=_as(made["engineer"]))
    assert r.json()["user"] == "c.engineer via engineer.desk (key engineer-1)", r.text
    assert twin.commands[-1].user == "c.engineer via engineer.desk (key engineer-1)"
    # the single key of before (BOILER_TWIN_API_KEY, no key_owner here): admin, and the
    # body's user is required and recorded as given, as it always was
    r = server.client.post(ACK, json={"comment": "seen"}, headers=AUTH)
    assert r.status_code == 422 and r.json()["field"] == "body.user", r.text
    r = server.client.post(ACK, json=note, headers=AUTH)
    assert r.status_code == 200 and r.json()["user"] == "c.engineer", r.text
    assert server.client.delete("/v1/scenarios/runs/0123abcd", headers=AUTH).status_code == 404
    log = server.output()
    assert "key engineer-1" in log and made["engineer"] not in log


def test_failed_authentications_are_limited_per_address(
    live: tuple[ApiServer, FakeTwin], secrets_: tuple[Path, dict[str, str]]
) -> None:
    client = live[0].client
    good = secrets_[1]["viewer"]
    refused = _metric(client, "boiler_twin_api_auth_rate_limited_total")
    wrong = _metric(client, 'boiler_twin_api_auth_failures_total{reason="wrong_secret"}')
    for _ in range(MAX_FAILURES):
        r = client.get("/v1/models", headers=_as("viewer-1.guess", "192.0.2.7"))
        assert r.status_code == 401, r.text
    start = time.monotonic()
    r = client.get("/v1/models", headers=_as(good, "192.0.2.7"))  # even the right key
    assert r.status_code == 429, r.text
    assert r.headers["content-type"] == "application/problem+json"
    assert r.json()["error"] == "auth_rate_limited" and r.json()["limit"] == "auth_max_failures"
    wait_s = int(r.headers["retry-after"])
    assert 1 <= wait_s <= WINDOW_S
    # another address is not held back, and a read that needs no key neither
    assert client.get("/v1/models", headers=_as(good, "192.0.2.8")).status_code == 200
    assert client.get("/v1/health", headers={"X-Forwarded-For": "192.0.2.7"}).status_code == 200
    assert _metric(client, "boiler_twin_api_auth_rate_limited_total") == refused + 1
    after = _metric(client, 'boiler_twin_api_auth_failures_total{reason="wrong_secret"}')
    assert after == wrong + MAX_FAILURES
    time.sleep(max(0.0, wait_s - (time.monotonic() - start)) + 0.2)
    assert client.get("/v1/models", headers=_as(good, "192.0.2.7")).status_code == 200


def test_many_addresses_do_not_grow_the_limiter(live: tuple[ApiServer, FakeTwin]) -> None:
    client = live[0].client
    for i in range(4 * MAX_CLIENTS):
        r = client.get("/v1/models", headers=_as(f"nobody-{i}.x", f"198.51.100.{i}"))
        assert r.status_code == 401
    assert _metric(client, "boiler_twin_api_auth_clients_tracked") == MAX_CLIENTS
    assert _metric(client, 'boiler_twin_api_auth_failures_total{reason="unknown_key"}') >= 20


@pytest.mark.parametrize(
    ("text", "says"),
    [
        ('[[keys]]\nid = "a"\nowner = "b"\nrole = "boss"\nhash = "x"\n', "keys[0].role"),
        ('[[keys]]\nid = "a"\nowner = "b"\nrole = "viewer"\nhash = "md5$x"\n', "keys[0].hash"),
        ("[[keys\n", "not valid TOML"),
    ],
)
def test_a_bad_keys_file_stops_the_start_in_one_line(tmp_path: Path, text: str, says: str) -> None:
    path = tmp_path / "keys.toml"
    path.write_text(text)
    done = boiler_twin("api", "--port", "0", "--keys-file", str(path))
    assert done.returncode == 2, done.stderr
    assert done.stderr.count("\n") == 1 and str(path) in done.stderr and says in done.stderr
    assert "Traceback" not in done.stderr


@settings(max_examples=200, deadline=None)
@given(
    events=st.lists(
        st.tuples(st.integers(0, 30), st.floats(0.0, 5.0, allow_nan=False)), max_size=200
    ),
    max_failures=st.integers(1, 5),
    max_clients=st.integers(1, 8),
)
def test_the_limiter_agrees_with_counting_and_stays_bounded(
    events: list[tuple[int, float]], max_failures: int, max_clients: int
) -> None:
    """Against the plain rule (an address is held while it has max_failures failures
    less than window_s old): a held address breaks it, with a Retry-After that covers
    the wait; while no more addresses failed than max_clients, one not held keeps it;
    never more than max_clients addresses kept (beyond, it forgets, never grows)."""
    window_s = 10.0
    limiter = FailureLimiter(max_failures, window_s, max_clients)
    now = 0.0
    failures: dict[str, list[float]] = {}
    for who, step in events:
        now += step
        client = f"10.0.0.{who}"
        limiter.failed(client, now)
        failures.setdefault(client, []).append(now)
        assert len(limiter) <= max_clients
        for other, times in failures.items():
            recent = [t for t in times if now - t < window_s]
            wait = limiter.retry_after_s(other, now)
            if wait is not None:  # held: by the rule, and until the oldest is old enough
                assert len(recent) >= max_failures
                oldest = sorted(recent)[-max_failures]
                assert oldest + window_s - now <= wait < oldest + window_s - now + 1
            elif len(failures) <= max_clients:  # nothing forgotten: exactly the rule
                assert len(recent) < max_failures
