"""What zenoh's receive path costs a session that also declares many entities.

    .venv/bin/python bench/zenoh_declarations.py     # about 2 minutes

A finding of bench/twin.py: in the twin's process, zenoh's receive threads took ~0.9 of
a core at 1,000 boilers' traffic (10,000 batches/s), which a bare subscriber does not
need. This isolates it: `boiler-twin sensors --publish batches` sends the traffic of N
boilers to a subscriber process (a FIFO channel drained in a loop, nothing else) whose
session also declares 0 or 1,000 liveliness tokens or publishers, as the twin does per
boiler. Printed: the CPU share of the subscriber's zenoh threads (rx, tx, net: from
/proc/PID/task) and of its Python thread, per configuration, measured in the same run.
"""

from __future__ import annotations

import os
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

TICKS = os.sysconf("SC_CLK_TCK")


def subscriber(endpoint: str, seconds: float, mode: str) -> None:
    import zenoh

    from services.bus.zenoh_config import declare_json_publisher, embedded_config

    with zenoh.open(embedded_config(listen=[endpoint])) as session:
        keep: list[object] = []
        if mode == "tokens":
            keep += [
                session.liveliness().declare_token(f"fleet/aurora/b{i}/twin/alive")
                for i in range(1, 1001)
            ]
        elif mode == "tokens_elsewhere":  # the same tokens under another root
            keep += [
                session.liveliness().declare_token(f"elsewhere/b{i}/alive") for i in range(1, 1001)
            ]
        elif mode == "publishers":
            keep += [
                declare_json_publisher(session, f"fleet/aurora/b{i}/twin/state")
                for i in range(1, 1001)
            ]
        sub = session.declare_subscriber(
            "fleet/aurora/*/batch/sensor", zenoh.handlers.FifoChannel(100_000)
        )
        print("ready", flush=True)
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            sample = sub.try_recv()
            if sample is None:
                time.sleep(0.0005)
                continue
            sample.payload.to_bytes()


def threads(pid: int) -> dict[str, float]:
    out: dict[str, float] = {}
    for task in Path(f"/proc/{pid}/task").iterdir():
        name = (task / "comm").read_text().strip()
        fields = (task / "stat").read_text().rsplit(")", 1)[1].split()
        kind = "python" if name.startswith("python") else name.split("-")[0]
        out[kind] = out.get(kind, 0.0) + (int(fields[11]) + int(fields[12])) / TICKS
    return out


def measure(boilers: int, mode: str, seconds: float = 10.0) -> dict[str, float]:
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        endpoint = f"tcp/127.0.0.1:{s.getsockname()[1]}"
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    sub = subprocess.Popen(
        [sys.executable, __file__, "--subscriber", endpoint, str(seconds + 12), mode],
        stdout=subprocess.PIPE,
        text=True,
        env=env,
    )
    assert sub.stdout is not None
    sub.stdout.readline()
    sensors = subprocess.Popen(
        [sys.executable, "-m", "boiler_twin", "sensors", "--boilers", str(boilers),
         "--connect", endpoint, "--publish", "batches", "--duration", str(seconds + 8),
         "--status-every", "0"],
        stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, cwd=ROOT, env=env,
    )  # fmt: skip
    time.sleep(5.0)
    a = threads(sub.pid)
    time.sleep(seconds)
    b = threads(sub.pid)
    sensors.wait(timeout=60)
    sub.wait(timeout=60)
    return {k: (b[k] - a.get(k, 0.0)) / seconds for k in b}


def main() -> int:
    if len(sys.argv) > 1 and sys.argv[1] == "--subscriber":
        subscriber(sys.argv[2], float(sys.argv[3]), sys.argv[4])
        return 0
    print("| boilers' traffic | declared in the subscriber's session | zenoh rx | python |")
    print("|---:|---|---:|---:|")
    cases = (
        (1000, "none"),
        (1000, "tokens"),
        (1000, "tokens_elsewhere"),
        (1000, "publishers"),
        (100, "tokens"),
    )
    for boilers, mode in cases:
        r = measure(boilers, mode)
        what = {
            "none": "nothing",
            "tokens": "1,000 tokens `fleet/aurora/bN/twin/alive`",
            "tokens_elsewhere": "1,000 tokens `elsewhere/bN/alive`",
            "publishers": "1,000 publishers `fleet/aurora/bN/twin/state`",
        }
        rx, py = r.get("rx", 0.0), r.get("python", 0.0)
        print(f"| {boilers:,} | {what[mode]} | {rx:.2f} | {py:.2f} |", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
