"""Bus benchmark: the sensors service's publishing path against bare zenoh, same payloads.

    .venv/bin/python bench/bus.py                 # 1,000 boilers, about 2 minutes on 2 cores
    .venv/bin/python bench/bus.py --boilers 100 --steps 30 --paced-s 5   # a smoke run
    .venv/bin/python bench/bus.py --router        # also every row through a zenoh router

A subscriber runs in a second process (an embedded peer listening on 127.0.0.1, as a
twin would) and counts every sample it receives by boiler and signal, checking that each
signal's sequence numbers follow on without a gap. With ``--router``, every row is also
measured through a Python router process (``services.bus.router``, standing in for
zenohd), the subscriber and the publishers its clients (``--connect`` alone, the
services' default mode), in the same run. This process publishes to it, in turn:

* **bare zenoh**: a tight loop of ``Publisher.put`` over payloads built beforehand by the
  sensors service's own wire code (``services.sensors.publishing.Wire``) from a simulated
  fleet: the same keys, the same bytes, congestion control BLOCK, nothing else to do;
* **service**: ``services.sensors.service.main``, the loop ``boiler-twin sensors`` runs
  (the fleet stepped by twin_core, governors, sensors, the JSON written, one put per
  sample or one batch per boiler and step), unpaced (``speed`` 10⁶) so it goes as fast
  as it can;
* **service, paced**: the same at ``speed`` 1, i.e. every sensor of every boiler at its
  full rate in real time (10 Hz pressure and levels, 2 Hz valves and steam flow: 38
  samples/s per boiler), for ``--paced-s`` seconds: does it keep up, on how much CPU.

Each with one message per sample and with batches (one ``SensorBatch`` per boiler and
step). "published" is samples put per second of the publishing loop, "received" samples
per second between the subscriber's first and last arrival; "lost" counts every sample
published but not received, and "gaps" the sequence numbers missing at the subscriber,
so no sample goes missing unseen. The ratios compare each service row with the bare row
of the same message kind, measured in the same run; each unpaced row is the best of
``--repeat`` runs.
"""

from __future__ import annotations

import argparse
import contextlib
import io
import json
import os
import re
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from functools import partial
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import numpy as np  # noqa: E402
import zenoh  # noqa: E402

from services.bus import KeySpace  # noqa: E402
from services.bus.router import RouterProcess  # noqa: E402
from services.bus.zenoh_config import (  # noqa: E402
    JSON,
    bound_endpoints,
    embedded_config,
    fleet_config,
    wait_for_connection,
)
from services.sensors.publishing import Wire  # noqa: E402
from services.sensors.service import build  # noqa: E402
from services.sensors.service import main as run_service  # noqa: E402
from services.sensors.settings import SensorSettings  # noqa: E402
from twin_core.plant.onboard import fleet_step  # noqa: E402

SETTLE_S = 0.5
"""As the service: after connecting, before the first put (stack-notes)."""
READING = re.compile(rb'"signal":"([^"]+)".*?"seq":(\d+)')


# -- the subscriber (a child process) ------------------------------------------------


class Tally:
    """Samples received per (boiler, signal), with sequence gaps; thread-safe."""

    def __init__(self) -> None:
        self.lock = threading.Lock()
        self.reset()

    def reset(self) -> None:
        self.last: dict[tuple[bytes, bytes], int] = {}
        self.samples = 0
        self.messages = 0
        self.gaps = 0  # sequence numbers skipped
        self.disorder = 0  # a sequence number not after the last
        self.first_s = 0.0
        self.last_s = 0.0

    def on_sample(self, sample: zenoh.Sample) -> None:
        now = time.perf_counter()
        boiler = str(sample.key_expr).split("/")[2].encode()
        readings = READING.findall(sample.payload.to_bytes())
        with self.lock:
            if not self.messages:
                self.first_s = now
            self.last_s = now
            self.messages += 1
            self.samples += len(readings)
            for signal, seq_text in readings:
                key = (boiler, signal)
                seq = int(seq_text)
                last = self.last.get(key)
                if last is not None:
                    if seq > last + 1:
                        self.gaps += seq - last - 1
                    elif seq <= last:
                        self.disorder += 1
                self.last[key] = seq

    def report(self) -> dict[str, Any]:
        with self.lock:
            span = self.last_s - self.first_s
            return {
                "samples": self.samples,
                "messages": self.messages,
                "gaps": self.gaps,
                "disorder": self.disorder,
                "keys": len(self.last),
                "span_s": span,
            }


