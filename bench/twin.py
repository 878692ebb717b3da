"""Twin benchmark: boilers served in real time, and the latency a sample sees to its state.

    .venv/bin/python bench/twin.py            # about 3 minutes on 2 cores
    .venv/bin/python bench/twin.py --quick    # smaller fleets, shorter runs
    .venv/bin/python bench/twin.py --quick --router   # each row also through a router

With ``--router``, every row is measured twice in the same run, alternating: embedded
(the twin listens, the others connect to it as peers) and through a Python zenoh router
process (``services.bus.router``, standing in for zenohd) that every process joins with
``--connect`` alone, i.e. as its client (the services' default mode).

1. Throughput. ``boiler-twin twin`` and ``boiler-twin sensors --publish batches`` run as
   two processes over zenoh on loopback, at full sensor rates (10 Hz pressure and
   levels, 2 Hz valves and steam flow) and speed 1, for fleets of growing size. The
   twin's CPU time (user + system, from /proc) per second of sensor time is the share of
   one core it needs: below 1 it keeps up in real time on one core, and N / share is the
   number of boilers one core serves. Its lag (the sensors' clock minus the twin's at the
   end) and the samples it lost are printed too.
2. Latency. This process plays a data-acquisition gateway for 100 boilers: every 0.1 s of
   wall time it steps a simulated fleet (the readings `boiler-twin sensors` makes),
   encodes the scan, then publishes it back to back, one batch per boiler, and records
   when each went out; the twin (lateness 0, a state after every update) publishes each
   boiler's state, and the fleet's forecasts at its default cadence (1 s; the
   environment's FORECAST_EVERY changes it); the latency of a sample is the time from
   its publication to the arrival here of the first state whose time includes it.
   Against it, in the same run, a bare zenoh ping-pong with the same traffic: scans
   alternate between the twin and a process that echoes every message, 100 messages of
   a batch's size per scan, each answered with one of a state's size, so the two paths
   carry the same messages through the same processes' zenoh stacks, without contending
   with each other. The added latency is the difference of the p99s. Twice where there
   are two CPUs: on shared CPUs, then with the twin on a CPU of its own and this process
   and the echo on the other.
3. The floor of a Python twin. The same run again with, in the twin's place, a process
   that does only what any twin in Python must do per boiler, without a filter: it
   decodes each batch as the twin does (a callback per message, as the echo), writes a
   state document of the twin's shape and size (a state the twin published in part 2)
   with orjson, and puts it. Its added p99 is what is left for the estimation itself.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import orjson

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import zenoh  # noqa: E402

from services.bus import BoilerId, KeySpace  # noqa: E402
from services.bus.router import RouterProcess  # noqa: E402
from services.bus.zenoh_config import (  # noqa: E402
    JSON,
    declare_json_publisher,
    embedded_config,
    fleet_config,
)
from services.sensors.publishing import Wire  # noqa: E402
from services.sensors.service import build  # noqa: E402
from services.sensors.settings import SensorSettings  # noqa: E402
from services.twin.service import fast_readings  # noqa: E402
from services.twin.settings import TwinSettings  # noqa: E402
from twin_core.model.rating import SIGNALS, UNITS  # noqa: E402
from twin_core.plant.onboard import fleet_step  # noqa: E402

KEYS = KeySpace()
FORECAST_EVERY = os.environ.get(
    "FORECAST_EVERY", f"{TwinSettings.model_fields['forecast_every_s'].default:g}"
)
"""The latency run's forecast cadence [s of sensor time]: the twin's default."""
TICKS = os.sysconf("SC_CLK_TCK")
TEMPLATE = ROOT / "out" / "bench-twin-state.json"
"""A state the twin published in the latency run, the floor's document."""


