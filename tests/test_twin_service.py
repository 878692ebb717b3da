"""The twin as a process over real zenoh: it follows the sensors, publishes, answers queries,
and counts, reports and survives every kind of bad input."""

from __future__ import annotations

import json
import threading
import time
from collections import defaultdict
from pathlib import Path
from typing import Any

import numpy as np
import zenoh

from services.bus import KeySpace, decode, encode
from services.bus.keys import BoilerId
from services.bus.schemas import (
    AlarmCommand,
    AlarmEvent,
    AlarmList,
    Forecast,
    SensorSample,
    TwinState,
    WhatIfRequest,
)
from services.bus.zenoh_config import JSON, embedded_config
from services.journal.store import Journal
from services.twin.watchdog import MissedWatch
from tests.processes import START_S, BoilerTwin, free_port
from tests.test_live_recording import read_back

KEYS = KeySpace()
B1 = BoilerId("aurora", "b1")


class Listener:
    """States and forecasts per boiler, decoded strictly."""

    def __init__(self) -> None:
        self.lock = threading.Lock()
        self.states: dict[str, list[TwinState]] = defaultdict(list)
        self.forecasts: dict[str, list[Forecast]] = defaultdict(list)

    def on_state(self, sample: zenoh.Sample) -> None:
        msg = decode(sample.payload.to_bytes(), TwinState)
        with self.lock:
            self.states[str(sample.key_expr)].append(msg)

    def on_forecast(self, sample: zenoh.Sample) -> None:
        msg = decode(sample.payload.to_bytes(), Forecast)
        with self.lock:
            self.forecasts[str(sample.key_expr)].append(msg)


def wait_until(cond: Any, timeout_s: float) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if cond():
            return True
        time.sleep(0.05)
    return bool(cond())


def get_all(session: zenoh.Session, selector: str, payload: bytes | None = None) -> list[Any]:
    kwargs: dict[str, Any] = {"timeout": 10.0}
    if payload is not None:
        kwargs.update(payload=payload, encoding=JSON)
    return list(session.get(selector, **kwargs))


