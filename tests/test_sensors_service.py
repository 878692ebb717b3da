"""``boiler-twin sensors`` as a process on real zenoh sessions (loopback only): every signal
of every boiler at its rate with gapless sequence numbers, faults injected at runtime and
their ground truth, bad commands rejected and counted, batches through a router, history
for a late subscriber, and a clean exit with a summary on SIGTERM / SIGINT."""

from __future__ import annotations

import itertools
import json
import signal
import threading
import time
from collections import defaultdict
from pathlib import Path

import pytest
import zenoh
import zenoh.ext

from services.bus import (
    BoilerId,
    DecodeError,
    FaultCommand,
    FaultTruth,
    KeySpace,
    RejectCounter,
    SensorBatch,
    SensorSample,
    encode,
)
from services.bus.zenoh_config import JSON, decode_sample, embedded_config, fleet_config, put_json
from tests.processes import BoilerTwin, free_port
from tests.zenoh_helpers import Child, wait_until
from twin_core.model.rating import SIGNALS

REPO = Path(__file__).resolve().parents[1]
KEYS = KeySpace()
RATE_HZ = {s: (10.0 if s in ("drum_pressure", "level_a", "level_b") else 2.0) for s in SIGNALS}


def client_file(folder: Path, endpoint: str) -> Path:
    """A zenoh config file of a client of the router at ``endpoint``, as the fleet
    deployment gives each service (deploy/zenoh-client.json5)."""
    path = folder / "client.json5"
    path.write_text(
        json.dumps(
            {
                "mode": "client",
                "connect": {"endpoints": [endpoint]},
                "scouting": {"multicast": {"enabled": False}},
            }
        )
    )
    return path


class Service(BoilerTwin):
    """``python -m boiler_twin sensors ARGS`` (no status lines) as a process."""

    def __init__(self, *args: str) -> None:
        super().__init__("sensors", "--status-every", "0", *args)

    def ready(self, timeout_s: float = 15.0) -> str:
        return self.wait_for("sensors: ready:", timeout_s)

    def stop(self, sig: signal.Signals = signal.SIGTERM, timeout_s: float = 30.0) -> int:
        # 30 s: once (a clean-clone CI run, 2026-12-18) a SIGTERM took over 10 s here,
        # right after the test's session had closed, not reproduced since (a put held by
        # congestion control BLOCK towards the closing peer, possibly)
        return super().stop(sig, timeout_s)


class Collector:
    """Sensor samples (and batches) per key, decoded strictly, with rejects counted."""

    def __init__(self) -> None:
        self.lock = threading.Lock()
        self.by_key: dict[str, list[SensorSample]] = defaultdict(list)
        self.rejects = RejectCounter()
        self.mismatched = 0

    def on_sample(self, sample: zenoh.Sample) -> None:
        key = str(sample.key_expr)
        try:
            message = decode_sample(sample, SensorSample)
        except DecodeError as err:
            self.rejects.record(err)
            return
        with self.lock:
            self.mismatched += key.rsplit("/", 1)[-1] != message.signal
            self.by_key[key].append(message)

    def on_batch(self, sample: zenoh.Sample) -> None:
        boiler = str(sample.key_expr).rsplit("/", 2)[0]
        try:
            batch = decode_sample(sample, SensorBatch)
        except DecodeError as err:
            self.rejects.record(err)
            return
        with self.lock:
            for m in batch.sensor_samples():
                self.by_key[f"{boiler}/sensor/{m.signal}"].append(m)

    def snapshot(self) -> dict[str, list[SensorSample]]:
        with self.lock:
            return {k: list(v) for k, v in self.by_key.items()}


def check_rates_and_sequences(data: dict[str, list[SensorSample]], boilers: int) -> None:
    """Every signal of every boiler, gapless seq after the first sample received, and
    the configured rate within ±10 % over the sensor-time window all keys cover."""
    expected = {f"fleet/aurora/b{n}/sensor/{s}" for n in range(1, boilers + 1) for s in SIGNALS}
    assert set(data) == expected
    start = max(v[0].t_s for v in data.values()) + 1.0
    end = min(v[-1].t_s for v in data.values())
    assert end - start >= 10.0, f"only {end - start:.1f} s of sensor time in common"
    for key, samples in data.items():
        seqs = [m.seq for m in samples]
        assert all(b == a + 1 for a, b in itertools.pairwise(seqs)), key
        assert all(b.t_s > a.t_s for a, b in itertools.pairwise(samples)), key
        n = sum(start <= m.t_s < end for m in samples)
        rate = RATE_HZ[key.rsplit("/", 1)[-1]]
        assert n == pytest.approx(rate * (end - start), rel=0.10), key


