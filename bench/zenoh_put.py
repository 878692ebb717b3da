"""What one zenoh put costs a Python publisher, by publisher option and by what else runs.

    .venv/bin/python bench/zenoh_put.py     # about 1 minute

A finding of bench/twin.py: the twin spends 10-25 us per state put while it publishes a
scan's 100 states, against a few microseconds for a bare put. This isolates the put: a
session listening on loopback with a subscriber process connected (a callback that only
counts, on `t/**`), 100 declared publishers putting a state-sized payload (1.8 KB) back
to back, as the twin does; the time per put over 50 scans (the first 5 left out), p50
and p90. The variants, in the same run:

- publisher options: the project's (JSON, congestion control BLOCK), the defaults,
  DROP, ``express`` (no batching: each put written to the socket);
- the session also declaring what the twin declares for 100 boilers (200 FIFO
  subscribers, 100 liveliness tokens, 100 more publishers);
- another Python thread in the process, spinning or sleeping 0.2 ms at a time, under
  the twin's switch interval (0.5 ms);
- two processes burning CPU on the machine's cores.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import zenoh  # noqa: E402

from services.bus.zenoh_config import JSON, embedded_config  # noqa: E402

BOILERS = 100
PAYLOAD = b"x" * 1_800
CC = zenoh.CongestionControl


def free_port() -> int:
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def counter(endpoint: str) -> None:
    """The subscriber process: counts what arrives on t/** until its stdin closes."""
    n = [0]

    def on_sample(_: zenoh.Sample) -> None:
        n[0] += 1

    with zenoh.open(embedded_config(connect=[endpoint])) as session:
        session.declare_subscriber("t/**", on_sample)
        print("ready", flush=True)
        sys.stdin.read()


def per_put_us(pubs: list[Any], scans: int = 50) -> tuple[float, float]:
    """p50 and p90 over scans of the mean time of one put in a scan, in microseconds."""
    per: list[float] = []
    for k in range(scans):
        t0 = time.perf_counter()
        for p in pubs:
            p.put(PAYLOAD)
        per.append((time.perf_counter() - t0) / len(pubs))
        time.sleep(0.1 if k % 10 == 0 else 0.02)  # now and then long enough to go cold
    us = np.array(per[5:]) * 1e6
    return float(np.percentile(us, 50)), float(np.percentile(us, 90))


@contextmanager
def thread_running(work: Callable[[], None]) -> Iterator[None]:
    stop = threading.Event()

    def run() -> None:
        while not stop.is_set():
            work()

    th = threading.Thread(target=run, daemon=True)
    th.start()
    try:
        yield
    finally:
        stop.set()
        th.join()


@contextmanager
def cpus_burning(n: int) -> Iterator[None]:
    burners = [subprocess.Popen([sys.executable, "-c", "while True: pass"]) for _ in range(n)]
    time.sleep(0.5)
    try:
        yield
    finally:
        for b in burners:
            b.kill()
            b.wait()


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--counter", metavar="ENDPOINT", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.counter:
        counter(args.counter)
        return 0
    sys.setswitchinterval(0.0005)  # the twin's
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    rows: list[tuple[str, tuple[float, float]]] = []
    with zenoh.open(embedded_config(listen=[endpoint])) as session:
        sub = subprocess.Popen(
            [sys.executable, __file__, "--counter", endpoint],
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            text=True,
        )
        assert sub.stdout is not None and sub.stdin is not None
        sub.stdout.readline()
        time.sleep(1.0)

        def declared(name: str, **options: Any) -> list[Any]:
            pubs = [session.declare_publisher(f"t/{name}/b{i}", **options) for i in range(BOILERS)]
            time.sleep(0.5)  # the subscriber's interest reaches them
            return pubs

        ours = {"encoding": JSON, "congestion_control": CC.BLOCK}
        variants: dict[str, dict[str, Any]] = {
            "JSON, BLOCK (the project's)": ours,
            "zenoh's defaults": {},
            "JSON, DROP": {"encoding": JSON, "congestion_control": CC.DROP},
            "JSON, BLOCK, express": {**ours, "express": True},
        }
        for i, (label, options) in enumerate(variants.items()):
            pubs = declared(f"v{i}", **options)
            rows.append((label, per_put_us(pubs)))
            for p in pubs:
                p.undeclare()  # type: ignore[no-untyped-call]
        pubs = declared("ours", **ours)
        rows.append(("the project's, again", per_put_us(pubs)))
        with thread_running(lambda: time.sleep(0.0002)):
            rows.append(("+ a Python thread sleeping 0.2 ms at a time", per_put_us(pubs)))
        with thread_running(lambda: None):
            rows.append(("+ a Python thread spinning", per_put_us(pubs)))
        with cpus_burning(2):
            rows.append(("+ 2 processes burning CPU", per_put_us(pubs)))
        keep: list[Any] = [
            session.declare_subscriber(
                f"fleet/aurora/b{i}/{kind}", zenoh.handlers.FifoChannel(1_000)
            )
            for i in range(BOILERS)
            for kind in ("sensor/*", "batch/sensor")
        ]
        keep += [session.liveliness().declare_token(f"t/ours/b{i}/alive") for i in range(BOILERS)]
        keep += [session.declare_publisher(f"t/ours/b{i}/forecast", **ours) for i in range(BOILERS)]
        time.sleep(0.5)
        rows.append(("+ the twin's 400 other declarations", per_put_us(pubs)))
        sub.stdin.close()
        sub.wait(timeout=10)
    print(f"## One zenoh put of {len(PAYLOAD):,} B, {BOILERS} publishers back to back\n")
    print("| publisher, and what else runs | p50 us | p90 us |")
    print("|---|---:|---:|")
    for label, (p50, p90) in rows:
        print(f"| {label} | {p50:.1f} | {p90:.1f} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
