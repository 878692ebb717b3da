"""Live streams over the real thing: ``boiler-twin sensors`` → zenoh → ``boiler-twin
twin --store`` → zenoh → ``boiler-twin api --store``, three processes on loopback, the
Server-Sent Events read with httpx (and a raw socket for a client that does not read).
Events with ids of sensor time and kind, heartbeats, a resume with Last-Event-ID after a
disconnect that misses no state, a slow client dropped with its reason while a fast one
goes on, and a vessel's stream resumed from the store once the twin has stopped."""

from __future__ import annotations

import json
import socket
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import httpx
import pytest

from api.stream import parse_event_id
from tests.processes import START_S, BoilerTwin, free_port
from tests.test_api_support import ApiServer, wait_for

QUIET = ("--status-every", "0")
B1 = "/v1/vessels/aurora/boilers/b1/stream"


EP = f"tcp/127.0.0.1:{free_port()}"
"""The twin's endpoint: the sensors and the API join it."""
EP_API = f"tcp/127.0.0.1:{free_port()}"
"""The API's own: the flood of the slow-client test joins it there (peers do not relay)."""


@pytest.fixture(scope="module")
def chain(tmp_path_factory: pytest.TempPathFactory) -> Iterator[tuple[ApiServer, BoilerTwin, Path]]:
    ep = EP
    store = tmp_path_factory.mktemp("store")
    twin_args = ("--boilers", "2", "--listen", ep, "--horizon", "60", "--store", str(store))
    with BoilerTwin("twin", *twin_args, *QUIET) as twin:
        twin.wait_for("twin: ready", START_S)
        sensors = ("--boilers", "2", "--connect", ep, "--speed", "10", "--duration", "3000")
        settings = {"stream_queue": 50, "stream_heartbeat_s": 0.5}
        with (
            BoilerTwin("sensors", *sensors, *QUIET),
            ApiServer(
                "--connect", ep, "--listen", EP_API, "--store", str(store), **settings
            ) as api,
        ):
            ok = wait_for(
                lambda: api.client.get("/v1/boilers/aurora/b1/state").status_code == 200, 45
            )
            assert ok, twin.output()
            yield api, twin, store


def read_events(
    client: httpx.Client,
    url: str,
    count: int,
    headers: dict[str, str] | None = None,
    max_s: float = 60.0,
) -> tuple[list[dict[str, Any]], int]:
    """The first ``count`` events of a stream (each its fields), or those of its first
    ``max_s`` seconds (a twin on a loaded machine publishes less often), and the comment
    lines."""
    end = time.monotonic() + max_s
    events: list[dict[str, Any]] = []
    comments = 0
    current: dict[str, Any] = {}
    with client.stream("GET", url, headers=headers, timeout=30.0) as r:
        assert r.status_code == 200, r.read()
        assert r.headers["content-type"].startswith("text/event-stream")
        for line in r.iter_lines():
            if line.startswith(":"):
                comments += 1
            elif not line:
                if current:
                    events.append(current)
                    current = {}
                    if len(events) >= count:
                        break
                if time.monotonic() > end:
                    break
            else:
                name, _, value = line.partition(":")
                current[name] = value.removeprefix(" ")
    return events, comments


def states_t(events: list[dict[str, Any]]) -> list[float]:
    return [json.loads(e["data"])["t_s"] for e in events if e.get("event") == "state"]


def test_events_carry_ids_of_sensor_time_and_kind(
    chain: tuple[ApiServer, BoilerTwin, Path],
) -> None:
    api, _, _ = chain
    events, comments = read_events(api.client, B1, 400, max_s=10.0)
    names = {e["event"] for e in events}
    assert {"state", "forecast"} <= names, names
    for e in events:
        at, (kind, boiler, _) = parse_event_id(e["id"])  # type: ignore[misc]
        doc = json.loads(e["data"])
        assert (kind, boiler) == (e["event"], "aurora/b1")
        assert at == round(doc["t_s" if kind != "forecast" else "issued_t_s"] * 1e6)
    assert comments >= 1  # heartbeats every 0.5 s, whatever the traffic
    only = read_events(api.client, B1 + "?kinds=forecast", 3)[0]
    assert {e["event"] for e in only} == {"forecast"}