def test_every_signal_of_every_boiler_arrives_at_its_rate_and_sigterm_exits_cleanly() -> None:
    port = free_port()
    service = Service("--boilers", "3", "--speed", "10", "--seed", "3", "--json-summary",
                      "--listen", f"tcp/127.0.0.1:{port}")  # fmt: skip
    collector = Collector()
    try:
        service.ready()
        with zenoh.open(embedded_config(connect=[f"tcp/127.0.0.1:{port}"])) as session:
            sub = session.declare_subscriber(KEYS.sensors(), collector.on_sample)
            assert wait_until(lambda: len(collector.snapshot()) == 21, 10.0)
            time.sleep(3.0)  # 30 s of sensor time
            sub.undeclare()
        rc = service.stop(signal.SIGTERM)
    finally:
        service.kill()
    assert rc == 0, service.stderr
    assert collector.rejects.total == 0 and collector.mismatched == 0
    data = collector.snapshot()
    check_rates_and_sequences(data, 3)
    summary = service.summary()
    assert summary["stopped_by"] == "SIGTERM" and summary["boilers"] == 3
    for s in SIGNALS:
        received = sum(len(v) for k, v in data.items() if k.endswith(f"/{s}"))
        assert summary["samples"][s] >= received
    assert summary["achieved_speed"] == pytest.approx(10.0, rel=0.2)


def test_faults_injected_over_zenoh_show_in_the_stream_and_bad_commands_are_counted() -> None:
    port = free_port()
    service = Service("--boilers", "2", "--speed", "10", "--json-summary",
                      "--listen", f"tcp/127.0.0.1:{port}")  # fmt: skip
    collector = Collector()
    truths: list[FaultTruth] = []
    try:
        service.ready()
        with zenoh.open(embedded_config(connect=[f"tcp/127.0.0.1:{port}"])) as session:
            sub = session.declare_subscriber(KEYS.sensors(), collector.on_sample)
            tsub = session.declare_subscriber(
                KEYS.truths(), lambda s: truths.append(decode_sample(s, FaultTruth))
            )
            level_a = "fleet/aurora/b2/sensor/level_a"
            assert wait_until(lambda: len(collector.snapshot().get(level_a, [])) > 10, 10.0)
            command = FaultCommand(fault_id="lt1", kind="stuck", target="level_a", start_s=0.0)
            put_json(session, KEYS.fault(BoilerId("aurora", "b2")), command)
            assert wait_until(lambda: any(t.fault_id == "lt1" and t.active for t in truths), 5.0)
            onset = next(t.t_s for t in truths if t.fault_id == "lt1" and t.active)
            # malformed: not JSON (a put), and a target that does not exist (a get, answered)
            session.put("fleet/aurora/b1/sim/fault", b"{not json", encoding=JSON)
            bad = command.model_copy(update={"fault_id": "lt9", "target": "level_z"})
            replies = list(
                session.get(
                    "fleet/aurora/b1/sim/fault", payload=encode(bad), encoding=JSON, timeout=5
                )
            )
            assert len(replies) == 1 and replies[0].err is not None
            reply = json.loads(replies[0].err.payload.to_bytes())
            assert reply["reason"] == "invalid_value" and reply["field"] == "target"
            # the simulator is alive: samples keep coming after the bad commands
            n = len(collector.snapshot()[level_a])
            assert wait_until(lambda: len(collector.snapshot()[level_a]) > n + 20, 5.0)
            # a late reader asks for the truth of every fault
            late = [
                decode_sample(r.ok, FaultTruth)
                for r in session.get(KEYS.truths(), timeout=5)
                if r.ok
            ]
            assert [(t.fault_id, t.active) for t in late] == [("lt1", True)]
            sub.undeclare()
            tsub.undeclare()
        rc = service.stop(signal.SIGINT)
    finally:
        service.kill()
    assert rc == 0, service.stderr
    data = collector.snapshot()
    stuck = [m.value for m in data["fleet/aurora/b2/sensor/level_a"] if m.t_s > onset]
    healthy = [m.value for m in data["fleet/aurora/b1/sensor/level_a"] if m.t_s > onset]
    assert len(stuck) > 20 and len(set(stuck)) == 1
    assert len(set(healthy)) > 3
    summary = service.summary()
    assert summary["stopped_by"] == "SIGINT"
    assert summary["commands_accepted"] == 1
    assert summary["commands_rejected"] == {"invalid_json": 1, "invalid_value": 1}
    assert [(f["boiler"], f["fault_id"], f["active"]) for f in summary["faults"]] == [
        ("b2", "lt1", True)
    ]
    assert any("rejected fault command" in line for line in service.stderr)