def free_port() -> int:
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def cpu_s(pid: int) -> float:
    """User + system CPU seconds of a process so far."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / TICKS


def service(*args: str, cpus: set[int] | None = None, root: Path = ROOT) -> subprocess.Popen[str]:
    """``boiler-twin ARGS`` of the checkout ``root`` as a process; on the CPUs ``cpus``
    only, if given."""
    env = dict(os.environ, PYTHONPATH=str(root), PYTHONUNBUFFERED="1")
    return subprocess.Popen(
        [sys.executable, "-m", "boiler_twin", *args],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        cwd=root,
        env=env,
        preexec_fn=None if cpus is None else lambda: os.sched_setaffinity(0, cpus),
    )


def split_cpus() -> tuple[set[int], set[int]] | None:
    """The last CPU for the twin and the others for everything else, if there are two."""
    cpus = sorted(os.sched_getaffinity(0))
    return ({cpus[-1]}, set(cpus[:-1])) if len(cpus) >= 2 else None


def wait_line(
    proc: subprocess.Popen[str], text: str, timeout_s: float = 60.0, stream: str = "stderr"
) -> None:
    pipe = proc.stderr if stream == "stderr" else proc.stdout
    assert pipe is not None
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        line = pipe.readline()
        if text in line:
            return
        if not line and proc.poll() is not None:
            break
    raise RuntimeError(f"no {text!r} from {proc.args}")


def json_summary(proc: subprocess.Popen[str], timeout_s: float) -> dict[str, Any]:
    """The ``--json-summary`` a service prints last, once it has exited."""
    out, _ = proc.communicate(timeout=timeout_s)
    summary: dict[str, Any] = json.loads(out.strip().splitlines()[-1])
    return summary


ROUTER_PREFIX = "router:"
"""An endpoint argument of the echo and the floor meaning: join this router as a client."""


def serving_config(endpoint: str) -> zenoh.Config:
    """A listening peer on ``endpoint``, or a client of the router of ``router:EP``."""
    if endpoint.startswith(ROUTER_PREFIX):
        return fleet_config([endpoint.removeprefix(ROUTER_PREFIX)])
    return embedded_config(listen=[endpoint])


def throughput(
    n: int, duration_s: float, forecast_every: str, router: str | None = None
) -> dict[str, float]:
    """The twin's CPU share of one core serving n boilers at speed 1, and its losses;
    through ``router`` if given (the twin and the sensors its clients)."""
    ep = f"tcp/127.0.0.1:{free_port()}"
    joins = ("--listen", ep) if router is None else ("--connect", router)
    twin = service(
        "twin", "--boilers", str(n), *joins, "--status-every", "0", "--json-summary",
        "--lateness", "0.2", "--forecast-every", forecast_every,
    )  # fmt: skip
    wait_line(twin, "twin: ready")
    sensors = service(
        "sensors", "--boilers", str(n), "--connect", router or ep, "--publish", "batches",
        "--duration", str(duration_s + 5.0), "--status-every", "0", "--json-summary",
    )  # fmt: skip
    wait_line(sensors, "sensors: ready", stream="stdout")
    time.sleep(5.0)  # warm up: imports, first forecasts, caches
    c0, w0 = cpu_s(twin.pid), time.monotonic()
    sensors.wait(timeout=duration_s + 120)
    c1, w1 = cpu_s(twin.pid), time.monotonic()
    time.sleep(1.0)
    twin.send_signal(2)
    summary = json_summary(twin, 60.0)
    sent = json_summary(sensors, 10.0)
    wall = w1 - w0
    return {
        "boilers": n,
        "cpu_share": (c1 - c0) / wall,
        "samples_sent": float(sum(sent["samples"].values())),
        "sensor_lag_s": float(sent["max_lag_s"]),
        "samples_in": float(summary["samples"]),
        "missed": float(summary["missed"]),
        "rejected": float(sum(summary["rejected"].values())),
    }


def _answerer(session: zenoh.Session, to_key: Callable[[str], str]) -> Callable[[str], Any]:
    """The publisher that answers each incoming key, on the key ``to_key`` makes of it
    (JSON, congestion control BLOCK), declared when that key first comes."""
    pubs: dict[str, zenoh.Publisher] = {}

    def answer(key: str) -> zenoh.Publisher:
        pub = pubs.get(key)
        if pub is None:
            pub = pubs[key] = declare_json_publisher(session, to_key(key))
        return pub

    return answer


def echo(listen: str) -> None:
    """The ping-pong peer: every message on bench/ping/** comes back on bench/pong/**,
    padded to the size its header asks for (``SENT_AT,SIZE,``: a state document's)."""
    with zenoh.open(serving_config(listen)) as session:
        answer = _answerer(session, lambda key: "bench/pong/" + key.split("/", 2)[2])

        def on_ping(sample: zenoh.Sample) -> None:
            pub = answer(str(sample.key_expr))
            payload = sample.payload.to_bytes()
            size = int(payload.split(b",", 2)[1])
            pub.put(payload[:size].ljust(size, b" "))

        session.declare_subscriber("bench/ping/**", on_ping)
        print("echo: ready", file=sys.stderr, flush=True)
        threading.Event().wait()


def floor(listen: str, template: str) -> None:
    """The floor of a twin in Python: per batch message, the twin's decode, a state
    document of the twin's (the ``template`` file: one it published) written with orjson,
    and its put; no filter. Prints the twin's ``--json-summary`` fields the bench reads."""
    doc = orjson.loads(Path(template).read_bytes())
    states = doc["states"]
    stop = threading.Event()
    signal.signal(signal.SIGINT, lambda *_: stop.set())
    with zenoh.open(serving_config(listen)) as session:
        answer = _answerer(session, lambda key: KEYS.state(KEYS.parse(key).boiler_id))

        def on_batch(sample: zenoh.Sample) -> None:
            readings = fast_readings(sample.payload.to_bytes(), True)
            if readings is None:
                raise ValueError(f"a batch the twin would not take on {sample.key_expr}")
            pub = answer(str(sample.key_expr))
            doc["t_s"] = readings[0].t_s
            for r in readings:  # the readings' values, so that no two documents are alike
                if r.signal in states:
                    states[r.signal]["mean"] = r.value
            pub.put(orjson.dumps(doc))

        session.declare_subscriber(KEYS.sensor_batches(), on_batch)
        print("twin: ready", file=sys.stderr, flush=True)
        stop.wait()
    print(json.dumps({"forecasts_published": 0, "sensor_time_s": 0.0}), flush=True)


def latency(
    n: int,
    seconds: float,
    pin: bool = False,
    template: Path | None = None,
    router: str | None = None,
) -> dict[str, np.ndarray]:
    """Per-sample latency to the state [s], and the bare ping-pong round trips [s].

    Scans alternate: one goes to the twin (a batch per boiler), the next to the echo (a
    message of the batch's size per boiler, answered with one of the state's size), so
    both paths carry the same traffic through the same CPUs at the same moments.
    pin: the twin on a CPU of its own, this process and the echo on the others (the
    twin's work then no longer delays the bare round trip's processes).
    router: every process a client of that router instead (both paths through it).
    """
    ep_twin = f"tcp/127.0.0.1:{free_port()}"
    ep_echo = f"tcp/127.0.0.1:{free_port()}"
    if router is not None:  # the twin, the floor and the echo join the router
        ep_twin = ep_echo = ROUTER_PREFIX + router
    split = split_cpus() if pin else None
    mine = os.sched_getaffinity(0)
    if template is None:
        TEMPLATE.unlink(missing_ok=True)  # the floor's template is this run's, or none
        joins = ("--listen", ep_twin) if router is None else ("--connect", router)
        twin = service(
            "twin", "--boilers", str(n), *joins, "--status-every", "0",
            "--lateness", "0", "--state-every", "0", "--forecast-every", FORECAST_EVERY,
            "--json-summary",
            cpus=split[0] if split else None,
        )  # fmt: skip
    else:
        twin = subprocess.Popen(
            [sys.executable, __file__, "--floor", ep_twin, str(template)],
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
            env=dict(os.environ, PYTHONPATH=str(ROOT)),
            preexec_fn=None if split is None else lambda: os.sched_setaffinity(0, split[0]),
        )
    wait_line(twin, "twin: ready")
    if split:
        os.sched_setaffinity(0, split[1])  # the threads started from now on inherit it
    echoer = subprocess.Popen(
        [sys.executable, __file__, "--echo", ep_echo],
        stderr=subprocess.PIPE,
        text=True,
        env=dict(os.environ, PYTHONPATH=str(ROOT)),
    )
    wait_line(echoer, "echo: ready")
    wire = Wire(SIGNALS, [UNITS[s] for s in SIGNALS])
    boilers = [BoilerId("aurora", f"b{i + 1}") for i in range(n)]
    sent: dict[tuple[int, int], float] = {}
    state_lat: list[float] = []
    ping_rtt: list[float] = []
    seen = np.full(n, -1)
    index = {KEYS.state(b): i for i, b in enumerate(boilers)}

    # the callbacks only note what came when (a callback that decodes would delay the
    # ones queued behind it, and be measured as the twin's latency); decoded afterwards
    arrivals: list[tuple[float, str, bytes]] = []
    pongs: list[tuple[float, bytes]] = []

    def on_state(sample: zenoh.Sample) -> None:
        arrivals.append((time.perf_counter(), str(sample.key_expr), sample.payload.to_bytes()))

    def on_pong(sample: zenoh.Sample) -> None:
        pongs.append((time.perf_counter(), sample.payload.to_bytes()))

    config = (
        embedded_config(connect=[ep_twin, ep_echo]) if router is None else fleet_config([router])
    )
    with zenoh.open(config) as session:
        session.declare_subscriber(KEYS.states(vessel="aurora"), on_state)
        session.declare_subscriber("bench/pong/**", on_pong)
        pubs = [
            session.declare_publisher(
                KEYS.sensor_batch(b),
                encoding=JSON,
                congestion_control=zenoh.CongestionControl.BLOCK,
            )
            for b in boilers
        ]
        pings = [
            session.declare_publisher(
                f"bench/ping/{i}", encoding=JSON, congestion_control=zenoh.CongestionControl.BLOCK
            )
            for i in range(n)
        ]
        time.sleep(1.0)
        # the readings of a simulated fleet (twin_core.plant.onboard, as `boiler-twin sensors`
        # makes them), so that the twin's filter sees what it would aboard
        setup = build(SensorSettings(boilers=n, seed=1))
        fleet, plant, noise = setup.fleet, setup.state, setup.noise_rng
        scans = 2 * int(seconds / fleet.dt_s)
        start = time.perf_counter()
        scan: list[tuple[int, bytes]] = []
        for k in range(scans):
            if k % 2 == 0:
                plant, samples = fleet_step(fleet, plant, noise, setup.faults)
                tick = round(float(samples.t_s) * 10)
                # a scan is encoded first, then published back to back, as a gateway would
                scan = [(i, text.encode()) for i, text in wire.batch_messages(samples)]
                for i, payload in scan:
                    sent[(i, tick)] = time.perf_counter()
                    pubs[i].put(payload)
            else:  # as many messages of the same sizes, through the echo
                # answered with a state's size (a batch's until a state has come)
                size = len(arrivals[-1][2]) if arrivals else len(scan[0][1])
                for i, payload in scan:
                    head = f"{time.perf_counter()!r},{size},".encode()
                    pings[i].put(head.ljust(len(payload), b" "))
            delay = start + fleet.dt_s * (k + 1) - time.perf_counter()
            if delay > 0:
                time.sleep(delay)
        time.sleep(1.0)
    twin.send_signal(2)
    summary = json_summary(twin, 60.0)
    echoer.kill()
    echoer.wait()
    for now, key, payload in arrivals:
        i = index[key]
        k = round(json.loads(payload)["t_s"] * 10)
        for kk in range(seen[i] + 1, k + 1):
            t_sent = sent.pop((i, kk), None)
            if t_sent is not None:
                state_lat.append(now - t_sent)
        seen[i] = max(seen[i], k)
    for now, payload in pongs:
        ping_rtt.append(now - float(payload.split(b",", 1)[0]))
    os.sched_setaffinity(0, mine)
    if template is None and arrivals:
        TEMPLATE.write_bytes(arrivals[-1][2])
    warm = int(len(state_lat) * 0.1)  # the first second: the twin initializes every boiler
    # the forecasts went out too (the forecaster gives way to the loop, within a bound)
    fleet_forecasts = summary["forecasts_published"] / n
    due = summary["sensor_time_s"] / float(FORECAST_EVERY)
    return {
        "state": np.array(state_lat[warm:]),
        "ping": np.array(ping_rtt[warm:]),
        "forecasts": np.array([fleet_forecasts, due]),
    }


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--only", choices=("throughput", "latency"), help="run one part only")
    ap.add_argument("--echo", metavar="ENDPOINT", help=argparse.SUPPRESS)
    ap.add_argument("--floor", nargs=2, metavar=("ENDPOINT", "TEMPLATE"), help=argparse.SUPPRESS)
    ap.add_argument("--router", action="store_true", help="each row also through a router")
    args = ap.parse_args()
    if args.echo:
        echo(args.echo)
        return 0
    if args.floor:
        floor(*args.floor)
        return 0
    router = RouterProcess() if args.router else None
    vias: list[str | None] = [None] + ([router.endpoint] if router is not None else [])
    try:
        if args.only != "latency":
            throughput_table(args.quick, vias)
        if args.only != "throughput":
            latency_table(args.quick, vias)
    finally:
        if router is not None:
            router.close()
    return 0


def via_name(router: str | None) -> str:
    return "embedded" if router is None else "router"


def throughput_table(quick: bool, vias: list[str | None]) -> None:
    fleets = (100,) if quick else (100, 1000)
    duration = 15.0 if quick else 30.0
    print(f"## Throughput: twin process, sensors at full rates, speed 1, {duration:g} s\n")
    print("Forecasts (600 s ahead, 5 s step, every boiler) every 1 s, and every 10 s.\n")
    print(
        "| boilers | forecast every s | via | twin CPU share of one core | boilers per core "
        "| samples in / sent "
        "| missed | rejected | sensors' max lag s |"
    )
    print("|---:|---:|---|---:|---:|---:|---:|---:|---:|")
    for n, every, via in ((n, e, v) for n in fleets for e in ("1", "10") for v in vias):
        r = throughput(n, duration, every, via)
        per_core = n / r["cpu_share"]
        print(
            f"| {n:,} | {every} | {via_name(via)} | {r['cpu_share']:.2f} | {per_core:,.0f} | "
            f"{r['samples_in']:,.0f} / {r['samples_sent']:,.0f} | {r['missed']:.0f} | "
            f"{r['rejected']:.0f} | {r['sensor_lag_s']:.2f} |",
            flush=True,
        )


def latency_table(quick: bool, vias: list[str | None]) -> None:
    n, seconds = 100, (10.0 if quick else 20.0)
    print(
        f"\n## Latency: {n} boilers, a scan every 0.1 s, alternately to the twin and to the "
        f"echo, for {2 * seconds:g} s; lateness 0\n"
    )
    print("| CPUs | via | path | samples | p50 ms | p99 ms |")
    print("|---|---|---|---:|---:|---:|")
    added: dict[tuple[str, str, str], float] = {}
    forecasts: dict[tuple[str, str], str] = {}
    for pin in (False, True) if split_cpus() else (False,):
        cpus = "the twin on its own" if pin else "shared"
        for who, template in (("twin", None), ("floor", TEMPLATE)):
            for via in vias:
                lat = latency(n, seconds, pin, template, via)
                path = (
                    "sample → twin → state (round trip)"
                    if template is None
                    else "sample → floor (decode, document, put) → state"
                )
                name_via = via_name(via)
                for name, key in ((path, "state"), ("bare zenoh ping-pong", "ping")):
                    v = lat[key] * 1e3
                    p50, p99 = np.percentile(v, 50), np.percentile(v, 99)
                    print(
                        f"| {cpus} | {name_via} | {name} | {len(v):,} | {p50:.2f} | {p99:.2f} |",
                        flush=True,
                    )
                state_p99, ping_p99 = (
                    np.percentile(lat["state"], 99),
                    np.percentile(lat["ping"], 99),
                )
                added[who, cpus, name_via] = state_p99 - ping_p99
                if template is None:
                    done, due = lat["forecasts"]
                    forecasts[cpus, name_via] = (
                        f"{done:.0f} of the fleet's forecasts out, {due:.0f} due"
                    )
    print()
    for (cpus, name_via), text in forecasts.items():
        print(f"forecasts ({cpus} CPUs, {name_via}): {text}")
    for (who, cpus, name_via), a in added.items():
        aim = " (aim: within 2 ms)" if who == "twin" else " (no filter: the floor)"
        print(f"added p99 latency of the {who} ({cpus} CPUs, {name_via}): {a * 1e3:.2f} ms{aim}")


if __name__ == "__main__":
    sys.exit(main())