def subscriber(router: str | None) -> int:
    """Listen on loopback (or be a client of ``router``), subscribe to every sensor key
    and batch; answer RESET and REPORT on stdin until it closes."""
    tally = Tally()
    keys = KeySpace()
    config = (
        embedded_config(listen=["tcp/127.0.0.1:0"], admin_space=True)
        if router is None
        else fleet_config([router])
    )
    with zenoh.open(config) as session:
        session.declare_subscriber(keys.sensors(), tally.on_sample)
        session.declare_subscriber(keys.sensor_batches(), tally.on_sample)
        endpoint = bound_endpoints(session)[0] if router is None else router
        print(f"READY {endpoint}", flush=True)
        for line in sys.stdin:
            if line.strip() == "RESET":
                with tally.lock:
                    tally.reset()
                print("OK", flush=True)
            elif line.strip() == "REPORT":
                print(json.dumps(tally.report()), flush=True)
    return 0


class Subscriber:
    """The subscriber process, driven over its stdin and stdout."""

    def __init__(self, router: str | None = None) -> None:
        env = {**os.environ, "PYTHONUNBUFFERED": "1"}
        self.router = router
        via = [] if router is None else ["--connect", router]
        self.proc = subprocess.Popen(
            [sys.executable, __file__, "--role", "subscriber", *via],
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            text=True,
            env=env,
        )
        self.endpoint = self._line().removeprefix("READY ").strip()

    def _line(self) -> str:
        assert self.proc.stdout is not None
        line = self.proc.stdout.readline()
        if not line:
            raise RuntimeError("the subscriber process ended")
        return line

    def _ask(self, what: str) -> str:
        assert self.proc.stdin is not None
        self.proc.stdin.write(what + "\n")
        self.proc.stdin.flush()
        return self._line()

    def reset(self) -> None:
        self._ask("RESET")

    def report(self, expected: int, timeout_s: float = 30.0) -> dict[str, Any]:
        """The tally once ``expected`` samples came, or once nothing more comes."""
        deadline = time.monotonic() + timeout_s
        last: dict[str, Any] = {}
        while time.monotonic() < deadline:
            now: dict[str, Any] = json.loads(self._ask("REPORT"))
            if now["samples"] >= expected or now == last:
                return now
            last = now
            time.sleep(0.25)
        return last

    def close(self) -> None:
        assert self.proc.stdin is not None
        self.proc.stdin.close()
        self.proc.wait(timeout=10)

    def config(self) -> zenoh.Config:
        """A publisher's session: a peer connecting to the subscriber, or a client of
        the router."""
        if self.router is None:
            return embedded_config(connect=[self.endpoint])
        return fleet_config([self.router])

    @property
    def via(self) -> str:
        return "embedded" if self.router is None else "router"


# -- the publishers -------------------------------------------------------------------


@dataclass
class Row:
    path: str
    kind: str  # "samples" or "batches"
    via: str  # "embedded" or "router"
    samples: int
    messages: int
    wall_s: float
    cpu_s: float
    received: dict[str, Any]
    note: str = ""

    @property
    def published_per_s(self) -> float:
        return self.samples / self.wall_s

    @property
    def received_per_s(self) -> float:
        span = float(self.received["span_s"])
        return self.received["samples"] / span if span > 0 else float("nan")

    @property
    def lost(self) -> int:
        return self.samples - int(self.received["samples"])


def cpu_s() -> float:
    """CPU time of this process, every thread (zenoh's included), as the service's."""
    return time.process_time()


