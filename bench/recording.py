"""What the rerun recording costs the twin, and what compaction does to its file.

    .venv/bin/python bench/recording.py                        # about 5 minutes
    .venv/bin/python bench/recording.py --before ../main --boilers 16 --seconds 30

1. CPU. ``boiler-twin twin`` and ``boiler-twin sensors --publish batches`` run as two
   processes over zenoh on loopback at full sensor rates and speed 1 (as bench/twin.py's
   throughput), three ways, alternating, in the same run: without a recording, with the
   recording of this tree, and with the recording of another checkout (``--before``: the
   code before a change; its own dashboards/ and services/). The twin's CPU time (user +
   system, /proc) per second of wall time between the warm-up and the sensors' end is
   its share of a core; a recording's cost is its share less the one without.
2. The file. The recording of each run, as the twin leaves it (this tree compacts it on
   close), against the same file compacted by ``rerun rrd optimize``: chunks and bytes.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import rerun as rr

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from bench.twin import cpu_s, free_port, json_summary, service, wait_line  # noqa: E402


def run(root: Path, n: int, seconds: float, rrd: Path | None) -> dict[str, float]:
    """The twin's CPU share serving ``n`` boilers for ``seconds``, recording to ``rrd``."""
    ep = f"tcp/127.0.0.1:{free_port()}"
    journal = Path(tempfile.mkdtemp(prefix="bench-rec-")) / "journal.sqlite"
    record = ("--rrd", str(rrd)) if rrd is not None else ()
    twin = service(
        "twin", "--boilers", str(n), "--listen", ep, "--status-every", "0",
        "--json-summary", "--lateness", "0.2", "--journal", str(journal), *record, root=root,
    )  # fmt: skip
    wait_line(twin, "twin: ready", 120.0)
    sensors = service(
        "sensors", "--boilers", str(n), "--connect", ep, "--publish", "batches",
        "--duration", str(seconds + 5.0), "--status-every", "0", "--json-summary", root=root,
    )  # fmt: skip
    wait_line(sensors, "sensors: ready", stream="stdout")
    time.sleep(5.0)  # warm up
    c0, w0 = cpu_s(twin.pid), time.monotonic()
    sensors.wait(timeout=seconds + 120)
    c1, w1 = cpu_s(twin.pid), time.monotonic()
    time.sleep(1.0)
    closing = time.monotonic()
    twin.send_signal(2)
    summary = json_summary(twin, 120.0)
    json_summary(sensors, 10.0)
    return {
        "cpu_share": (c1 - c0) / (w1 - w0),
        "close_s": time.monotonic() - closing,
        "samples_in": float(summary["samples"]),
        "states": float(summary["states_published"]),
    }


def file_figures(path: Path) -> tuple[int, int]:
    """Chunks (as written, not re-collected) and bytes of a recording."""
    return len(rr.chunk.RrdReader(str(path)).store()), path.stat().st_size


def optimized(path: Path) -> tuple[int, int]:
    out = path.with_name(path.stem + "-optimized.rrd")
    subprocess.run(
        [sys.executable, "-m", "rerun_cli", "rrd", "optimize", str(path), "-o", str(out)],
        check=True,
        capture_output=True,
    )
    return file_figures(out)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--before", type=Path, default=None, help="another checkout to compare")
    parser.add_argument("--boilers", type=int, default=16)
    parser.add_argument("--seconds", type=float, default=30.0)
    parser.add_argument("--repeats", type=int, default=2)
    args = parser.parse_args()
    out = Path(tempfile.mkdtemp(prefix="bench-recording-"))
    ways: list[tuple[str, Path, bool]] = [("none", ROOT, False), ("after", ROOT, True)]
    if args.before is not None:
        ways.append(("before", args.before.resolve(), True))
    print(f"{args.boilers} boilers (every one recorded up to 16), {args.seconds:g} s each")
    print("way     run  cpu share  close [s]  states   chunks  bytes      optimized")
    for k in range(args.repeats):
        for name, root, record in ways:
            rrd = out / f"{name}-{k}.rrd" if record else None
            r = run(root, args.boilers, args.seconds, rrd)
            files = ""
            if rrd is not None:
                (c, b), (oc, ob) = file_figures(rrd), optimized(rrd)
                files = f"{c:6d}  {b:9d}  {oc:5d} chunks, {ob:9d} bytes"
            print(
                f"{name:7s} {k:3d}  {r['cpu_share']:9.3f}  {r['close_s']:9.2f}  "
                f"{r['states']:7.0f}  {files}",
                flush=True,
            )


if __name__ == "__main__":
    main()
