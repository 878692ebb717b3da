"""``/alarms`` on a real uvicorn process: active alarms from a stand-in twin over real
zenoh, filtered; history and performance from a real SQLite journal; operator actions
sent to the twin as AlarmCommand payloads, with their auth and refusals."""

from __future__ import annotations

from typing import Any

import httpx
import pytest

from tests.test_api_support import AUTH, ApiServer, FakeTwin


def _tags(body: dict[str, Any]) -> list[tuple[str, str]]:
    return sorted((a["boiler"], a["alarm"]) for a in body["alarms"])


def test_active_alarms_over_the_fleet(api: httpx.Client) -> None:
    body = api.get("/alarms").json()
    assert _tags(body) == [
        ("aurora/b1", "LAH-drum"),
        ("aurora/b1", "PAL-steam"),
        ("aurora/b2", "LAL-drum"),
    ]
    assert body["count"] == 3
    # the twins that sent nothing usable are named
    assert {"aurora/slow", "aurora/mute", "aurora/garbage"} <= set(body["unanswered"])
    lah = next(a for a in body["alarms"] if a["alarm"] == "LAH-drum")
    assert lah["priority"] == "high" and lah["first_out"] is True and lah["limit"] == 80.0


@pytest.mark.parametrize(
    ("params", "expected"),
    [
        ({"boiler": "aurora/b1"}, [("aurora/b1", "LAH-drum"), ("aurora/b1", "PAL-steam")]),
        ({"priority": "high"}, [("aurora/b1", "LAH-drum")]),
        ({"priority": ["high", "medium"], "state": "shelved"}, [("aurora/b2", "LAL-drum")]),
        ({"since_s": 95, "until_s": 105}, [("aurora/b1", "LAH-drum")]),
        (
            {"boiler": "aurora/b1", "include_normal": True},
            [("aurora/b1", "LAH-drum"), ("aurora/b1", "PAH-drum"), ("aurora/b1", "PAL-steam")],
        ),
    ],
)
def test_active_alarms_filtered(
    api: httpx.Client, params: dict[str, Any], expected: list[tuple[str, str]]
) -> None:
    r = api.get("/alarms", params=params)
    assert r.status_code == 200, r.text
    assert _tags(r.json()) == expected


@pytest.mark.parametrize(
    ("params", "field"),
    [
        ({"priority": "urgent"}, "query.priority[0]"),
        ({"state": "red"}, "query.state[0]"),
        ({"boiler": "aurora"}, "query.boiler"),
        ({"since_s": "nan"}, "query.since_s"),
    ],
)
def test_bad_alarm_filters_name_the_field(
    api: httpx.Client, params: dict[str, Any], field: str
) -> None:
    r = api.get("/alarms", params=params)
    assert r.status_code == 422 and r.json()["field"] == field, r.text


def test_active_alarms_of_one_boiler_that_cannot_answer(api: httpx.Client) -> None:
    assert api.get("/alarms", params={"boiler": "aurora/b9"}).status_code == 404
    assert api.get("/alarms", params={"boiler": "aurora/slow"}).status_code == 504
    assert api.get("/alarms", params={"boiler": "aurora/garbage"}).status_code == 502


def test_history_from_the_journal(api: httpx.Client) -> None:
    body = api.get("/alarms/history").json()
    assert body["count"] == 16
    seqs = [e["seq"] for e in body["entries"]]
    assert seqs == sorted(seqs, reverse=True)
    b1 = api.get("/alarms/history", params={"boiler": "aurora/b1", "state": "acked"}).json()
    assert b1["count"] == 5
    assert all(e["user"] == "c.engineer" and e["cause"] == "ack" for e in b1["entries"])
    window = api.get("/alarms/history", params={"since_s": 200, "until_s": 260}).json()
    assert sorted(e["t_s"] for e in window["entries"]) == [220.0, 230.0, 250.0, 250.0]
    page = api.get("/alarms/history", params={"limit": 3, "offset": 3}).json()
    assert [e["seq"] for e in page["entries"]] == seqs[3:6]
    medium = api.get("/alarms/history", params={"priority": "medium"}).json()
    assert [e["alarm"] for e in medium["entries"]] == ["PAL-steam"]
    r = api.get("/alarms/history", params={"limit": 0})
    assert r.status_code == 422 and r.json()["field"] == "query.limit"