def settings_for(boilers: int, speed: float, duration_s: float, publish: str) -> SensorSettings:
    return SensorSettings(
        boilers=boilers,
        speed=speed,
        duration_s=duration_s,
        publish=publish,
        status_every_s=0.0,
        seed=1,
    )


def payloads(settings: SensorSettings, steps: int) -> tuple[list[list[tuple[str, str]]], Wire]:
    """Per step, (key, payload) of every message the service would put, written by its
    own wire code from the same fleet it would simulate."""
    setup = build(settings)
    keys = KeySpace(settings.prefix)
    fleet = setup.fleet
    wire = Wire(fleet.bank.signals, fleet.bank.units)
    state = setup.state
    out: list[list[tuple[str, str]]] = []
    for _ in range(steps):
        state, samples = fleet_step(fleet, state, setup.noise_rng, setup.faults)
        if settings.publish == "samples":
            step = [
                (keys.sensor(setup.boilers[i], wire.signals[j]), text)
                for i, j, text in wire.sample_messages(samples)
            ]
        else:
            step = [
                (keys.sensor_batch(setup.boilers[i]), text)
                for i, text in wire.batch_messages(samples)
            ]
        out.append(step)
    return out, wire


def bare(sub: Subscriber, settings: SensorSettings, steps: list[list[tuple[str, str]]]) -> Row:
    """Put the payloads as fast as zenoh takes them, from declared publishers."""
    keys = {k for step in steps for k, _ in step}
    flat = [(k, p) for step in steps for k, p in step]
    n_samples = sum(p.count('"seq":') for _, p in flat)
    with zenoh.open(sub.config()) as session:
        wait_for_connection(session, timeout_s=10.0)
        pubs = {
            k: session.declare_publisher(
                k, encoding=JSON, congestion_control=zenoh.CongestionControl.BLOCK
            )
            for k in sorted(keys)
        }
        time.sleep(SETTLE_S)
        bound = [(pubs[k].put, p) for k, p in flat]
        c0, t0 = cpu_s(), time.perf_counter()
        for put, p in bound:
            put(p)
        wall, cpu = time.perf_counter() - t0, cpu_s() - c0
        for pub in pubs.values():
            pub.undeclare()  # type: ignore[no-untyped-call]
    return Row("bare zenoh", settings.publish, sub.via, n_samples, len(flat), wall, cpu, {})


def service(sub: Subscriber, settings: SensorSettings) -> Row:
    """The sensors service's main loop, as ``boiler-twin sensors`` runs it; its own
    summary tells the loop's wall and CPU time (building the fleet, connecting and
    closing the session aside, as for the bare loop)."""
    with contextlib.redirect_stdout(io.StringIO()):  # its "ready" line
        summary = run_service(sub.config(), settings)
    n = sum(summary.samples.values())
    note = ""
    if settings.speed < 1e5:
        note = f"{summary.achieved_speed:.3f} | {summary.max_lag_s * 1e3:.0f} ms"
    path = "service" if settings.speed >= 1e5 else "service, paced (speed 1)"
    return Row(path, settings.publish, sub.via, n, summary.messages, summary.wall_s,
               summary.cpu_s, {}, note)  # fmt: skip


def measure(sub: Subscriber, run: Callable[[], Row]) -> Row:
    sub.reset()
    row: Row = run()
    row.received = sub.report(row.samples)
    return row


def si(x: float) -> str:
    if not np.isfinite(x):
        return "–"
    for unit, scale in (("M", 1e6), ("k", 1e3)):
        if abs(x) >= scale:
            return f"{x / scale:.3g} {unit}"
    return f"{x:.3g}"


