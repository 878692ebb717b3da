"""A fleet manifest end to end, over real zenoh: ``boiler-twin sensors``, ``twin`` and
``api`` as three processes reading one manifest of a vessel with two auxiliary boilers
(seed) and an exhaust-gas boiler (bell_astrom, its own rating). Every boiler is served
under its name, each with its model; the API knows the manifest's boilers and no
others."""

from __future__ import annotations

import time
from collections.abc import Iterator
from pathlib import Path

import httpx
import pytest

from tests.processes import BoilerTwin, free_port
from tests.test_api_support import KEY, ApiServer, wait_for
from tests.test_manifest import GOOD

MANIFEST = (
    GOOD  # aux1, aux2 (seed, its own ta1), exhaust_gas (bell_astrom, its own level span)
    + """
[[vessels]]
name = "other"
[[vessels.boilers]]
name = "b1"
"""
)
BOILERS = ("aux1", "aux2", "exhaust_gas")
QUIET = ("--status-every", "0")
Fleet = tuple[httpx.Client, float, str]
"""The API's client, when the sensors were ready (monotonic s), the sensors' endpoint."""


@pytest.fixture(scope="module")
def fleet(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Fleet]:
    tmp = tmp_path_factory.mktemp("manifest")
    manifest = tmp / "fleet.toml"
    manifest.write_text(MANIFEST)
    ep, sim = (f"tcp/127.0.0.1:{free_port()}" for _ in range(2))  # the twin's, the sensors'
    of_aurora = ("--manifest", str(manifest), "--vessel", "aurora")
    journal = str(tmp / "journal.sqlite")
    with BoilerTwin("twin", *of_aurora, "--listen", ep, "--journal", journal, *QUIET) as twin:
        twin.wait_for("twin: ready: serving 3 boilers in 2 groups", timeout_s=90.0)
        with (
            ApiServer(
                "--connect", ep, "--manifest", str(manifest), "--vessel", "aurora", key=KEY
            ) as api,
            BoilerTwin(
                "sensors", *of_aurora, "--connect", ep, "--listen", sim, "--speed", "4", *QUIET
            ) as sensors,
        ):
            sensors.wait_for("sensors: ready: 3 groups", timeout_s=30.0)
            yield api.client, time.monotonic(), sim
            # SIGINT ends both with status 0 and their summaries (not an abort at exit)
            assert sensors.stop() == 0 and _no_errors(sensors.output()), sensors.output()
        assert twin.stop() == 0 and _no_errors(twin.output()), twin.output()
        assert "3 boilers" in twin.output() and "3 boilers" in sensors.output()
        # one line says why the service stopped, with the signal (not one "stop" a group)
        stops = [x for x in twin.output().splitlines() if x.startswith("twin: stopped by")]
        assert stops == ["twin: stopped by SIGINT"], stops


def _no_errors(text: str) -> bool:
    return "Traceback" not in text and "internal error" not in text


def test_every_boiler_is_served_under_its_name_with_its_model(
    fleet: Fleet,
) -> None:
    client, started, _ = fleet

    def served() -> bool:
        return all(client.get(f"/boilers/aurora/{b}/state").status_code == 200 for b in BOILERS)

    assert wait_for(served, timeout_s=10.0 - (time.monotonic() - started)), [
        client.get(f"/boilers/aurora/{b}/state").text for b in BOILERS
    ]
    states = {b: client.get(f"/boilers/aurora/{b}/state").json() for b in BOILERS}
    assert {b: s["model"] for b, s in states.items()} == {
        "aux1": "seed",
        "aux2": "seed",
        "exhaust_gas": "bell_astrom",
    }
    # the exhaust-gas boiler's pressure near its Bell–Åström operating point, not 16 bar(g)
    assert states["exhaust_gas"]["states"]["drum_pressure"]["mean"] > 50.0
    assert states["aux1"]["states"]["drum_pressure"]["mean"] < 30.0
    listed = client.get("/boilers").json()
    assert [(b["id"], b["model"]) for b in listed["boilers"]] == [
        ("aurora/aux1", "seed"),
        ("aurora/aux2", "seed"),
        ("aurora/exhaust_gas", "bell_astrom"),
    ]


def test_a_boiler_the_manifest_does_not_name_is_a_404_naming_it(
    fleet: Fleet,
) -> None:
    client, _, _ = fleet
    for path in ("/boilers/aurora/b1/state", "/boilers/other/b1/state"):  # other: not served
        r = client.get(path)
        assert r.status_code == 404, r.text
        body = r.json()
        assert body["error"] == "unknown_boiler" and body["field"] == "path.boiler"
        assert path.split("/")[2] + "/" + path.split("/")[3] in body["message"]


def test_forecasts_and_alarms_across_the_groups(fleet: Fleet) -> None:
    client, _, _ = fleet
    assert wait_for(
        lambda: all(
            client.get(f"/boilers/aurora/{b}/forecast").status_code == 200 for b in BOILERS
        ),
        timeout_s=20.0,
    )
    fresh = client.get("/boilers/aurora/exhaust_gas/forecast", params={"horizon_s": 60})
    assert fresh.status_code == 200, fresh.text
    pressure = fresh.json()["signals"]["drum_pressure"]["mean"]
    assert min(pressure) > 50.0  # the exhaust-gas boiler's model and rating, not 16 bar(g)
    listed = client.get("/alarms", params={"include_normal": True})
    assert listed.status_code == 200, listed.text
    boilers = {a["boiler"] for a in listed.json()["alarms"]}
    assert boilers == {f"aurora/{b}" for b in BOILERS}, boilers
    assert listed.json().get("unanswered", []) == []


def test_a_fault_is_injected_into_a_boiler_by_its_name(fleet: Fleet) -> None:
    _, _, ep = fleet
    spec = "steam_leak,magnitude=0.05,boiler=exhaust_gas,boiler=aux1,id=leak"
    with BoilerTwin("inject", spec, "--connect", ep) as inject:
        assert inject.wait(30.0) == 0, inject.output()
    out = inject.output()
    assert "aurora/exhaust_gas" in out and "aurora/aux1" in out and "rejected" not in out, out


def test_the_example_manifest_is_the_documented_one() -> None:
    from services.manifest import load

    example = Path(__file__).resolve().parents[1] / "deploy" / "fleet.toml"
    assert [b.name for b in load(example).vessel("aurora").boilers] == list(BOILERS)