def test_the_twin_follows_the_sensors_publishes_and_answers_queries(tmp_path: Path) -> None:
    ep = f"tcp/127.0.0.1:{free_port()}"
    rrd = tmp_path / "twin.rrd"
    common = ("--status-every", "0", "--json-summary")
    journal = ("--journal", str(tmp_path / "journal.sqlite"))  # not the repository's out/
    with BoilerTwin(
        "twin", "--boilers", "2", "--listen", ep, "--rrd", str(rrd), "--horizon", "120",
        *journal, *common,
    ) as twin:  # fmt: skip
        twin.wait_for("twin: ready", START_S)
        listener = Listener()
        with zenoh.open(embedded_config(connect=[ep])) as session:
            session.declare_subscriber(KEYS.states(vessel="aurora"), listener.on_state)
            session.declare_subscriber(KEYS.forecasts(vessel="aurora"), listener.on_forecast)
            with BoilerTwin(
                "sensors",
                "--boilers",
                "2",
                "--connect",
                ep,
                "--speed",
                "10",
                "--duration",
                "60",
                *common,
            ) as sensors:
                ok = wait_until(
                    lambda: (
                        len(listener.forecasts) == 2
                        and all(s and s[-1].status == "ok" for s in listener.states.values())
                        and len(listener.states) == 2
                    ),
                    60.0,
                )
                assert ok, twin.output()
                # latest state of every boiler, by a wildcard get
                replies = get_all(session, KEYS.states(vessel="aurora"))
                got = {
                    str(r.ok.key_expr): decode(r.ok.payload.to_bytes(), TwinState) for r in replies
                }
                assert sorted(got) == [KEYS.state(BoilerId("aurora", b)) for b in ("b1", "b2")]
                st = got[KEYS.state(B1)]
                p = st.states["drum_pressure"]
                assert st.model == "seed" and p.unit == "bar(g)" and 0 < p.std < 0.05
                assert set(st.input_age_s) >= {"drum_pressure", "level_a", "fuel_valve"}
                # a fresh forecast with its own horizon
                (r,) = get_all(session, KEYS.forecast(B1) + "?horizon_s=60")
                fc = decode(r.ok.payload.to_bytes(), Forecast)
                assert fc.horizon_s == 60 and abs(fc.t_s[-1] - fc.issued_t_s - 60) < 1e-9
                assert {"drum_pressure", "drum_level", "steam_valve"} <= set(fc.signals)
                # what-if: the steam valve follows the plan, the governors act
                req = WhatIfRequest(
                    horizon_s=120.0,
                    inputs={"steam_valve": {"times_s": [0.0, 30.0], "values": [40.0, 80.0]}},
                )
                (r,) = get_all(session, KEYS.forecast(B1), encode(req))
                wf = decode(r.ok.payload.to_bytes(), Forecast)
                assert wf.assumption == "plan+governors"
                steam = np.array(wf.signals["steam_valve"].mean)
                lead = np.round(np.array(wf.t_s) - wf.issued_t_s, 6)
                assert np.allclose(steam[lead < 30], 40.0) and np.allclose(steam[lead >= 30], 80.0)
                # more steam drawn with the same governors: pressure ends lower than if held
                base = np.array(fc.signals["drum_pressure"].mean)
                assert np.array(wf.signals["drum_pressure"].mean)[len(base) - 1] != base[-1]
                # bad requests are answered with an error naming what is wrong
                (r,) = get_all(session, KEYS.forecast(B1) + "?horizon_s=abc")
                assert r.err is not None and "horizon_s" in r.err.payload.to_string()
                (r,) = get_all(session, KEYS.forecast(B1), b'{"schema": "boiler-twin/what-if/1"')
                assert r.err is not None and "invalid_json" in r.err.payload.to_string()
                # one liveliness token per boiler served
                alive = list(session.liveliness().get(KEYS.alives(vessel="aurora"), timeout=5.0))
                assert sorted(str(a.ok.key_expr) for a in alive) == [
                    KEYS.alive(BoilerId("aurora", b)) for b in ("b1", "b2")
                ]
                assert sensors.wait(60.0) == 0
        assert twin.stop() == 0
        summary = twin.summary()
    assert summary["rejected"] == {} and summary["verdicts"]["accepted"] > 1000
    assert summary["missed"] == 0 and summary["queries"] >= 5
    rows, timelines = read_back(rrd)
    assert "sensor_time" in timelines
    root = "/fleet/aurora/b1"
    for entity in (
        f"{root}/sensor/drum_pressure",
        f"{root}/twin/state/drum_pressure/mean",
        f"{root}/twin/state/drum_level/upper",
        f"{root}/twin/forecast/drum_level/curve/mean",
    ):
        assert rows.get(entity, 0) > 0, sorted(rows)


def sample(signal: str, unit: str, t_s: float, seq: int, value: float = 0.0) -> bytes:
    return encode(SensorSample(signal=signal, value=value, unit=unit, t_s=t_s, seq=seq))


