"""REST API benchmark: live endpoints against a hello-world on the same server, same run.

    .venv/bin/python bench/api.py                  # 3 rounds x 4 s per endpoint, ~1 min
    .venv/bin/python bench/api.py --rounds 1 --seconds 2   # a quicker smoke run
    .venv/bin/python bench/api.py --load httpx     # without wrk (Python load generator)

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
"""

from __future__ import annotations

import argparse
import asyncio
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
    """The API as ``boiler-twin api`` builds it, plus ``GET /hello``."""
    import uvicorn

    from api.app import create_app
    from api.settings import ApiSettings

    if os.environ.get("SWITCH"):
        sys.setswitchinterval(float(os.environ["SWITCH"]))
    settings = ApiSettings(port=port, zenoh_connect=(connect,), log_level="warning")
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
    parser.add_argument("--json", action="store_true", help="print the figures as JSON too")
    args = parser.parse_args()
    tool = args.load if args.load != "auto" else ("wrk" if shutil.which("wrk") else "httpx")
    ep = f"tcp/127.0.0.1:{free_port()}"
    port = free_port()
    base = f"http://127.0.0.1:{port}"
    quiet = ("--status-every", "0")
    cli = ("-m", "boiler_twin")
    procs = [Proc(*cli, "twin", "--boilers", "2", "--listen", ep, "--horizon", "120", *quiet)]
    rounds: list[list[dict[str, Any]]] = []
    try:
        time.sleep(2.0)
        sensors = ("--boilers", "2", "--connect", ep, "--speed", "10", *quiet)
        procs.append(Proc(*cli, "sensors", *sensors))
        procs.append(Proc(__file__, "serve", str(port), ep))
        wait_ready(base)
        pids = {"twin": procs[0].proc.pid, "API": procs[2].proc.pid}
        for _ in range(args.rounds):  # interleaved, so that a busy moment hits them all
            rounds.append(
                [_load_cpu(tool, base, e, args.connections, args.seconds, pids) for e in ENDPOINTS]
            )
        single = _load(tool, base, ENDPOINTS[4], 1, args.seconds)
        import httpx

        metrics = httpx.get(f"{base}/metrics").text
    except BaseException:
        for p in procs:
            print(f"--- {p.proc.args}\n{p.output()[-3000:]}", file=sys.stderr)
        raise
    finally:
        for p in reversed(procs):
            p.stop()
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
    if args.json:
        print(json.dumps({"rounds": rounds, "summary": summary, "what_if_single": single}))


if __name__ == "__main__":
    if len(sys.argv) > 1 and sys.argv[1] == "serve":
        serve(int(sys.argv[2]), sys.argv[3])
    elif len(sys.argv) > 1 and sys.argv[1] == "load":
        _, _, tool_name, meth, target, conns, secs, *rest = sys.argv
        payload = rest[0].encode() if rest else None
        gen = load_wrk if tool_name == "wrk" else load_httpx
        print(json.dumps(gen(target, meth, payload, int(conns), float(secs))))
    else:
        main()