def test_performance_from_the_journal(api: httpx.Client) -> None:
    fleet = api.get("/alarms/performance").json()
    assert fleet["schema"] == "boiler-twin/alarm-performance/1"
    assert fleet["activations"] == 6 and fleet["boiler"] is None
    assert fleet["most_frequent"][0]["alarm"] == "aurora/b1/LAH-drum"
    one = api.get("/alarms/performance", params={"boiler": "aurora/b1"}).json()
    assert one["activations"] == 5 and one["most_frequent"][0]["alarm"] == "LAH-drum"
    part = api.get("/alarms/performance", params={"since_s": 150, "until_s": 400}).json()
    assert part["activations"] == 5 and part["start_s"] == 150 and part["end_s"] == 400
    r = api.get("/alarms/performance", params={"since_s": 400, "until_s": 100})
    assert r.status_code == 422 and r.json()["field"] == "query.until_s"


def test_acknowledge_shelve_unshelve(live: tuple[ApiServer, FakeTwin]) -> None:
    server, twin = live
    api = server.client
    base = "/alarms/aurora/b1/LAH-drum"
    r = api.post(
        f"{base}/acknowledge", json={"user": "c.engineer", "comment": "seen"}, headers=AUTH
    )
    assert r.status_code == 200, r.text
    event = r.json()
    assert event["schema"] == "boiler-twin/alarm-event/1"
    assert (event["state"], event["previous"], event["user"]) == ("acked", "unack", "c.engineer")
    sent = twin.commands[-1]
    assert (sent.action, sent.alarm, sent.user, sent.comment) == (
        "ack",
        "LAH-drum",
        "c.engineer",
        "seen",
    )
    body = {"user": "c.engineer", "comment": "transmitter serviced", "shelve_s": 900}
    r = api.post(f"{base}/shelve", json=body, headers=AUTH)
    assert r.status_code == 200 and r.json()["state"] == "shelved", r.text
    assert twin.commands[-1].shelve_s == 900
    r = api.post("/alarms/aurora/b2/LAL-drum/unshelve", json={"user": "c.engineer"}, headers=AUTH)
    assert r.status_code == 200 and r.json()["state"] == "unack", r.text
    r = api.post(
        f"{base}/remove-from-service", json={"user": "tech", "comment": "sensor swap"}, headers=AUTH
    )
    assert r.status_code == 200 and r.json()["state"] == "out_of_service", r.text


def test_alarm_commands_that_are_refused(api: httpx.Client) -> None:
    base = "/alarms/aurora/b1/LAH-drum"
    assert api.post(f"{base}/acknowledge", json={"user": "x"}).status_code == 401
    r = api.post(f"{base}/shelve", json={"user": "x", "shelve_s": 60}, headers=AUTH)
    assert r.status_code == 422 and r.json()["field"] == "body.comment", r.text
    r = api.post(f"{base}/shelve", json={"user": "x", "comment": "c", "shelve_s": -1}, headers=AUTH)
    assert r.status_code == 422 and r.json()["field"] == "body.shelve_s", r.text
    r = api.post(f"{base}/acknowledge", json={"user": ""}, headers=AUTH)
    assert r.status_code == 422 and r.json()["field"] == "body.user", r.text
    r = api.post(f"{base}/remove-from-service", json={"user": "tech"}, headers=AUTH)
    assert r.status_code == 422 and r.json()["field"] == "body.comment", r.text
    r = api.post("/alarms/aurora/b1/NOPE/acknowledge", json={"user": "x"}, headers=AUTH)
    assert r.status_code == 404 and r.json()["error"] == "unknown_alarm", r.text
    r = api.post(
        f"{base}/shelve", json={"user": "x", "comment": "c", "shelve_s": 86400}, headers=AUTH
    )
    assert r.status_code == 422 and r.json()["field"] == "body.shelve_s", r.text  # the twin's limit
    r = api.post(f"{base}/unshelve", json={"user": "x"}, headers=AUTH)
    assert r.status_code == 409 and "not shelved" in r.json()["message"], r.text
    r = api.post("/alarms/aurora/b9/LAH-drum/acknowledge", json={"user": "x"}, headers=AUTH)
    assert r.status_code == 404 and r.json()["error"] == "unknown_boiler"
    r = api.post("/alarms/aurora/slow/LAH-drum/acknowledge", json={"user": "x"}, headers=AUTH)
    assert r.status_code == 504