def test_late_out_of_order_duplicated_missing_and_malformed_samples_are_counted(
    tmp_path: Path,
) -> None:
    ep = f"tcp/127.0.0.1:{free_port()}"
    args = ("--boilers", "1", "--listen", ep, "--lateness", "0.5", "--status-every", "0")
    journal = ("--journal", str(tmp_path / "journal.sqlite"))  # not the repository's out/
    with BoilerTwin("twin", *args, *journal, "--json-summary") as twin:
        twin.wait_for("twin: ready", START_S)
        with zenoh.open(embedded_config(connect=[ep])) as session:
            time.sleep(0.5)  # let the twin's subscriber be known
            key = KEYS.sensor(B1, "drum_pressure")
            pub = session.declare_publisher(
                key, encoding=JSON, congestion_control=zenoh.CongestionControl.BLOCK
            )
            seq = 0
            for k in range(20):  # 2 s of good samples, 10 Hz
                pub.put(sample("drum_pressure", "bar(g)", 0.1 * k, seq, 16.0))
                seq += 1
            pub.put(sample("drum_pressure", "bar(g)", 1.85, seq + 1, 16.0))  # out of order:
            pub.put(sample("drum_pressure", "bar(g)", 1.80, seq, 16.0))  # within the window
            seq += 2
            pub.put(sample("drum_pressure", "bar(g)", 1.80, seq - 2, 16.0))  # duplicate
            pub.put(sample("drum_pressure", "bar(g)", 3.0, seq + 3, 16.0))  # 3 missed, releases
            time.sleep(0.5)  # the twin applies up to 2.5 s
            pub.put(sample("drum_pressure", "bar(g)", 1.0, seq + 4, 16.0))  # too late
            pub.put(sample("drum_pressure", "bar(g)", 500.0, seq + 5, 16.0))  # future
            bad = [
                b"not json",
                b'{"schema": "boiler-twin/sensor-sample/1", "signal": "drum_pressure"}',
                b'{"schema":"boiler-twin/sensor-sample/1","signal":"drum_pressure","value":NaN,'
                b'"unit":"bar(g)","t_s":3.1,"seq":99,"quality":[]}',
                b'{"schema":"boiler-twin/sensor-sample/9","signal":"drum_pressure","value":1,'
                b'"unit":"bar(g)","t_s":3.1,"seq":99,"quality":[]}',
            ]
            for payload in bad:
                pub.put(payload)
            session.put(key, sample("drum_pressure", "mm", 3.1, 200), encoding=JSON)  # unit
            session.put(key, sample("level_a", "mm", 3.1, 201), encoding=JSON)  # key mismatch
            session.put(  # a boiler it does not serve: not even delivered to it
                KEYS.sensor(BoilerId("aurora", "b9"), "drum_pressure"),
                sample("drum_pressure", "bar(g)", 3.1, 0),
                encoding=JSON,
            )
            session.put(
                key, sample("drum_pressure", "bar(g)", 3.2, 300), encoding=zenoh.Encoding.TEXT_PLAIN
            )
            # the twin survived all of it: it still answers with a state
            assert wait_until(lambda: bool(get_all(session, KEYS.state(B1))), 10.0)
            (r,) = get_all(session, KEYS.state(B1))
            assert decode(r.ok.payload.to_bytes(), TwinState).t_s >= 1.8
            time.sleep(0.5)
        assert twin.stop() == 0
        summary = twin.summary()
    v = summary["verdicts"]
    assert v["duplicate"] == 1 and v["too_late"] == 1 and v["future"] == 1
    assert v["out_of_order"] == 1
    assert summary["missed"] == 3
    # the gap is said while it happens, not only at the end
    line = "twin: warning: 3 samples missed (sequence gaps) since the last look, aurora/b1 3"
    assert line in twin.output() and any(w.startswith(line) for w in summary["warnings"])
    rejected = summary["rejected"]
    assert rejected == {
        "invalid_json": 1,
        "missing_field": 1,
        "non_finite": 1,
        "unknown_schema_version": 1,
        "unit_mismatch": 1,
        "key_mismatch": 1,
        "wrong_encoding": 1,
    }, json.dumps(rejected)


