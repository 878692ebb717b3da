"""A dead or restarted gateway, as processes over real zenoh: the twin says so in wall-clock
time (COMM_LOSS, status stale) and hears a restarted gateway again at once."""

from __future__ import annotations

import threading
import time
from collections import defaultdict
from pathlib import Path

import zenoh

from services.bus import BoilerId, KeySpace, decode
from services.bus.schemas import AlarmEvent, TwinState
from services.bus.zenoh_config import embedded_config
from tests.processes import START_S, BoilerTwin, free_port
from tests.test_twin_service import wait_until

KEYS = KeySpace()


class Bus:
    """States and alarm events of the vessel, with the wall time each arrived."""

    def __init__(self) -> None:
        self.lock = threading.Lock()
        self.states: dict[str, list[tuple[float, TwinState]]] = defaultdict(list)
        self.events: list[tuple[float, str, AlarmEvent]] = []

    def on_state(self, sample: zenoh.Sample) -> None:
        msg = decode(sample.payload.to_bytes(), TwinState)
        with self.lock:
            self.states[str(sample.key_expr).split("/")[2]].append((time.monotonic(), msg))

    def on_alarm(self, sample: zenoh.Sample) -> None:
        msg = decode(sample.payload.to_bytes(), AlarmEvent)
        with self.lock:
            self.events.append((time.monotonic(), str(sample.key_expr).split("/")[2], msg))

    def last_status(self, boiler: str) -> str | None:
        with self.lock:
            got = self.states.get(boiler)
            return got[-1][1].status if got else None

    def comm_loss(self, boiler: str, state: str, after: float) -> float | None:
        """Wall time of the first COMM_LOSS event of ``boiler`` into ``state`` after ``after``."""
        with self.lock:
            for t, b, ev in self.events:
                if t > after and b == boiler and ev.alarm == "COMM_LOSS" and ev.state == state:
                    return t
        return None

    def states_since(self, boiler: str, after: float) -> int:
        with self.lock:
            return sum(1 for t, st in self.states.get(boiler, []) if t > after)


def sensors(ep: str) -> BoilerTwin:
    return BoilerTwin(
        "sensors", "--boilers", "2", "--connect", ep, "--speed", "5", "--status-every", "0"
    )


def test_a_killed_gateway_is_lost_within_2_s_and_a_restarted_one_heard_at_once(
    tmp_path: Path,
) -> None:
    ep = f"tcp/127.0.0.1:{free_port()}"
    bus = Bus()
    with (
        BoilerTwin(
            "twin", "--boilers", "2", "--listen", ep, "--status-every", "0",
            "--journal", str(tmp_path / "journal.sqlite"),
        ) as twin,
        zenoh.open(embedded_config(connect=[ep])) as session,
    ):  # fmt: skip
        twin.wait_for("twin: ready", START_S)
        session.declare_subscriber(KEYS.states(vessel="aurora"), bus.on_state)
        session.declare_subscriber(KEYS.alarms(vessel="aurora"), bus.on_alarm)
        gateway = sensors(ep)
        try:
            ok = wait_until(lambda: bus.last_status("b1") == "ok", 60.0)
            assert ok, twin.output()
            # kill -9: no clean undeclaration, the token goes with the session's link
            killed = time.monotonic()
            gateway.kill()
            assert wait_until(lambda: bus.comm_loss("b1", "unack", killed) is not None, 10.0)
            lost = bus.comm_loss("b1", "unack", killed)
            assert lost is not None and lost - killed <= 2.0 + 0.5, (lost - killed, twin.output())
            assert wait_until(lambda: bus.last_status("b1") == "stale", 5.0), twin.output()
            assert bus.comm_loss("b2", "unack", killed) is not None
            # the restarted gateway starts its seq and sensor time from 0: a new epoch
            restarted = time.monotonic()
            gateway = sensors(ep)
            gateway.wait_for("ready", 60.0)
            assert wait_until(lambda: bus.comm_loss("b1", "rtn_unack", restarted) is not None, 30)
            assert wait_until(lambda: bus.states_since("b1", restarted) >= 10, 30.0)
        finally:
            gateway.kill()
        twin.stop()
    summary_lines = [line for line in twin.lines if "duplicate" in line]
    assert not any("duplicate=1000" in line for line in summary_lines)


def test_a_forecast_flood_is_refused_busy_and_a_tiny_step_named_and_the_twin_goes_on(
    tmp_path: Path,
) -> None:
    ep = f"tcp/127.0.0.1:{free_port()}"
    bus = Bus()
    with (
        BoilerTwin(
            "twin", "--boilers", "2", "--listen", ep, "--status-every", "0",
            "--journal", str(tmp_path / "journal.sqlite"), "--max-waiting-forecasts", "2",
        ) as twin,
        zenoh.open(embedded_config(connect=[ep])) as session,
        sensors(ep) as gateway,
    ):  # fmt: skip
        twin.wait_for("twin: ready", START_S)
        session.declare_subscriber(KEYS.states(vessel="aurora"), bus.on_state)
        assert wait_until(lambda: bus.last_status("b1") == "ok", 60.0), twin.output()
        b1 = BoilerId("aurora", "b1")
        # the same bounds as the core and REST, named, before any work
        (r,) = session.get(KEYS.forecast(b1) + "?step_s=0.001", timeout=10.0)
        assert r.err is not None and "step_s" in r.err.payload.to_string()
        # a horizon beyond REST's and the bus schema's ceiling is the horizon's fault
        for params, field in (
            ("horizon_s=1e9", "horizon_s"),
            ("step_s=61;horizon_s=600", "step_s"),
        ):
            (r,) = session.get(KEYS.forecast(b1) + "?" + params, timeout=10.0)
            assert r.err is not None, params
            assert r.err.payload.to_string().startswith(f'{{"error": "{field}: must be at most')
        # a flood of fresh forecasts: every query answered, those beyond the queue "busy"
        handlers = [
            session.get(KEYS.forecast(b1) + f"?horizon_s={600 + k};step_s=0.5", timeout=30.0)
            for k in range(60)
        ]
        replies = [list(h) for h in handlers]
        assert all(len(rs) == 1 for rs in replies)
        busy = [rs[0] for rs in replies if rs[0].err is not None]
        errors = {r.err.payload.to_string() for r in busy}
        assert busy and all("busy" in e for e in errors), errors
        assert len(busy) < 60  # some were answered
        # and the twin goes on: states keep coming
        flooded = time.monotonic()
        assert wait_until(lambda: bus.states_since("b1", flooded) >= 10, 30.0), twin.output()
        gateway.kill()