def test_batches_through_a_router_with_the_services_as_its_clients(tmp_path: Path) -> None:
    with Child("router", "tcp/127.0.0.1:0") as router:
        endpoint = router.expect("READY", 10.0)
        config = client_file(tmp_path, endpoint)
        collector = Collector()
        with zenoh.open(fleet_config([endpoint])) as session:
            sub = session.declare_subscriber(KEYS.sensor_batches(), collector.on_batch)
            service = Service("--boilers", "2", "--speed", "10", "--batch", "--json-summary",
                              "--fault", "bias:level_b,magnitude=50,boiler=b1",
                              "--zenoh-config", str(config))  # fmt: skip
            try:
                service.ready()
                assert wait_until(lambda: len(collector.snapshot()) == 14, 10.0)
                time.sleep(2.5)
                rc = service.stop(signal.SIGTERM)
            finally:
                service.kill()
            sub.undeclare()
    assert rc == 0, service.stderr
    data = collector.snapshot()
    check_rates_and_sequences(data, 2)
    # the bias, on the transmitter no governor reads (on level_a the feed governor would
    # take it for a real level and move the true level instead)
    b1 = [m.value for m in data["fleet/aurora/b1/sensor/level_b"]]
    b2 = [m.value for m in data["fleet/aurora/b2/sensor/level_b"]]
    assert sum(b1) / len(b1) - sum(b2) / len(b2) == pytest.approx(50.0, abs=10.0)
    summary = service.summary()
    assert summary["messages"] < sum(summary["samples"].values())  # batched


def test_a_late_advanced_subscriber_recovers_the_history() -> None:
    port = free_port()
    service = Service("--boilers", "1", "--speed", "10", "--history", "30", "--json-summary",
                      "--listen", f"tcp/127.0.0.1:{port}")  # fmt: skip
    received: list[tuple[float, int]] = []
    try:
        service.ready()
        time.sleep(1.5)  # 15 s of sensor time before anyone listens
        with zenoh.open(embedded_config(connect=[f"tcp/127.0.0.1:{port}"])) as session:
            joined = time.monotonic()
            sub = zenoh.ext.declare_advanced_subscriber(
                session,
                "fleet/aurora/b1/sensor/level_a",
                lambda s: received.append(
                    (time.monotonic() - joined, decode_sample(s, SensorSample).seq)
                ),
                history=zenoh.ext.HistoryConfig(detect_late_publishers=True, max_samples=30),
                recovery=zenoh.ext.RecoveryConfig(heartbeat=True),
            )
            assert wait_until(lambda: len(received) >= 40, 10.0)
            sub.undeclare()
        rc = service.stop()
    finally:
        service.kill()
    assert rc == 0
    seqs = [s for _, s in received]
    assert seqs == list(range(seqs[0], seqs[0] + len(seqs)))
    assert seqs[0] > 0
    # the cached 30 came at once: live, 0.1 s of wall brings 10 (10 Hz at speed 10)
    assert sum(t - received[0][0] < 0.1 for t, _ in received) >= 25


@pytest.mark.timeout(60)
def test_sigterm_ends_the_run_even_when_a_subscriber_has_stopped_reading(tmp_path: Path) -> None:
    """Under congestion control BLOCK a subscriber that stops reading (here: SIGSTOP)
    stalls the puts to it until zenoh gives up on its link (``wait_before_close``, set to
    0.5 s in the config file; 5 s by default); SIGTERM still ends the run with exit 0
    and a summary, whatever the close of the session reports."""
    with Child("subscribe", "tcp/127.0.0.1:0", str(10**9), "120") as subscriber:
        endpoint = subscriber.expect("READY", 10.0)
        config = tmp_path / "peer.json5"
        block = {"block": {"wait_before_close": 500_000}}  # µs
        config.write_text(
            json.dumps(
                {
                    "mode": "peer",
                    "connect": {"endpoints": [endpoint]},
                    "listen": {"endpoints": []},
                    "scouting": {"multicast": {"enabled": False}},
                    "transport": {"link": {"tx": {"queue": {"congestion_control": block}}}},
                }
            )
        )
        service = Service("--boilers", "20", "--speed", "10", "--json-summary",
                          "--zenoh-config", str(config))  # fmt: skip
        try:
            service.ready()
            time.sleep(1.0)
            subscriber.proc.send_signal(signal.SIGSTOP)
            try:
                time.sleep(1.5)  # the puts to it fill the queues and block
                started = time.monotonic()
                rc = service.stop(signal.SIGTERM, timeout_s=40.0)
                took = time.monotonic() - started
            finally:
                subscriber.proc.send_signal(signal.SIGCONT)
                subscriber.proc.terminate()  # it would wait for samples it will not get
        finally:
            service.kill()
    assert rc == 0, service.stderr
    summary = service.summary()
    assert summary["stopped_by"] == "SIGTERM" and summary["sensor_time_s"] > 10.0
    assert all(p.startswith("closing the zenoh session") for p in summary["problems"])
    assert took < 40.0, took
