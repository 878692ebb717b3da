"""REST API benchmark: live endpoints against a hello-world on the same server, same run.

    .venv/bin/python bench/api.py                  # 3 rounds x 4 s per endpoint, ~1 min
    .venv/bin/python bench/api.py --rounds 1 --seconds 2   # a quicker smoke run
    .venv/bin/python bench/api.py --load httpx     # without wrk (Python load generator)
    .venv/bin/python bench/api.py --parts history,sse   # history and SSE fan-out only

Starts the real chain on loopback: ``boiler-twin twin`` (listening), ``boiler-twin
sensors`` (2 boilers, 10x speed) and the API (``create_app`` under uvicorn, as
``boiler-twin api`` runs it, plus one ``GET /hello`` route returning a constant), then
drives each endpoint in turn from a separate process at 32 connections, in rounds
(medians reported, each endpoint's rate also as a ratio to hello-world's in its round):

- ``GET /hello``: the ceiling, FastAPI + uvicorn + the API's middleware and nothing else;
- ``GET /boilers/aurora/b1/state``: latest state, a zenoh get answered by the twin;
- ``GET /boilers/aurora/b1/forecast``: latest forecast (120 s horizon, 5 s step);
- ``POST /boilers/aurora/b1/forecast/what-if``: a what-if the twin computes on request,
  once with the same plan on every connection (identical requests in flight share one
  computation in the API) and once with a different plan in every request (each one
  computed by the twin).

The load generator is wrk (Debian package ``wrk``) when installed, else an httpx
asyncio client in its own process. Prints requests per second, p50 and p99 latency,
errors, and each rate as a fraction of hello-world's; then a what-if at 1 connection
with distinct plans (the twin's own time for one, without queueing). Every process
shares the same two cores, so the figures are a floor; the ratios are the point. Aims
(issue 6): state and forecast at half of hello-world's rate or more; what-if p99 under
50 ms.

History (``--parts history``): a synthetic day of one boiler's states (10 Hz for 24 h,
864,000 rows of the seed model's 8 variables with their std, smooth signals with noise)
written by the store's own writer (``StoreWriter``, compacted to one file as a closed day
is), served by the API (``store`` setting); ``GET .../history/states?interval_s=60`` (a
day at 1-minute resolution, every column, and the engineering pair alone) asked
``--history-asks`` times one after another: p50 and p99 over HTTP, and the same query
through ``services.store.history`` in this process (DuckDB alone); then the whole day raw,
page after page of 100,000 rows, as Parquet and as JSON: rows per second.

SSE fan-out (``--parts sse``): the chain above; the twin's CPU (from /proc) over
``--sse-seconds`` with no stream client, then with ``--sse-clients`` (100) clients in
another process reading ``GET /v1/vessels/aurora/stream`` (states, forecasts and alarm
events of both boilers), and the events they received, the API's CPU, clients dropped.
"""

from __future__ import annotations

import argparse
import asyncio
import io
import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

PLAN = {"horizon_s": 120, "inputs": {"steam_valve": {"times_s": [0, 30], "values": [40, 80]}}}
DISTINCT = "distinct"
"""The body of a what-if whose plan differs from request to request (steam valve to
40 … 80 % at 30 s), so that no two in flight are the same and none is shared."""
ENDPOINTS: list[tuple[str, str, str, dict[str, Any] | str | None]] = [
    ("hello-world", "GET", "/hello", None),
    ("latest state", "GET", "/boilers/aurora/b1/state", None),
    ("latest forecast", "GET", "/boilers/aurora/b1/forecast", None),
    ("what-if, one plan", "POST", "/boilers/aurora/b1/forecast/what-if", PLAN),
    ("what-if, distinct", "POST", "/boilers/aurora/b1/forecast/what-if", DISTINCT),
]


def distinct_plan(i: int) -> bytes:
    value = 40.0 + (i % 4000) / 100.0
    plan = {
        "horizon_s": 120,
        "inputs": {"steam_valve": {"times_s": [0, 30], "values": [40, value]}},
    }
    return json.dumps(plan).encode()


