"""Two data-acquisition gateways, out of phase, feeding one twin over real zenoh.

The twin's loop is tuned for a scan that comes as one burst (its doorbell waits for the
rest of the bell's scan); with two gateways, each publishing half the fleet 40 ms apart,
every boiler of both must still get a state for every scan, in order, with nothing lost.
"""

from __future__ import annotations

import threading
import time

import orjson
import zenoh

from services.bus import BoilerId, KeySpace
from services.bus.zenoh_config import JSON, embedded_config
from services.sensors.publishing import Wire
from services.sensors.service import build
from services.sensors.settings import SensorSettings
from tests.processes import BoilerTwin, free_port
from twin_core.onboard import fleet_step
from twin_core.rating import SIGNALS, UNITS

KEYS = KeySpace()
N = 6
GATEWAYS = (range(0, 3), range(3, 6))
"""The boilers each gateway publishes, by index."""
SCANS = 30
SCAN_S = 0.1
PHASE_S = 0.04
"""How long after the first gateway's scan the second publishes its own."""


def test_two_gateways_out_of_phase_get_a_state_for_every_scan_of_every_boiler() -> None:
    ep = f"tcp/127.0.0.1:{free_port()}"
    boilers = [BoilerId("aurora", f"b{i + 1}") for i in range(N)]
    index = {KEYS.state(b): i for i, b in enumerate(boilers)}
    states: list[list[float]] = [[] for _ in range(N)]
    lock = threading.Lock()

    def on_state(sample: zenoh.Sample) -> None:
        t = orjson.loads(sample.payload.to_bytes())["t_s"]
        with lock:
            states[index[str(sample.key_expr)]].append(t)

    with BoilerTwin(
        "twin", "--boilers", str(N), "--listen", ep, "--lateness", "0", "--state-every", "0",
        "--status-every", "0", "--json-summary",
    ) as twin:  # fmt: skip
        twin.wait_for("twin: ready")
        gateways = [zenoh.open(embedded_config(connect=[ep])) for _ in GATEWAYS]
        listener = zenoh.open(embedded_config(connect=[ep]))
        try:
            listener.declare_subscriber(KEYS.states(vessel="aurora"), on_state)
            pubs = {
                i: gw.declare_publisher(
                    KEYS.sensor_batch(boilers[i]),
                    encoding=JSON,
                    congestion_control=zenoh.CongestionControl.BLOCK,
                )
                for gw, part in zip(gateways, GATEWAYS, strict=True)
                for i in part
            }
            time.sleep(1.0)  # the twin's subscribers known to the gateways
            setup = build(SensorSettings(boilers=N, seed=1))
            wire = Wire(SIGNALS, [UNITS[s] for s in SIGNALS])
            plant = setup.state
            scan_times: list[float] = []
            sent = 0
            start = time.perf_counter()
            for k in range(SCANS):
                plant, samples = fleet_step(setup.fleet, plant, setup.noise_rng, setup.faults)
                scan_times.append(float(samples.t_s))
                sent += samples.count
                messages = dict(wire.batch_messages(samples))
                assert sorted(messages) == list(range(N)), "a boiler without samples in a scan"
                for g, part in enumerate(GATEWAYS):
                    time.sleep(max(0.0, start + k * SCAN_S + g * PHASE_S - time.perf_counter()))
                    for i in part:
                        pubs[i].put(messages[i].encode())
            deadline = time.monotonic() + 10.0
            while time.monotonic() < deadline:
                with lock:
                    if all(s and s[-1] >= scan_times[-1] for s in states):
                        break
                time.sleep(0.05)
        finally:
            listener.close()  # type: ignore[no-untyped-call]
            for gw in gateways:
                gw.close()  # type: ignore[no-untyped-call]
        assert twin.stop() == 0
        summary = twin.summary()

    assert summary["samples"] == sent, summary
    assert summary["rejected"] == {} and summary["missed"] == 0, summary
    assert set(summary["verdicts"]) == {"accepted"}, summary["verdicts"]
    for i, got in enumerate(states):
        # a state for every scan once the boiler is initialized (its first scan), in order
        assert got == sorted(got), f"b{i + 1}: states out of order"
        assert set(got) <= set(scan_times), f"b{i + 1}: a state at no scan's time"
        missing = [t for t in scan_times[1:] if t not in set(got)]
        assert not missing, f"b{i + 1} (gateway {1 + (i >= 3)}): no state for scans at {missing}"
