"""The gateway side of fail-safe (issue 13): every sample carries the sensors service's
source and a new epoch at each start, and the service declares one liveliness token per
boiler it feeds, which goes at a clean stop and when the process is killed."""

from __future__ import annotations

import signal
import threading
import time

import zenoh

from services.bus import BoilerId, KeySpace, SensorBatch, SensorSample, decode
from services.bus.zenoh_config import decode_sample, embedded_config
from services.sensors.publishing import MemorySink, Wire
from services.sensors.service import build
from services.sensors.settings import SensorSettings
from tests.processes import free_port
from tests.test_sensors_service import Service
from tests.zenoh_helpers import wait_until
from twin_core.plant.onboard import fleet_step

KEYS = KeySpace()


def test_the_wire_writes_the_gateway_identity_as_the_schema_does() -> None:
    setup = build(SensorSettings(boilers=2, seed=1))
    fleet = setup.fleet
    _, samples = fleet_step(fleet, setup.state, setup.noise_rng, setup.faults)
    wire = Wire(fleet.bank.signals, fleet.bank.units, source="gw-1", epoch=2**53 - 1)
    singles, batches = MemorySink(wire), MemorySink(wire, batches=True)
    singles.publish(samples)
    batches.publish(samples)
    assert singles.payloads and batches.payloads
    for _, text in singles.payloads:
        m = decode(text.encode(), SensorSample)
        assert (m.source, m.epoch) == ("gw-1", 2**53 - 1)
    for _, text in batches.payloads:
        b = decode(text.encode(), SensorBatch)
        assert (b.source, b.epoch) == ("gw-1", 2**53 - 1)
        assert all(s.source == "gw-1" for s in b.sensor_samples())
    # without an identity, the payloads are those an older gateway wrote
    plain = MemorySink(Wire(fleet.bank.signals, fleet.bank.units))
    plain.publish(samples)
    assert all('"source"' not in text and '"epoch"' not in text for _, text in plain.payloads)


class Tokens:
    """The liveliness tokens seen alive on a selector, from a liveliness subscriber."""

    def __init__(self) -> None:
        self.lock = threading.Lock()
        self.alive: set[str] = set()
        self.gone: set[str] = set()

    def on_change(self, sample: zenoh.Sample) -> None:
        key = str(sample.key_expr)
        with self.lock:
            if sample.kind == zenoh.SampleKind.PUT:
                self.alive.add(key)
            else:
                self.alive.discard(key)
                self.gone.add(key)

    def now(self) -> set[str]:
        with self.lock:
            return set(self.alive)


def test_one_token_per_boiler_appears_and_goes_when_the_process_is_killed() -> None:
    port = free_port()
    service = Service("--boilers", "2", "--speed", "10", "--listen", f"tcp/127.0.0.1:{port}")
    tokens = Tokens()
    expected = {KEYS.sensor_alive(BoilerId("aurora", b)) for b in ("b1", "b2")}
    epochs: set[tuple[str, int]] = set()
    try:
        service.ready()
        with zenoh.open(embedded_config(connect=[f"tcp/127.0.0.1:{port}"])) as session:
            sub = session.liveliness().declare_subscriber(
                KEYS.sensor_alives(), tokens.on_change, history=True
            )

            def on_sample(sample: zenoh.Sample) -> None:
                m = decode_sample(sample, SensorSample)
                epochs.add((m.source, m.epoch))

            samples = session.declare_subscriber(KEYS.sensors(), on_sample)
            assert wait_until(lambda: tokens.now() == expected, 10.0), tokens.now()
            assert wait_until(lambda: len(epochs) > 0, 10.0)
            service.proc.send_signal(signal.SIGKILL)
            service.proc.wait(timeout=10.0)
            # zenoh notices the lost session (its lease) and drops the tokens
            assert wait_until(lambda: tokens.now() == set(), 15.0), tokens.now()
            assert tokens.gone == expected
            samples.undeclare()
            sub.undeclare()
    finally:
        service.kill()
    ((source, epoch),) = epochs  # one gateway, one start
    assert source.startswith("sensors@") and 0 < epoch < 2**53


def test_the_tokens_go_at_a_clean_stop_and_a_restart_has_a_new_epoch() -> None:
    port = free_port()
    epochs: list[int] = []
    tokens = Tokens()
    with zenoh.open(embedded_config(listen=[f"tcp/127.0.0.1:{port}"])) as session:
        sub = session.liveliness().declare_subscriber(KEYS.sensor_alives(), tokens.on_change)

        def on_sample(sample: zenoh.Sample) -> None:
            m = decode_sample(sample, SensorSample)
            if m.epoch not in epochs:
                epochs.append(m.epoch)

        samples = session.declare_subscriber(KEYS.sensors(), on_sample)
        for start in range(2):
            service = Service(
                "--boilers", "1", "--speed", "10", "--connect", f"tcp/127.0.0.1:{port}"
            )
            try:
                service.ready()
                assert wait_until(lambda: len(tokens.now()) == 1, 10.0)
                assert wait_until(lambda n=start: len(epochs) > n, 10.0)
                time.sleep(0.3)
                assert service.stop(signal.SIGTERM) == 0, service.output()
            finally:
                service.kill()
            assert wait_until(lambda: tokens.now() == set(), 5.0)
        samples.undeclare()
        sub.undeclare()
    assert len(epochs) == 2 and epochs[0] != epochs[1]