_WRK_DISTINCT = """
counter = 0
request = function()
  counter = counter + 1
  local v = 40 + (counter % 4000) / 100
  local body = string.format('{"horizon_s": 120, "inputs": {"steam_valve": '
    .. '{"times_s": [0, 30], "values": [40, %.2f]}}}', v)
  return wrk.format(nil, nil, nil, body)
end
"""


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


# -- the server role ------------------------------------------------------------------------


def serve(port: int, connect: str) -> None:
    """The API as ``boiler-twin api`` builds it, plus ``GET /hello``; the store from
    ``BENCH_STORE`` where set."""
    import uvicorn

    from api.app import create_app
    from api.settings import ApiSettings

    if os.environ.get("SWITCH"):
        sys.setswitchinterval(float(os.environ["SWITCH"]))
    store = os.environ.get("BENCH_STORE")
    settings = ApiSettings(
        port=port,
        zenoh_connect=(connect,),
        log_level="warning",
        store=Path(store) if store else None,
        stream_queue=100_000,
    )
    app = create_app(settings)

    async def hello() -> dict[str, str]:
        return {"hello": "world"}

    app.add_api_route("/hello", hello, methods=["GET"], include_in_schema=False)
    uvicorn.run(app, host="127.0.0.1", port=port, log_level="warning", access_log=False)


# -- the load generators ------------------------------------------------------------------


