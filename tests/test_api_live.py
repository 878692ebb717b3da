"""The API over the real thing: ``boiler-twin sensors`` → zenoh → ``boiler-twin twin``
→ zenoh → ``boiler-twin api``, three processes on loopback. The boilers the twin serves,
their latest state with its uncertainty, forecasts and a what-if, and what happens when
the twin goes away."""

from __future__ import annotations

from collections.abc import Iterator

import httpx
import numpy as np
import pytest

from tests.processes import BoilerTwin, free_port
from tests.test_api_support import KEY, ApiServer, wait_for

QUIET = ("--status-every", "0")


@pytest.fixture(scope="module")
def fleet() -> Iterator[tuple[httpx.Client, BoilerTwin]]:
    ep = f"tcp/127.0.0.1:{free_port()}"
    with BoilerTwin("twin", "--boilers", "2", "--listen", ep, "--horizon", "120", *QUIET) as twin:
        twin.wait_for("twin: ready")
        sensors = ("--boilers", "2", "--connect", ep, "--speed", "10", "--duration", "900")
        with (
            BoilerTwin("sensors", *sensors, *QUIET),
            ApiServer("--connect", ep, key=KEY, query_timeout_s=2.0) as api,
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


def test_when_the_twin_stops_its_boilers_are_unavailable(
    fleet: tuple[httpx.Client, BoilerTwin],
) -> None:
    client, twin = fleet
    assert twin.stop() == 0
    assert wait_for(lambda: client.get("/boilers").json()["count"] == 0, timeout_s=15.0)
    r = client.get("/boilers/aurora/b1/state")
    assert r.status_code == 503 and r.json()["error"] == "twin_unavailable"
    assert client.get("/boilers/aurora/b1").json()["alive"] is False