def test_alarms_are_raised_journaled_published_acknowledged_and_survive_a_sigkill(
    tmp_path: Path,
) -> None:
    ep = f"tcp/127.0.0.1:{free_port()}"
    journal = tmp_path / "journal.sqlite"
    twin_args = ("--boilers", "2", "--listen", ep, "--journal", str(journal), "--status-every", "0")
    events: list[AlarmEvent] = []
    lock = threading.Lock()

    def on_alarm(sample: zenoh.Sample) -> None:
        with lock:
            events.append(decode(sample.payload.to_bytes(), AlarmEvent))

    def leak_events() -> list[AlarmEvent]:
        with lock:
            return [e for e in events if e.alarm == "STEAM_LEAK"]

    b2 = BoilerId("aurora", "b2")
    twin = BoilerTwin("twin", *twin_args)
    try:
        twin.wait_for("twin: ready", START_S)
        with zenoh.open(embedded_config(connect=[ep])) as session:
            session.declare_subscriber(KEYS.alarms(vessel="aurora"), on_alarm)
            with BoilerTwin(
                "sensors", "--boilers", "2", "--connect", ep, "--speed", "10",
                "--duration", "400", "--status-every", "0",
                "--fault", "steam_leak,start=60,magnitude=0.08,boiler=b2",
            ):  # fmt: skip
                assert wait_until(lambda: bool(leak_events()), 60.0), twin.output()
                raised = leak_events()[0]
                assert raised.state == "unack" and raised.t_s > 60.0 and raised.priority
                # the twin's list has it, and an acknowledgement by a named user goes through
                (r,) = get_all(session, KEYS.alarm_list(b2))
                listed = decode(r.ok.payload.to_bytes(), AlarmList)
                assert "STEAM_LEAK" in [a.alarm for a in listed.alarms]
                ack = AlarmCommand(
                    action="ack", alarm="STEAM_LEAK", user="c.engineer", comment="leak checked"
                )
                (r,) = get_all(session, KEYS.alarm_list(b2), encode(ack))
                assert r.ok is not None, twin.output()
                acked = decode(r.ok.payload.to_bytes(), AlarmEvent)
                assert acked.state == "acked" and acked.user == "c.engineer"
                # a refused command names its field
                bad = AlarmCommand(action="ack", alarm="NO_SUCH_TAG", user="c.engineer")
                (r,) = get_all(session, KEYS.alarm_list(b2), encode(bad))
                assert r.err is not None and "alarm" in r.err.payload.to_string()
                assert wait_until(lambda: any(e.state == "acked" for e in leak_events()), 10.0)
                # kill the twin outright: whatever was published was journaled first
                twin.proc.kill()
                twin.wait(10.0)
                with lock:
                    published = list(events)
                rows = Journal(journal, readonly=True)
                assert rows.count() >= len(published)
                journaled = {
                    (e.event.alarm, e.event.state, e.event.t_s) for e in rows.history(limit=10_000)
                }
                assert {(e.alarm, e.state, e.t_s) for e in published} <= journaled
            # restarted on the same journal, with the sensors stopped (a new filter, fed,
            # would begin to judge the leak afresh), it knows the alarm is active and
            # acknowledged
            twin = BoilerTwin("twin", *twin_args)
            twin.wait_for("twin: ready", START_S)
            assert "restored" in twin.output()
        with zenoh.open(embedded_config(connect=[ep])) as again:
            time.sleep(0.5)  # let the new session learn of the twin's queryables
            (r,) = get_all(again, KEYS.alarm_list(b2))
        after = {a.alarm: a for a in decode(r.ok.payload.to_bytes(), AlarmList).alarms}
        assert after["STEAM_LEAK"].state == "acked"
        assert after["STEAM_LEAK"].acked_by == "c.engineer"
        assert twin.stop() == 0
    finally:
        twin.__exit__(None, None, None)


def test_missed_samples_are_warned_of_at_most_every_ten_seconds() -> None:
    watch = MissedWatch(["v/b1", "v/b2"], started=100.0, every_s=10.0)
    assert watch.check(np.array([0, 0]), 100.0) is None  # nothing missed
    line = watch.check(np.array([5, 0]), 101.0)
    assert line is not None and "5 samples missed" in line and "v/b1 5" in line
    assert "v/b2" not in line
    assert watch.check(np.array([9, 2]), 105.0) is None  # within 10 s of the last
    line = watch.check(np.array([9, 2]), 111.5)  # the 4 + 2 since, not the 11 in all
    assert line is not None and "6 samples missed" in line and "v/b1 4, v/b2 2" in line
    assert watch.check(np.array([8, 2]), 130.0) is None  # a gap filled late: none new
    assert len(watch.warnings) == 2