def load_httpx(url: str, method: str, body: bytes | None, connections: int, seconds: float) -> dict:
    """A Python load generator: ``connections`` tasks on one event loop, each sending
    requests back to back on its own keep-alive connection."""
    import httpx

    async def run() -> dict[str, Any]:
        limits = httpx.Limits(max_connections=connections, max_keepalive_connections=connections)
        headers = {"Content-Type": "application/json"} if body else {}
        sent = 0
        latencies: list[float] = []
        errors = 0
        async with httpx.AsyncClient(limits=limits, timeout=10.0) as client:
            warm_until = time.perf_counter() + 1.0
            start = end = 0.0

            async def worker() -> None:
                nonlocal errors, sent
                while True:
                    t0 = time.perf_counter()
                    if t0 >= end and end:
                        return
                    sent += 1
                    content = distinct_plan(sent) if body == DISTINCT.encode() else body
                    r = await client.request(method, url, content=content, headers=headers)
                    t1 = time.perf_counter()
                    if t0 >= start and start:
                        latencies.append(t1 - t0)
                        if r.status_code != 200:
                            errors += 1

            async def clock() -> None:
                nonlocal start, end
                await asyncio.sleep(max(0.0, warm_until - time.perf_counter()))
                start = time.perf_counter()
                end = start + seconds

            await asyncio.gather(clock(), *(worker() for _ in range(connections)))
        latencies.sort()
        n = len(latencies)
        return {
            "requests": n,
            "rps": n / seconds,
            "p50_ms": 1e3 * latencies[n // 2] if n else float("nan"),
            "p99_ms": 1e3 * latencies[min(n - 1, int(0.99 * n))] if n else float("nan"),
            "errors": errors,
        }

    return asyncio.run(run())


def _wrk_ms(text: str) -> float:
    for unit, scale in (("us", 1e-3), ("ms", 1.0), ("s", 1e3)):
        if text.endswith(unit):
            return float(text[: -len(unit)]) * scale
    return float(text)


def load_wrk(url: str, method: str, body: bytes | None, connections: int, seconds: float) -> dict:
    """wrk with ``connections`` connections on 1 thread; latency percentiles from its
    ``--latency`` table, non-2xx answers counted as errors."""
    script = tempfile.NamedTemporaryFile("w", suffix=".lua", delete=False)  # noqa: SIM115
    with script:
        script.write(f'wrk.method = "{method}"\n')
        if body is not None:
            script.write('wrk.headers["Content-Type"] = "application/json"\n')
            if body == DISTINCT.encode():
                script.write(_WRK_DISTINCT)
            else:
                script.write(f"wrk.body = {json.dumps(body.decode())}\n")
    try:
        subprocess.run(  # warm-up
            ["wrk", "-t1", f"-c{connections}", "-d1s", "-s", script.name, url],
            capture_output=True,
            check=True,
        )
        out = subprocess.run(
            [
                "wrk",
                "-t1",
                f"-c{connections}",
                f"-d{seconds:g}s",
                "--latency",
                "-s",
                script.name,
                url,
            ],
            capture_output=True,
            text=True,
            check=True,
        ).stdout
    finally:
        os.unlink(script.name)
    figures: dict[str, Any] = {"errors": 0}
    for line in out.splitlines():
        parts = line.split()
        if line.strip().startswith("50%"):
            figures["p50_ms"] = _wrk_ms(parts[1])
        elif line.strip().startswith("99%"):
            figures["p99_ms"] = _wrk_ms(parts[1])
        elif line.startswith("Requests/sec:"):
            figures["rps"] = float(parts[1])
        elif "requests in" in line:
            figures["requests"] = int(parts[0])
        elif line.strip().startswith("Non-2xx"):
            figures["errors"] += int(parts[-1])
        elif line.strip().startswith("Socket errors"):
            figures["errors"] += sum(int(p.strip(",")) for p in parts[3::2])
    return figures


# -- history and streams ------------------------------------------------------------------

DAY_WALL_S = 1_798_761_600.0  # 2027-01-01T00:00:00Z
SEED_COLUMNS = (
    "phi_k",
    "phi_y",
    "d_leak",
    "d_p",
    "g_fuel",
    "g_feed",
    "drum_pressure",
    "drum_level",
)
HISTORY = "/v1/vessels/aurora/boilers/b1/history/states"


def write_day(root: Path, rate_hz: float = 10.0, hours: float = 24.0) -> int:
    """A day of boiler aurora/b1's states written by StoreWriter; the rows written."""
    import numpy as np

    from services.store import RunInfo, StoreWriter, new_run_id

    w = StoreWriter(root, RunInfo(new_run_id(DAY_WALL_S), "twin", model="seed"), background=False)
    part = w.partition("aurora", "b1")
    rng = np.random.default_rng(1)
    n, chunk = round(hours * 3600 * rate_hz), 36_000
    for start in range(0, n, chunk):
        m = min(chunk, n - start)
        t = np.arange(start, start + m) / rate_hz
        cols: dict[str, Any] = {"wall_s": DAY_WALL_S + t, "t_s": t}
        cols |= {"model": ["seed"] * m, "status": ["ok"] * m}
        for k, name in enumerate(SEED_COLUMNS):
            cols[name] = (k + 1) * np.sin(t / (600.0 * (k + 1))) + 0.01 * rng.normal(size=m)
            cols[f"{name}_std"] = 0.01 + 0.001 * np.abs(np.sin(t / 300.0))
        w.append("states", part, cols)
        w.flush()  # a flush per hour of rows, compacted at close into the day's one file
    w.close()
    return n


def _percentiles(ms: list[float]) -> dict[str, float]:
    ms = sorted(ms)
    return {"p50_ms": ms[len(ms) // 2], "p99_ms": ms[min(len(ms) - 1, int(0.99 * len(ms)))]}


def bench_history(base: str, store: Path, asks: int) -> dict[str, Any]:
    """A day per minute over HTTP and in-process; the raw day page by page."""
    import httpx

    from services.store.history import History, HistoryQuery

    out: dict[str, Any] = {}
    variants = {
        "every column": {},
        "pressure and level": {"columns": ["drum_pressure", "drum_level"]},
    }
    with httpx.Client(base_url=base, timeout=60.0) as client:
        for label, extra in variants.items():
            params: dict[str, Any] = {"interval_s": 60, "limit": 2000, **extra}
            times = []
            for _ in range(asks + 1):
                t0 = time.perf_counter()
                r = client.get(HISTORY, params=params)
                times.append(1e3 * (time.perf_counter() - t0))
                assert r.status_code == 200 and r.json()["rows"] == 1440, r.text[:300]
            out[f"http, {label}"] = {**_percentiles(times[1:]), "first_ms": times[0]}
        for fmt in ("parquet", "json"):
            rows, t0 = 0, time.perf_counter()
            url: str | None = f"{HISTORY}?limit=100000&format={fmt}"
            while url is not None:
                r = client.get(url)
                assert r.status_code == 200, r.text[:300]
                if fmt == "json":
                    rows += r.json()["rows"]
                else:
                    import pyarrow.parquet as pq

                    rows += pq.read_metadata(io.BytesIO(r.content)).num_rows
                link = r.headers.get("link")
                url = link.split(">", 1)[0].lstrip("<") if link else None
            seconds = time.perf_counter() - t0
            out[f"raw day, {fmt}"] = {"rows": rows, "s": seconds, "rows_per_s": rows / seconds}
    history = History(store)
    for label, cols in (
        ("every column", ()),
        ("pressure and level", ("drum_pressure", "drum_level")),
    ):
        times = []
        for _ in range(asks + 1):
            t0 = time.perf_counter()
            page = history.page(
                HistoryQuery("states", "aurora", "b1", interval_s=60, limit=2000, columns=cols)
            )
            times.append(1e3 * (time.perf_counter() - t0))
            assert page is not None and page.table.num_rows == 1440
        out[f"DuckDB alone, {label}"] = _percentiles(times[1:])
    history.close()
    return out


def sse_clients(url: str, clients: int, seconds: float) -> dict[str, Any]:
    """``clients`` SSE readers of ``url`` on one event loop for ``seconds``."""
    import httpx

    async def run() -> dict[str, Any]:
        counts = [0] * clients
        dropped = 0
        limits = httpx.Limits(max_connections=clients + 1)
        async with httpx.AsyncClient(limits=limits, timeout=None) as client:

            async def reader(i: int) -> None:
                nonlocal dropped
                async with client.stream("GET", url) as r:
                    async for line in r.aiter_lines():
                        if line.startswith("id: "):
                            counts[i] += 1
                        elif line == "event: dropped":
                            dropped += 1

            tasks = [asyncio.create_task(reader(i)) for i in range(clients)]
            await asyncio.sleep(seconds)
            for t in tasks:
                t.cancel()
            await asyncio.gather(*tasks, return_exceptions=True)
        return {"events": sum(counts), "min_per_client": min(counts), "dropped": dropped}

    return asyncio.run(run())


def bench_sse(
    base: str, pids: dict[str, int], clients: int, seconds: float, rounds: int
) -> dict[str, Any]:
    """The twin's and the API's CPU without and with ``clients`` SSE readers, phases
    alternating ``rounds`` times (medians), so that a busy machine hits both."""
    from bench.twin import cpu_s

    def share(run: Any) -> tuple[dict[str, float], Any]:
        c0, w0 = {k: cpu_s(p) for k, p in pids.items()}, time.monotonic()
        result = run()
        c1, w1 = {k: cpu_s(p) for k, p in pids.items()}, time.monotonic()
        return {k: (c1[k] - c0[k]) / (w1 - w0) for k in pids}, result

    cmd = [sys.executable, __file__, "sse", base + "/v1/vessels/aurora/stream"]
    cmd += [str(clients), str(seconds)]
    idle: list[dict[str, float]] = []
    busy: list[dict[str, float]] = []
    outs: list[dict[str, Any]] = []
    for _ in range(rounds):
        idle.append(share(lambda: time.sleep(seconds))[0])
        cpu, out = share(
            lambda: json.loads(
                subprocess.run(cmd, capture_output=True, text=True, check=True).stdout
            )
        )
        busy.append(cpu)
        outs.append(out)

    def med(rows: list[dict[str, float]]) -> dict[str, float]:
        return {k: _median([r[k] for r in rows]) for k in rows[0]}

    return {
        "cpu_idle": med(idle),
        "cpu_streaming": med(busy),
        "events": _median([o["events"] for o in outs]),
        "min_per_client": min(o["min_per_client"] for o in outs),
        "dropped": sum(o["dropped"] for o in outs),
        "seconds": seconds,
        "rounds": rounds,
    }


# -- the orchestration --------------------------------------------------------------------


class Proc:
    def __init__(self, *args: str) -> None:
        env = {**os.environ, "PYTHONPATH": str(ROOT), "PYTHONUNBUFFERED": "1"}
        self.log = tempfile.TemporaryFile()  # noqa: SIM115 - read in output(), closed at exit
        self.proc = subprocess.Popen(
            [sys.executable, *args], cwd=ROOT, env=env, stdout=self.log, stderr=subprocess.STDOUT
        )

    def stop(self) -> None:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGINT)
            try:
                self.proc.wait(timeout=20)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()

    def output(self) -> str:
        self.log.seek(0)
        return self.log.read().decode(errors="replace")


def wait_ready(base: str, timeout_s: float = 60.0) -> None:
    import httpx

    deadline = time.monotonic() + timeout_s
    last = ""
    while time.monotonic() < deadline:
        try:
            a = httpx.get(f"{base}/boilers/aurora/b1/forecast", timeout=2.0)
            b = httpx.post(f"{base}/boilers/aurora/b1/forecast/what-if", json=PLAN, timeout=5.0)
            if a.status_code == b.status_code == 200:
                return
            last = a.text
        except httpx.HTTPError as exc:
            last = str(exc)
        time.sleep(0.2)
    raise SystemExit(f"the chain did not come up: {last}")


def _load(tool: str, base: str, endpoint: tuple[str, str, str, Any], conns: int, secs: float):
    label, method, path, body = endpoint
    cmd = [sys.executable, __file__, "load", tool, method, base + path, str(conns), str(secs)]
    if body is not None:
        cmd.append(body if isinstance(body, str) else json.dumps(body))
    out = subprocess.run(cmd, capture_output=True, text=True, check=True, cwd=ROOT).stdout
    return {"endpoint": label, "path": path, "connections": conns, **json.loads(out)}


def _load_cpu(
    tool: str, base: str, endpoint: tuple[str, str, str, Any], conns: int, secs: float,
    pids: dict[str, int],
) -> dict[str, Any]:  # fmt: skip
    """``_load``, with the CPU each process of ``pids`` spent per request: its share of a
    core over the load (the load generator's warm-up included, at the same rate) over
    the requests per second, in ms (``cpu_ms.twin``, ...)."""
    from bench.twin import cpu_s

    c0, w0 = {k: cpu_s(pid) for k, pid in pids.items()}, time.monotonic()
    row = _load(tool, base, endpoint, conns, secs)
    c1, w1 = {k: cpu_s(pid) for k, pid in pids.items()}, time.monotonic()
    rps = max(row["rps"], 1e-9)
    row["cpu_ms"] = {k: 1e3 * (c1[k] - c0[k]) / (w1 - w0) / rps for k in pids}
    return row


def _median(values: list[float]) -> float:
    ordered = sorted(values)
    return ordered[len(ordered) // 2]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--seconds", type=float, default=4.0, help="per endpoint and round (4)")
    parser.add_argument("--rounds", type=int, default=3, help="rounds, medians reported (3)")
    parser.add_argument("--connections", type=int, default=32, help="open connections (32)")
    parser.add_argument("--load", choices=["auto", "wrk", "httpx"], default="auto")
    parser.add_argument("--parts", default="live,history,sse", help="live, history, sse (all)")
    parser.add_argument("--history-asks", type=int, default=50, help="asks of the day (50)")
    parser.add_argument("--sse-clients", type=int, default=100, help="SSE clients (100)")
    parser.add_argument("--sse-seconds", type=float, default=10.0, help="each SSE phase (10)")
    parser.add_argument("--sse-rounds", type=int, default=3, help="idle/streaming pairs (3)")
    parser.add_argument("--json", action="store_true", help="print the figures as JSON too")
    args = parser.parse_args()
    parts = set(args.parts.split(","))
    if not parts <= {"live", "history", "sse"}:
        parser.error(f"--parts: {args.parts!r}: give live, history or sse, comma-separated")
    tool = args.load if args.load != "auto" else ("wrk" if shutil.which("wrk") else "httpx")
    ep = f"tcp/127.0.0.1:{free_port()}"
    port = free_port()
    base = f"http://127.0.0.1:{port}"
    quiet = ("--status-every", "0")
    cli = ("-m", "boiler_twin")
    tmp = tempfile.TemporaryDirectory(prefix="bench-api-")
    store = Path(tmp.name) / "store"
    figures: dict[str, Any] = {}
    if "history" in parts:
        t0 = time.perf_counter()
        figures["day_rows"] = write_day(store)
        print(f"wrote a day of states, {figures['day_rows']:,} rows, in "
              f"{time.perf_counter() - t0:.1f} s", file=sys.stderr)  # fmt: skip
        os.environ["BENCH_STORE"] = str(store)
    procs = [Proc(*cli, "twin", "--boilers", "2", "--listen", ep, "--horizon", "120", *quiet)]
    rounds: list[list[dict[str, Any]]] = []
    try:
        time.sleep(2.0)
        sensors = ("--boilers", "2", "--connect", ep, "--speed", "10", *quiet)
        procs.append(Proc(*cli, "sensors", *sensors))
        procs.append(Proc(__file__, "serve", str(port), ep))
        wait_ready(base)
        pids = {"twin": procs[0].proc.pid, "API": procs[2].proc.pid}
        if "live" in parts:
            for _ in range(args.rounds):  # interleaved, so that a busy moment hits them all
                rounds.append(
                    [
                        _load_cpu(tool, base, e, args.connections, args.seconds, pids)
                        for e in ENDPOINTS
                    ]
                )
            figures["single"] = _load(tool, base, ENDPOINTS[4], 1, args.seconds)
        if "history" in parts:
            figures["history"] = bench_history(base, store, args.history_asks)
        if "sse" in parts:
            figures["sse"] = bench_sse(
                base, pids, args.sse_clients, args.sse_seconds, args.sse_rounds
            )
        import httpx

        metrics = httpx.get(f"{base}/metrics").text
    except BaseException:
        for p in procs:
            print(f"--- {p.proc.args}\n{p.output()[-3000:]}", file=sys.stderr)
        raise
    finally:
        for p in reversed(procs):
            p.stop()
        tmp.cleanup()
    if "live" in parts:
        _print_live(args, tool, rounds, figures["single"], metrics)
    if "history" in parts:
        _print_history(figures["history"], figures["day_rows"])
    if "sse" in parts:
        _print_sse(figures["sse"], args.sse_clients)
    if args.json:
        print(json.dumps({"rounds": rounds, **figures}))


def _print_history(h: dict[str, Any], rows: int) -> None:
    print(f"\nhistory: a day of one boiler's states ({rows:,} rows at 10 Hz) per minute")
    for label, f in h.items():
        if "p50_ms" in f:
            first = f" (first {f['first_ms']:.1f})" if "first_ms" in f else ""
            print(f"  {label:<34} p50 {f['p50_ms']:7.1f} ms  p99 {f['p99_ms']:7.1f} ms{first}")
        else:
            print(
                f"  {label:<34} {f['rows']:,} rows in {f['s']:.2f} s: {f['rows_per_s']:,.0f} rows/s"
            )


def _print_sse(f: dict[str, Any], clients: int) -> None:
    idle, busy = f["cpu_idle"], f["cpu_streaming"]
    print(
        f"\nSSE fan-out: {clients} clients of GET /v1/vessels/aurora/stream, "
        f"{f['rounds']} rounds of {f['seconds']:g} s"
    )
    print(f"  events received {f['events']:,} ({f['events'] / f['seconds']:,.0f}/s; fewest to "
          f"a client {f['min_per_client']:,}), clients dropped {f['dropped']}")  # fmt: skip
    print(f"  twin CPU {idle['twin']:.3f} of a core without clients, {busy['twin']:.3f} with them")
    print("  (medians; each round a phase without clients, then one with them)")
    print(f"  API CPU  {idle['API']:.3f} of a core without clients, {busy['API']:.3f} with them")


def _print_live(
    args: argparse.Namespace, tool: str, rounds: list[list[dict[str, Any]]],
    single: dict[str, Any], metrics: str,
) -> None:  # fmt: skip
    print(
        f"REST API, {args.connections} connections, {args.rounds} rounds of {args.seconds:g} s "
        f"per endpoint (medians), load: {tool}; {os.cpu_count()} cores shared by twin, "
        "sensors, API and load generator"
    )
    print(
        f"{'endpoint':<22}{'req/s':>8}{'p50 ms':>9}{'p99 ms':>9}{'errors':>8}{'x hello':>9}"
        f"{'API CPU':>9}{'twin CPU':>10}  (ms a request)"
    )
    summary = []
    for i, (label, *_rest) in enumerate(ENDPOINTS):
        runs = [r[i] for r in rounds]
        ratio = _median([r[i]["rps"] / r[0]["rps"] for r in rounds])
        row = {
            "endpoint": label,
            "rps": _median([x["rps"] for x in runs]),
            "p50_ms": _median([x["p50_ms"] for x in runs]),
            "p99_ms": _median([x["p99_ms"] for x in runs]),
            "errors": sum(x["errors"] for x in runs),
            "x_hello": ratio,
            "cpu_ms": {k: _median([x["cpu_ms"][k] for x in runs]) for k in runs[0]["cpu_ms"]},
        }
        summary.append(row)
        print(
            f"{label:<22}{row['rps']:>8.0f}{row['p50_ms']:>9.2f}{row['p99_ms']:>9.2f}"
            f"{row['errors']:>8d}{ratio:>9.2f}{row['cpu_ms']['API']:>9.2f}"
            f"{row['cpu_ms']['twin']:>10.2f}"
        )
    print(
        f"{'distinct, 1 connection':<22}{single['rps']:>8.0f}{single['p50_ms']:>9.2f}"
        f"{single['p99_ms']:>9.2f}{single['errors']:>8d}"
    )
    state, forecast, one, distinct = summary[1], summary[2], summary[3], summary[4]
    print(
        f"aims: state {state['x_hello']:.2f} and forecast {forecast['x_hello']:.2f} of "
        f"hello-world's rate (>= 0.5); what-if p99 {one['p99_ms']:.1f} ms with one plan, "
        f"{distinct['p99_ms']:.1f} ms with distinct plans (< 50)"
    )
    print(
        "zenoh side (cached: from the twin's last publication; shared: the answer of an "
        "identical request in flight; ok: a get answered by the twin):"
    )
    for line in metrics.splitlines():
        if line.startswith("boiler_twin_api_zenoh_queries_total"):
            print("  " + line.removeprefix("boiler_twin_api_zenoh_queries_total"))


if __name__ == "__main__":
    if len(sys.argv) > 1 and sys.argv[1] == "serve":
        serve(int(sys.argv[2]), sys.argv[3])
    elif len(sys.argv) > 1 and sys.argv[1] == "sse":
        print(json.dumps(sse_clients(sys.argv[2], int(sys.argv[3]), float(sys.argv[4]))))
    elif len(sys.argv) > 1 and sys.argv[1] == "load":
        _, _, tool_name, meth, target, conns, secs, *rest = sys.argv
        payload = rest[0].encode() if rest else None
        gen = load_wrk if tool_name == "wrk" else load_httpx
        print(json.dumps(gen(target, meth, payload, int(conns), float(secs))))
    else:
        main()
