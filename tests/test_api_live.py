"""The API over the real thing: ``boiler-twin sensors`` → zenoh → ``boiler-twin twin``
(with its alarm journal) → zenoh → ``boiler-twin api``, three processes on loopback. The
boilers the twin serves, their latest state with its uncertainty, forecasts and a
what-if, an alarm raised by a transmitter fault acknowledged and found in the journal
(also under a named key's owner and id), and what happens when the twin goes away."""

from __future__ import annotations

from collections.abc import Iterator

import httpx
import numpy as np
import pytest

from api.identities import KeyEntry, hash_secret, new_secret
from tests.processes import START_S, BoilerTwin, free_port
from tests.test_api_support import AUTH, KEY, ApiServer, wait_for

QUIET = ("--status-every", "0")
OPS_SECRET = new_secret("ops-1")
OPS = KeyEntry(id="ops-1", owner="bridge", role="operator", hash=hash_secret(OPS_SECRET))
"""A named key, beside the single one (KEY)."""
LEVEL_B_LOW_ON_B2 = "bias:level_b,start=5,magnitude=-300,boiler=b2"
"""Boiler 2's second level transmitter reads 300 mm low from 5 s on: its low-low alarm
stands (the feed governor acts on transmitter A, so the water does not follow B; a bias
on A would raise the level until A read normal again, clearing the alarm in seconds)."""


@pytest.fixture(scope="module")
def fleet(tmp_path_factory: pytest.TempPathFactory) -> Iterator[tuple[httpx.Client, BoilerTwin]]:
    ep = f"tcp/127.0.0.1:{free_port()}"
    journal = str(tmp_path_factory.mktemp("journal") / "journal.sqlite")
    twin_args = ("--boilers", "2", "--listen", ep, "--horizon", "120", "--journal", journal)
    with BoilerTwin("twin", *twin_args, *QUIET) as twin:
        twin.wait_for("twin: ready", START_S)
        sensors = ("--boilers", "2", "--connect", ep, "--speed", "10", "--duration", "900")
        with (
            BoilerTwin("sensors", *sensors, "--fault", LEVEL_B_LOW_ON_B2, *QUIET),
            ApiServer(
                "--connect",
                ep,
                "--journal",
                journal,
                key=KEY,
                keys=[OPS.model_dump()],
                query_timeout_s=2.0,
            ) as api,
        ):
            client = api.client
            ready = wait_for(
                lambda: (
                    client.get("/boilers/aurora/b2/state").status_code == 200
                    and client.get("/boilers/aurora/b1/state").json().get("status") == "ok"
                ),
                timeout_s=45.0,
            )
            assert ready, f"{client.get('/boilers/aurora/b1/state').text}\n{twin.output()}"
            yield client, twin


def test_the_boilers_the_twin_serves(fleet: tuple[httpx.Client, BoilerTwin]) -> None:
    client, _ = fleet
    listed = client.get("/boilers").json()
    assert [b["id"] for b in listed["boilers"]] == ["aurora/b1", "aurora/b2"]
    assert client.get("/boilers/aurora/b3/state").status_code == 404


def test_latest_state_with_uncertainty_and_quality(fleet: tuple[httpx.Client, BoilerTwin]) -> None:
    client, _ = fleet
    state = client.get("/boilers/aurora/b1/state").json()
    assert state["schema"] == "boiler-twin/twin-state/1" and state["model"] == "seed"
    pressure = state["states"]["drum_pressure"]
    assert pressure["unit"] == "bar(g)" and 0 < pressure["std"] < 0.05
    assert set(state["input_age_s"]) >= {"drum_pressure", "fuel_valve"}
    later = client.get("/boilers/aurora/b1/state").json()
    assert later["t_s"] >= state["t_s"]


def test_forecasts_latest_with_horizon_and_what_if(fleet: tuple[httpx.Client, BoilerTwin]) -> None:
    client, _ = fleet
    assert wait_for(lambda: client.get("/boilers/aurora/b1/forecast").status_code == 200)
    latest = client.get("/boilers/aurora/b1/forecast").json()
    assert latest["horizon_s"] == 120 and "drum_level" in latest["signals"]
    short = client.get("/boilers/aurora/b2/forecast", params={"horizon_s": 60, "step_s": 20})
    assert short.status_code == 200, short.text
    short = short.json()
    assert short["horizon_s"] == 60 and len(short["t_s"]) == 4
    assert abs(short["t_s"][-1] - short["issued_t_s"] - 60) < 1e-6
    plan = {"horizon_s": 120, "inputs": {"steam_valve": {"times_s": [0, 30], "values": [40, 80]}}}
    r = client.post("/boilers/aurora/b1/forecast/what-if", json=plan)
    assert r.status_code == 200, r.text
    wf = r.json()
    assert wf["assumption"] == "plan+governors"
    steam = np.array(wf["signals"]["steam_valve"]["mean"])
    lead = np.round(np.array(wf["t_s"]) - wf["issued_t_s"], 6)
    assert np.allclose(steam[lead < 30], 40.0) and np.allclose(steam[lead >= 30], 80.0)
    bad = client.post("/boilers/aurora/b1/forecast/what-if", json={**plan, "step_s": 500})
    assert bad.status_code == 422 and bad.json()["field"] == "body.step_s"