def test_a_resume_with_last_event_id_misses_no_state(
    chain: tuple[ApiServer, BoilerTwin, Path],
) -> None:
    """Against a client that stays connected throughout: the states it got between the
    other's last id and the end of its resumed read are the resumed ones, exactly."""
    api, _, _ = chain
    reference: list[float] = []
    done = threading.Event()

    def follow() -> None:
        with (
            httpx.Client(base_url=api.url) as c,
            c.stream("GET", B1 + "?kinds=state", timeout=30.0) as r,
        ):
            for line in r.iter_lines():
                if line.startswith("data: "):
                    reference.append(json.loads(line[6:])["t_s"])
                if done.is_set():
                    return

    thread = threading.Thread(target=follow, daemon=True)
    thread.start()
    assert wait_for(lambda: len(reference) > 0, 10.0)
    first, _ = read_events(api.client, B1 + "?kinds=state", 100)
    last = states_t(first)[-1]
    time.sleep(3.0)  # disconnected: some 30 s of sensor time go by
    missed = reference[-1]
    headers = {"Last-Event-ID": first[-1]["id"]}
    resumed = states_t(read_events(api.client, B1 + "?kinds=state", 500, headers, 10.0)[0])
    assert wait_for(lambda: reference[-1] >= resumed[-1], 10.0)
    done.set()
    thread.join(10.0)
    expected = [t for t in reference if last < t <= resumed[-1]]
    assert resumed == expected, (len(resumed), len(expected))
    # what went by while disconnected came first (out of the ring): at least one state
    # (a loaded machine may publish only one in the 3 s, which is then resumed[0])
    assert missed > last and resumed[0] <= missed
    bad = api.client.get(B1, headers={"Last-Event-ID": "garbage"})
    assert bad.status_code == 422 and bad.json()["field"] == "header.Last-Event-ID"


def test_a_slow_client_is_dropped_with_its_reason(
    chain: tuple[ApiServer, BoilerTwin, Path],
) -> None:
    api, _, _ = chain
    slow = socket.socket()
    slow.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
    slow.connect(("127.0.0.1", api.port))
    vessel = "/v1/vessels/aurora/stream"  # both boilers: the buffers fill twice as fast
    slow.sendall(
        f"GET {vessel} HTTP/1.1\r\nHost: 127.0.0.1\r\nAccept: text/event-stream\r\n\r\n".encode()
    )
    fast, _ = read_events(api.client, B1, 300, max_s=5.0)  # the slow one reads nothing
    assert len(fast) >= 1
    # states far faster than a twin on a loaded machine publishes (0.7 a second was seen):
    # well-formed copies of b2's latest, each later than the last, so that the buffers
    # before the slow client's queue fill whatever the machine's load
    flooding = threading.Event()
    flood = threading.Thread(target=_flood, args=(api, flooding), daemon=True)
    flood.start()

    def dropped() -> bool:
        metrics = api.client.get("/metrics").text
        return "boiler_twin_api_stream_dropped_total 1.0" in metrics

    # the kernel's and uvicorn's buffers take a few MB before the queue fills
    flow = [line for line in api.client.get("/metrics").text.splitlines() if "stream_" in line]
    try:
        assert wait_for(dropped, 60.0, 0.5), flow
    finally:
        flooding.set()
        flood.join(10.0)
    received = b""
    slow.settimeout(20.0)
    deadline = time.monotonic() + 40.0
    while time.monotonic() < deadline:
        chunk = slow.recv(65536)
        if not chunk:
            break
        received += chunk
        time.sleep(0.002)
    slow.close()
    text = received.decode(errors="replace")
    assert "event: dropped" in text, text[-500:]
    reason = json.loads(text.split("event: dropped", 1)[1].split("data: ", 1)[1].splitlines()[0])
    assert "too slow: 50 events waited" in reason["reason"]
    assert api.client.get("/health").status_code == 200
    assert len(read_events(api.client, B1, 20)[0]) == 20


def _flood(api: ApiServer, stop: threading.Event) -> None:
    """Publish copies of b2's latest state on its key, 1 ms of sensor time apart, until
    ``stop``."""
    import orjson
    import zenoh

    from services.bus import BoilerId, KeySpace
    from services.bus.zenoh_config import JSON, embedded_config

    doc = orjson.loads(api.client.get("/v1/boilers/aurora/b2/state").content)
    key = KeySpace("fleet").state(BoilerId("aurora", "b2"))
    with zenoh.open(embedded_config(connect=[EP_API])) as session:
        pub = session.declare_publisher(key, encoding=JSON)
        t = float(doc["t_s"])
        while not stop.is_set():
            for _ in range(200):
                t += 0.001
                pub.put(orjson.dumps({**doc, "t_s": t}))
            time.sleep(0.01)


def test_a_vessel_stream_resumes_from_the_store(chain: tuple[ApiServer, BoilerTwin, Path]) -> None:
    api, twin, store = chain
    assert twin.stop() == 0  # the twin's store is flushed at its close
    assert any((store / "states" / "vessel=aurora" / "boiler=b2").rglob("*.parquet"))
    url = "/v1/vessels/aurora/stream?kinds=state&kinds=alarm"
    events, _ = read_events(api.client, url, 200, {"Last-Event-ID": "2000000:state:aurora/b1"})
    assert {e["event"] for e in events} <= {"state.history", "alarm.history"}
    rows = [json.loads(e["data"]) for e in events if e["event"] == "state.history"]
    b1 = [parse_event_id(e["id"])[1][1] for e in events]  # type: ignore[index]
    assert {"aurora/b1", "aurora/b2"} <= set(b1)
    assert min(r["t_s"] for r in rows) > 2.0 - 5.0 and rows[0]["drum_pressure"] > 0
    t = [parse_event_id(e["id"])[0] for e in events]  # type: ignore[index]
    assert t == sorted(t)
    missing = api.client.get("/v1/vessels/nowhere/stream")
    assert missing.status_code == 404 and missing.json()["error"] == "unknown_vessel"
