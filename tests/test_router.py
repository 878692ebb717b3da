"""Every service through a zenoh router, each its own process connected only to the
router with plain ``--connect`` (no config file): a Python router session
(``python -m services.bus.router``) stands in for zenohd. With the default mode
(``auto``: a client when a service only connects) states of every boiler reach an
independent client and the API, and ``inject`` reaches the simulator; peers joined
only through the router hear nothing, and every service says so in one line."""

from __future__ import annotations

import threading
import time
from collections.abc import Iterator
from pathlib import Path

import pytest
import zenoh

from services.bus import KeySpace
from services.bus.router import RouterProcess
from services.bus.zenoh_config import fleet_config
from tests.processes import START_S, BoilerTwin
from tests.test_api_support import ApiServer, wait_for

QUIET = ("--status-every", "0")
BOILERS = 3
STATES_WITHIN_S = 10.0
"""Brief and issue 14: states of every boiler within 10 s of the services' start."""


@pytest.fixture(scope="module")
def router() -> Iterator[str]:
    """One router for the module; its endpoint."""
    with RouterProcess() as proc:
        assert proc.endpoint.startswith("tcp/127.0.0.1:")
        yield proc.endpoint


class StateListener:
    """An independent client of the router: the boilers whose states it received."""

    def __init__(self, endpoint: str) -> None:
        self.boilers: set[str] = set()
        self._lock = threading.Lock()
        self.session = zenoh.open(fleet_config([endpoint]))
        self.sub = self.session.declare_subscriber(KeySpace().states(), self._on_state)

    def _on_state(self, sample: zenoh.Sample) -> None:
        with self._lock:
            self.boilers.add(KeySpace().parse(str(sample.key_expr)).boiler)

    def seen(self) -> set[str]:
        with self._lock:
            return set(self.boilers)

    def close(self) -> None:
        self.sub.undeclare()
        self.session.close()  # type: ignore[no-untyped-call]  # untyped in zenoh 1.10


def test_every_service_works_through_a_router(router: str, tmp_path: Path) -> None:
    listener = StateListener(router)
    # a deaf-after longer than the default: the sensors may wait 10 s for a twin still
    # starting on a loaded machine (that warning, and its "heard at last", are correct)
    fleet = ("--boilers", str(BOILERS), "--connect", router, "--deaf-after", "40")
    journal = str(tmp_path / "journal.sqlite")
    names = {f"b{n}" for n in range(1, BOILERS + 1)}
    started = time.monotonic()
    try:
        with (
            BoilerTwin("twin", *fleet, "--journal", journal, *QUIET) as twin,
            BoilerTwin("sensors", *fleet, "--speed", "5", *QUIET) as sensors,
            ApiServer("--connect", router, deaf_after_s=40) as api,
        ):
            twin.wait_for("twin: ready", START_S)
            sensors.wait_for("sensors: ready")
            ready = time.monotonic()
            heard = wait_for(lambda: listener.seen() == names, timeout_s=STATES_WITHIN_S)
            took = time.monotonic() - started
            assert heard, (
                f"states of {sorted(listener.seen())} after {took:.1f} s\n"
                f"{twin.output()}\n{sensors.output()}"
            )

            def api_has_states() -> bool:
                return all(
                    api.client.get(f"/boilers/aurora/{b}/state").status_code == 200 for b in names
                )

            assert wait_for(api_has_states, timeout_s=STATES_WITHIN_S - (time.monotonic() - ready))
            health = api.client.get("/health").json()["zenoh"]
            assert health["mode"] == "client" and health["routers"] == 1
            assert health["warnings"] == []

            with BoilerTwin(
                "inject", "steam_leak,start=0,magnitude=0.05,boiler=b2", "--connect", router
            ) as inject:
                assert inject.wait(timeout_s=30.0) == 0, inject.output()
            assert "aurora/b2/sim/fault: steam_leak steam" in inject.output()
            assert "accepted" in inject.output()
            sensors.wait_for("truth aurora/b2 cli-steam_leak steam_leak steam active")

            assert sensors.stop() == 0 and twin.stop() == 0
            for service in (sensors, twin):
                assert "warning" not in service.output(), service.output()
    finally:
        listener.close()


def test_peers_through_a_router_are_deaf_and_every_service_says_so(
    router: str, tmp_path: Path
) -> None:
    fleet = ("--vessel", "deaf", "--boilers", "1", "--connect", router, "--mode", "peer")
    deaf = ("--deaf-after", "2")
    with (
        BoilerTwin("twin", *fleet, *deaf, "--journal", str(tmp_path / "j.sqlite"), *QUIET) as twin,
        BoilerTwin("sensors", *fleet, *deaf, "--speed", "5", *QUIET) as sensors,
        ApiServer("--connect", router, "--mode", "peer", deaf_after_s=2) as api,
    ):
        cause = "peers joined only through a router do not hear each other"
        twin_line = twin.wait_for("twin: warning: no gateway heard", timeout_s=30.0)
        assert cause in twin_line and "this peer session" in twin_line
        assert "connected to 1 router(s)" in twin_line
        sensors_line = sensors.wait_for("sensors: warning: no subscriber matches", 30.0)
        assert cause in sensors_line

        def api_warned() -> bool:
            return bool(api.client.get("/health").json()["zenoh"]["warnings"])

        assert wait_for(api_warned, timeout_s=10.0), api.output()
        line = api.client.get("/health").json()["zenoh"]["warnings"][0]
        assert line.startswith("api: warning: no twin heard") and cause in line
        with BoilerTwin(
            "inject",
            "steam_leak,magnitude=0.05,boiler=b1",
            "--vessel",
            "deaf",
            "--connect",
            router,
            "--mode",
            "peer",
            "--timeout",
            "1",
        ) as inject:
            assert inject.wait(timeout_s=30.0) == 1
        assert "inject: warning: no simulator answered" in inject.output()
        assert cause in inject.output()

        # on a loaded machine a deaf peer's close was once seen to take over 20 s
        assert twin.stop(timeout_s=60.0) == 0
        assert sensors.stop(timeout_s=60.0) == 0
        assert twin.output().count("twin: warning:") == 2  # the line, and in the summary
        assert "problem: sensors: warning: no subscriber matches" in sensors.output()
