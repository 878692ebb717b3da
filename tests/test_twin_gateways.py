"""Two data-acquisition gateways, out of phase, feeding one twin over real zenoh.

The twin's loop is tuned for a scan that comes as one burst (its doorbell waits for the
rest of the bell's scan); with two gateways, each publishing half the fleet 40 ms apart,
every boiler of both must still get a state for every scan, in order, with nothing lost.
"""

from __future__ import annotations

import threading
import time
from pathlib import Path

import orjson
import zenoh

from services.bus import BoilerId, KeySpace
from services.bus.zenoh_config import JSON, embedded_config
from services.sensors.publishing import Wire
from services.sensors.service import build
from services.sensors.settings import SensorSettings
from tests.processes import START_S, BoilerTwin, free_port
from twin_core.model.rating import SIGNALS, UNITS
from twin_core.plant.onboard import fleet_step

KEYS = KeySpace()
N = 6
GATEWAYS = (range(0, 3), range(3, 6))
"""The boilers each gateway publishes, by index."""
SCANS = 30
PHASE_S = 0.04
"""How long after the first gateway's scan the second publishes its own."""
WARM_UP = 20
"""Scans at most until every boiler's state has come back once (routes complete)."""


def test_two_gateways_out_of_phase_get_a_state_for_every_scan_of_every_boiler(
    tmp_path: Path,
) -> None:
    """In lockstep: each scan's states are awaited before the next scan is sent (the
    twin publishes a boiler's state at its latest time, one per round: two scans in one
    drain would rightly give one state), so a stalled twin slows the test down but does
    not fail it."""
    ep = f"tcp/127.0.0.1:{free_port()}"
    boilers = [BoilerId("aurora", f"b{i + 1}") for i in range(N)]
    index = {KEYS.state(b): i for i, b in enumerate(boilers)}
    states: list[list[float]] = [[] for _ in range(N)]
    cv = threading.Condition()

    def on_state(sample: zenoh.Sample) -> None:
        t = orjson.loads(sample.payload.to_bytes())["t_s"]
        with cv:
            states[index[str(sample.key_expr)]].append(t)
            cv.notify_all()

    def came(t_s: float, timeout_s: float) -> bool:
        """Whether every boiler's state at ``t_s`` comes within ``timeout_s``."""
        with cv:
            return cv.wait_for(lambda: all(s and s[-1] >= t_s for s in states), timeout_s)

    with BoilerTwin(
        "twin", "--boilers", str(N), "--listen", ep, "--lateness", "0", "--state-every", "0",
        "--status-every", "0", "--journal", str(tmp_path / "journal.sqlite"), "--json-summary",
    ) as twin:  # fmt: skip
        twin.wait_for("twin: ready", START_S)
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
            setup = build(SensorSettings(boilers=N, seed=1))
            wire = Wire(SIGNALS, [UNITS[s] for s in SIGNALS])
            plant = setup.state

            def scan() -> tuple[float, int]:
                """One scan of the fleet, half by each gateway PHASE_S apart: (t_s, samples)."""
                nonlocal plant
                plant, samples = fleet_step(setup.fleet, plant, setup.noise_rng, setup.faults)
                messages = dict(wire.batch_messages(samples))
                assert sorted(messages) == list(range(N)), "a boiler without samples in a scan"
                for g, part in enumerate(GATEWAYS):
                    if g:
                        time.sleep(PHASE_S)
                    for i in part:
                        pubs[i].put(messages[i].encode())
                return float(samples.t_s), samples.count

            for _ in range(WARM_UP):  # until every route is complete and the twin is warm
                if came(scan()[0], 2.0):
                    break
            else:
                raise AssertionError(f"no state for every boiler after {WARM_UP} scans")
            with cv:
                before = [len(s) for s in states]
            scan_times: list[float] = []
            sent = 0
            for _ in range(SCANS):
                t_s, count = scan()
                scan_times.append(t_s)
                sent += count
                assert came(t_s, 10.0), f"no state of every boiler for the scan at {t_s} s"
        finally:
            listener.close()  # type: ignore[no-untyped-call]
            for gw in gateways:
                gw.close()  # type: ignore[no-untyped-call]
        assert twin.stop() == 0
        summary = twin.summary()

    # nothing lost once the routes were complete: no sequence gap, every sample accepted
    assert summary["samples"] >= sent, summary
    assert summary["rejected"] == {} and summary["missed"] == 0, summary
    assert set(summary["verdicts"]) == {"accepted"}, summary["verdicts"]
    for i, (got, k) in enumerate(zip(states, before, strict=True)):
        gateway = 1 + (i >= GATEWAYS[1].start)
        assert got == sorted(got), f"b{i + 1}: states out of order"
        assert got[k:] == scan_times, f"b{i + 1} (gateway {gateway}): {got[k:]} for {scan_times}"
