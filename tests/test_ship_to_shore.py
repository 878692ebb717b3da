"""Ship to shore over two zenoh routers and a link that is cut: processes on loopback.

Aboard, a vessel router with the sensors, the twin and a recorder as its clients (the
record of what the twin published); ashore, a shore router linked to the vessel's through
a TCP link the test cuts (tests/link.py), with a recorder and the API as its clients.
While the link is cut a sensor drops out and comes back, so alarm events are raised and
cleared with nobody ashore to hear them. After the link heals the shore record holds
every state and alarm event the vessel's holds, in the twin's order and once each, and
the API said meanwhile that the vessel was out of contact.
"""

from __future__ import annotations

import json
import time
from collections import defaultdict
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import httpx

from services.bus.router import RouterProcess
from tests.link import Link
from tests.processes import BoilerTwin
from tests.test_api_support import ApiServer
from tests.zenoh_helpers import wait_until

CUT_S = 10.0
"""Wall seconds the link stays cut (bench/shore.py cuts it for 60)."""


def client_config(path: Path, endpoint: str) -> Path:
    """A zenoh config file of a client of the router at ``endpoint``."""
    doc = {
        "mode": "client",
        "connect": {"endpoints": [endpoint]},
        "scouting": {"multicast": {"enabled": False}},
    }
    path.write_text(json.dumps(doc))
    return path


@dataclass
class Topology:
    """The two routers, the link between them, and the zenoh config file of each
    service: ``aboard`` (``twin``, ``sensors``, ``recorder``) and ``ashore``
    (``recorder``, ``api``). ``close`` stops the routers and the link."""

    vessel: RouterProcess
    shore: RouterProcess
    link: Link
    aboard: dict[str, Path]
    ashore: dict[str, Path]

    def close(self) -> None:
        self.shore.close()
        self.link.close()
        self.vessel.close()


def open_topology(tmp_path: Path) -> Topology:
    """The open topology: Python routers on loopback, no security, plain client configs."""
    vessel = RouterProcess()
    link = Link(int(vessel.endpoint.rsplit(":", 1)[1]))
    shore = RouterProcess("--connect", link.endpoint)
    aboard = client_config(tmp_path / "aboard.json5", vessel.endpoint)
    ashore = client_config(tmp_path / "ashore.json5", shore.endpoint)
    roles = ("twin", "sensors", "recorder")
    return Topology(
        vessel,
        shore,
        link,
        dict.fromkeys(roles, aboard),
        dict.fromkeys(("recorder", "api"), ashore),
    )


def record(directory: Path, kind: str) -> dict[str, list[dict[str, Any]]]:
    """The documents of one kind in a recorder's directory, per key, in the order received."""
    out: dict[str, list[dict[str, Any]]] = defaultdict(list)
    for path in directory.glob(f"*/{kind}.ndjson"):
        for line in path.read_text().splitlines():
            item = json.loads(line)
            out[item["key"]].append(item["doc"])
    return out


def _ident(kind: str, doc: dict[str, Any]) -> tuple[Any, ...]:
    if kind == "alarms":
        return (doc["alarm"], doc["t_s"], doc["state"], doc["previous"])
    return (doc["t_s"],)