def test_alarms_acknowledged_journaled_and_counted(fleet: tuple[httpx.Client, BoilerTwin]) -> None:
    client, _ = fleet
    b2 = {"boiler": "aurora/b2"}

    def low_low() -> dict[str, object] | None:
        standing = client.get("/alarms", params=b2).json().get("alarms", [])
        return next((a for a in standing if a["alarm"] == "LALL_B"), None)

    assert wait_for(lambda: low_low() is not None, 30.0), client.get("/alarms", params=b2).text
    standing = client.get("/alarms", params=b2).json()["alarms"]
    low = next(a for a in standing if a["alarm"] == "LALL_B")
    # B reads about -300 mm (the true level within 20 mm of normal) against -250 mm
    assert low["priority"] == "critical" and low["limit"] == -250
    assert low["state"] == "unack" and low["value"] < low["limit"], low
    note = {"user": "c.engineer", "comment": "transmitter B checked"}
    r = client.post("/alarms/aurora/b2/LALL_B/acknowledge", json=note, headers=AUTH)
    assert r.status_code == 200, r.text
    assert r.json()["user"] == "c.engineer" and r.json()["previous"] == "unack"
    again = client.post("/alarms/aurora/b2/LALL_B/acknowledge", json=note, headers=AUTH)
    assert again.status_code == 409 and again.json()["error"] == "command_refused", again.text
    r = client.post("/alarms/aurora/b2/NOPE/acknowledge", json=note, headers=AUTH)
    assert r.status_code == 404 and "no alarm 'NOPE'" in r.json()["message"], r.text
    r = client.post(
        "/alarms/aurora/b2/LALL_B/shelve", json={**note, "shelve_s": 90_000}, headers=AUTH
    )
    assert r.status_code == 422 and r.json()["field"] == "body.shelve_s", r.text  # the twin: 8 h
    history = client.get("/alarms/history", params={**b2, "alarm": "LALL_B"}).json()
    causes = [(e["state"], e["cause"], e["user"]) for e in history["entries"]]
    assert ("acked", "ack", "c.engineer") in causes and ("unack", "condition", None) in causes
    raised = [e for e in history["entries"] if (e["state"], e["cause"]) == ("unack", "condition")]
    assert all(e["value"] < e["limit"] for e in raised), raised  # raised past the set point
    perf = client.get("/alarms/performance", params=b2).json()
    assert perf["activations"] >= 1 and "LALL_B" in [m["alarm"] for m in perf["most_frequent"]]
    everything = client.get("/alarms", params={**b2, "include_normal": True}).json()
    assert everything["count"] > len(standing)


def test_a_named_keys_owner_and_id_are_journaled(fleet: tuple[httpx.Client, BoilerTwin]) -> None:
    """After the acknowledgement above: shelved and unshelved with the operator's key."""
    client, _ = fleet
    ops = {"X-API-Key": OPS_SECRET}
    shelve = {"user": "c.engineer", "comment": "B being recalibrated", "shelve_s": 600}
    r = client.post("/v1/alarms/aurora/b2/LALL_B/shelve", json=shelve, headers=ops)
    assert r.status_code == 200, r.text
    assert r.json()["user"] == "c.engineer via bridge (key ops-1)"
    r = client.post("/v1/alarms/aurora/b2/LALL_B/unshelve", json={}, headers=ops)
    assert r.status_code == 200 and r.json()["user"] == "bridge (key ops-1)", r.text
    history = client.get("/alarms/history", params={"boiler": "aurora/b2", "alarm": "LALL_B"})
    journaled = {(e["cause"], e["user"]) for e in history.json()["entries"]}
    assert ("shelve", "c.engineer via bridge (key ops-1)") in journaled, journaled
    assert ("unshelve", "bridge (key ops-1)") in journaled, journaled
    r = client.post("/v1/scenarios/paper/runs", headers=ops)  # an operator starts no run
    assert r.status_code == 403 and r.json()["role"] == "engineer", r.text


def test_when_the_twin_stops_its_boilers_are_unavailable(
    fleet: tuple[httpx.Client, BoilerTwin],
) -> None:
    client, twin = fleet
    assert twin.stop() == 0
    assert wait_for(lambda: client.get("/boilers").json()["count"] == 0, timeout_s=15.0)
    r = client.get("/boilers/aurora/b1/state")
    assert r.status_code == 503 and r.json()["error"] == "twin_unavailable"
    assert client.get("/boilers/aurora/b1").json()["alive"] is False