def table(rows: list[Row], boilers: int) -> str:
    """Unpaced rows with their ratios to bare zenoh, then the paced rows."""
    full_rate = 38.0 * boilers
    lines = [
        "| path | via | messages of | samples | messages | published samples/s "
        "| received samples/s | received vs bare | publisher CPU per sample "
        "| samples/s per core | per core vs bare | × full rate per core | lost | gaps |",
        "|" + "---|" * 14,
    ]
    bare_rows = {(r.kind, r.via): r for r in rows if r.path == "bare zenoh"}
    for r in rows:
        if r.path.startswith("service, paced"):
            continue
        base = bare_rows[r.kind, r.via]
        per_core = r.samples / r.cpu_s
        lines.append(
            f"| {r.path} | {r.via} | {r.kind} | {r.samples:,} | {r.messages:,} "
            f"| {si(r.published_per_s)} "
            f"| {si(r.received_per_s)} | {r.received_per_s / base.received_per_s:.2f} "
            f"| {r.cpu_s / r.samples * 1e6:.2f} µs | {si(per_core)} "
            f"| {per_core / (base.samples / base.cpu_s):.2f} | {per_core / full_rate:.1f} "
            f"| {r.lost} | {r.received['gaps']} |"
        )
    lines += [
        "",
        f"Paced: every sensor of {boilers:,} boilers at its full rate ({si(full_rate)} "
        "samples/s) in real time.",
        "",
        "| path | via | messages of | samples | messages | received samples/s "
        "| achieved speed | max lag | publisher CPU | lost | gaps |",
        "|" + "---|" * 11,
    ]
    for r in rows:
        if not r.path.startswith("service, paced"):
            continue
        lines.append(
            f"| {r.path} | {r.via} | {r.kind} | {r.samples:,} | {r.messages:,} "
            f"| {si(r.received_per_s)} "
            f"| {r.note} | {r.cpu_s / r.wall_s:.0%} of a core | {r.lost} "
            f"| {r.received['gaps']} |"
        )
    return "\n".join(lines)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--role", choices=["bench", "subscriber"], default="bench")
    ap.add_argument("--boilers", type=int, default=1000)
    ap.add_argument("--steps", type=int, default=60, help="plant steps (0.1 s) per unpaced run")
    ap.add_argument("--paced-s", type=float, default=10.0, help="sensor s of the paced runs")
    ap.add_argument("--repeat", type=int, default=3, help="unpaced runs, the best kept")
    ap.add_argument("--router", action="store_true", help="also every row through a router")
    ap.add_argument("--connect", help=argparse.SUPPRESS)  # the subscriber's router
    args = ap.parse_args()
    if args.role == "subscriber":
        return subscriber(args.connect)

    load = os.getloadavg()[0]
    print(f"bus benchmark: {args.boilers} boilers, {os.cpu_count()} cores, load {load:.1f}")
    router = RouterProcess() if args.router else None
    subs = [Subscriber()] + ([Subscriber(router.endpoint)] if router is not None else [])
    rows: list[Row] = []
    try:
        for kind in ("samples", "batches"):
            unpaced = settings_for(args.boilers, 1e6, args.steps * 0.1, kind)
            steps, _ = payloads(unpaced, args.steps)
            # embedded and router rows alternate, so that both see the same machine load
            for sub in subs:
                tries = [measure(sub, partial(bare, sub, unpaced, steps))
                         for _ in range(args.repeat)]  # fmt: skip
                rows.append(max(tries, key=lambda r: r.received_per_s))
            del steps
            for sub in subs:
                tries = [measure(sub, partial(service, sub, unpaced))
                         for _ in range(args.repeat)]  # fmt: skip
                rows.append(max(tries, key=lambda r: r.received_per_s))
            paced = settings_for(args.boilers, 1.0, args.paced_s, kind)
            for sub in subs:
                rows.append(measure(sub, partial(service, sub, paced)))
            print(f"  {kind}: done", file=sys.stderr, flush=True)
    finally:
        for sub in subs:
            sub.close()
        if router is not None:
            router.close()
    print(table(rows, args.boilers))
    lost = sum(r.lost for r in rows) + sum(int(r.received["gaps"]) for r in rows)
    print(f"samples lost or missing over all runs: {lost}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