def run_link_cut(
    tmp_path: Path,
    cut_s: float,
    *,
    silent: bool = False,
    topology: Topology | None = None,
    after_heal: Callable[[Topology], None] | None = None,
) -> dict[str, float]:
    """The voyage of the module docstring with the link cut (or, ``silent``, gone quiet)
    for ``cut_s`` wall seconds; asserts what must hold and returns the figures.
    ``topology``: the routers and configs to run it on (default ``open_topology``; closed
    at the end); ``after_heal``: called once shore caught up after the link healed, the
    services still running (not before the cut: the wall time it takes would move the
    cut past the sensor dropout)."""
    top = topology if topology is not None else open_topology(tmp_path)
    link = top.link
    rec = ("--status-every", "0", "--json-summary", "--flush-every", "0.2")
    procs: list[BoilerTwin] = []
    api: ApiServer | None = None
    try:
        procs.append(
            BoilerTwin(
                "recorder",
                "--zenoh-config",
                str(top.aboard["recorder"]),
                "--out",
                str(tmp_path / "v"),
                *rec,
            )
        )
        procs.append(
            BoilerTwin(
                "recorder",
                "--zenoh-config",
                str(top.ashore["recorder"]),
                "--out",
                str(tmp_path / "s"),
                *rec,
            )
        )
        twin = BoilerTwin(
            "twin",
            "--boilers",
            "2",
            "--zenoh-config",
            str(top.aboard["twin"]),
            "--state-every",
            "0.5",
            "--journal",
            str(tmp_path / "journal.sqlite"),
            "--status-every",
            "0",
        )
        procs.append(twin)
        api = ApiServer("--zenoh-config", str(top.ashore["api"]))
        for p in procs:
            p.wait_for("ready", 60.0)
        sensors = BoilerTwin(
            "sensors",
            "--boilers",
            "2",
            "--zenoh-config",
            str(top.aboard["sensors"]),
            "--speed",
            "4",
            "--status-every",
            "0",
            "--fault",
            "dropout:level_a,start=40,end=50,boiler=b2",
        )
        procs.append(sensors)

        def shore_time() -> float:
            docs = record(tmp_path / "s", "states").get("fleet/aurora/b2/twin/state", [])
            return float(docs[-1]["t_s"]) if docs else -1.0

        def contact() -> bool | None:
            body = httpx.get(f"{api.url}/vessels").json() if api else {"vessels": []}
            return next((v["in_contact"] for v in body["vessels"] if v["vessel"] == "aurora"), None)

        assert wait_until(lambda: shore_time() >= 28.0, 60.0), twin.output()
        assert contact() is True
        if silent:
            link.silence()
        else:
            link.cut()
        cut_at = time.monotonic()
        # a quiet link is seen when zenoh's lease (10 s) runs out, a closed one at once
        assert wait_until(lambda: contact() is False, 20.0), "the API did not see the cut"
        cut_seen_s = time.monotonic() - cut_at

        # the dropout (sensor time 40–50 s, 2.5 s of wall time at speed 4) raised and
        # cleared its alarms aboard while shore heard nothing
        def aboard_events() -> int:
            return sum(len(v) for v in record(tmp_path / "v", "alarms").values())

        assert wait_until(
            lambda: aboard_events() >= 2 and time.monotonic() - cut_at >= cut_s, cut_s + 60
        )
        frozen = shore_time()
        assert frozen < 40.0, f"shore heard states through a cut link (t {frozen})"
        link.heal()
        healed = time.monotonic()
        aboard_states = record(tmp_path / "v", "states")

        def caught_up() -> bool:
            got = record(tmp_path / "s", "states")
            return all(len(got.get(k, [])) >= len(v) for k, v in aboard_states.items())

        assert wait_until(caught_up, 30.0), "shore did not catch up after the link healed"
        catch_up_s = time.monotonic() - healed
        assert wait_until(lambda: contact() is True, 15.0), "the API did not see the link heal"
        if after_heal is not None:
            after_heal(top)
        sensors.stop()
        twin.stop()
        time.sleep(2.0)  # the last heartbeats and recoveries
        summaries = []
        for p in procs[:2]:
            p.stop()
            summaries.append(p.summary())
        for kind in ("states", "alarms"):
            v, s = record(tmp_path / "v", kind), record(tmp_path / "s", kind)
            assert v, kind
            for key, docs in v.items():
                want = [_ident(kind, d) for d in docs]
                got = [_ident(kind, d) for d in s.get(key, [])]
                # a document ashore more often than aboard: the twin itself publishes
                # a state twice at one time when a feed's COMM_LOSS changes (the state
                # published again, whatever its time, with its new quality: the
                # sensors' stop at the end), which shore must hold as often, not less
                twice = sorted({g for g in got if got.count(g) > max(1, want.count(g))})
                aboard_twice = sorted({w for w in want if want.count(w) > 1})
                assert not twice, (
                    f"{key}: duplicates ashore {twice[:5]} (aboard {aboard_twice[:5]})"
                )
                # ashore, every document aboard, in the same order (shore may hold
                # more from before the vessel's recorder started: the caches' history)
                assert got[len(got) - len(want) :] == want, f"{key}: ashore differs"
        cut_events = [
            d for docs in record(tmp_path / "v", "alarms").values() for d in docs if d["t_s"] >= 40
        ]
        assert len(cut_events) >= 2
        # states and alarm events are all recovered; forecasts only the last few the
        # twin keeps (history_forecasts), the rest counted as missed, never silent
        for summary in summaries:
            assert set(summary["missed"]) <= {"forecasts"}, summaries
        forecasts_missed = summaries[1]["missed"].get("forecasts", 0)
        states = sum(len(v) for v in record(tmp_path / "v", "states").values())
        return {
            "cut_s": cut_s,
            "cut_seen_by_api_s": cut_seen_s,
            "catch_up_s": catch_up_s,
            "states_aboard": states,
            "alarm_events_during_cut": len(cut_events),
            "states_lost_ashore": 0,  # asserted above
            "forecasts_missed_ashore": forecasts_missed,
        }
    finally:
        for p in procs:
            p.kill()
        if api is not None:
            api.stop()
        top.close()


def test_a_cut_link_loses_nothing_ashore_and_the_api_says_the_vessel_is_out_of_contact(
    tmp_path: Path,
) -> None:
    figures = run_link_cut(tmp_path, CUT_S)
    print("\n" + ", ".join(f"{k} {v:.2f}" for k, v in figures.items()))
