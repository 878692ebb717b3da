"""Child processes for the zenoh tests, and how to drive them.

Run as a script, this file is the child:

    python tests/zenoh_helpers.py subscribe LISTEN COUNT TIMEOUT_S
        a peer listening on LISTEN (port 0: any free port) that subscribes to every
        sensor key, prints ``READY <endpoint>``, ``PROBED`` on the first probe sample,
        then ``RESULT <json>`` once COUNT samples (probes aside) arrived or TIMEOUT_S
        passed, and exits.
    python tests/zenoh_helpers.py router LISTEN
        a Python zenoh router (standing in for zenohd) that prints ``READY <endpoint>``
        and runs until its standard input closes.
    python tests/zenoh_helpers.py router-file CONFIG
        the same, from a zenoh config file (a secured router: boiler-twin secure init);
        prints ``READY``.

Imported, ``Child`` starts one and reads its output.
"""

from __future__ import annotations

import contextlib
import json
import os
import queue
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path
from types import TracebackType
from typing import Self

REPO = Path(__file__).resolve().parents[1]
PROBE_SIGNAL = "probe"


class Child:
    """A child process running this file in one role; stdout and stderr are read on a
    thread so the child never blocks on a full pipe. Use as a context manager: leaving
    it closes the child's stdin, then terminates and finally kills it if need be."""

    def __init__(self, role: str, *args: str) -> None:
        env = dict(os.environ)
        env["PYTHONPATH"] = os.pathsep.join(p for p in (str(REPO), env.get("PYTHONPATH", "")) if p)
        env["PYTHONUNBUFFERED"] = "1"
        self.proc = subprocess.Popen(
            [sys.executable, str(Path(__file__).resolve()), role, *args],
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
            cwd=REPO,
            env=env,
        )
        self.lines: queue.Queue[str] = queue.Queue()
        self.seen: list[str] = []
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()

    def _read(self) -> None:
        assert self.proc.stdout is not None
        for line in self.proc.stdout:
            self.lines.put(line.rstrip("\n"))

    def expect(self, prefix: str, timeout_s: float) -> str:
        """The rest of the first line starting with ``prefix``; AssertionError, with
        everything the child printed, if none comes within ``timeout_s``."""
        deadline = time.monotonic() + timeout_s
        while True:
            left = deadline - time.monotonic()
            if left <= 0:
                break
            try:
                line = self.lines.get(timeout=min(left, 0.1))
            except queue.Empty:
                if self.proc.poll() is not None and self.lines.empty():
                    self._reader.join(timeout=1.0)
                    if self.lines.empty():
                        break
                continue
            self.seen.append(line)
            if line.startswith(prefix):
                return line[len(prefix) :].strip()
        output = "\n".join(self.seen)
        raise AssertionError(
            f"child never printed {prefix!r} (exit {self.proc.poll()}); its output:\n{output}"
        )

    def has_line(self, prefix: str) -> bool:
        """Whether a line starting with ``prefix`` has come, without waiting."""
        while True:
            try:
                self.seen.append(self.lines.get_nowait())
            except queue.Empty:
                return any(line.startswith(prefix) for line in self.seen)

    def stop(self, timeout_s: float = 5.0) -> int:
        if self.proc.stdin is not None and not self.proc.stdin.closed:
            with contextlib.suppress(OSError):
                self.proc.stdin.close()
        try:
            return self.proc.wait(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            self.proc.terminate()
            try:
                return self.proc.wait(timeout=2.0)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                return self.proc.wait()
        finally:
            self._reader.join(timeout=1.0)
            if self.proc.stdout is not None:
                self.proc.stdout.close()

    def __enter__(self) -> Self:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.stop()


def wait_until(condition: Callable[[], bool], timeout_s: float, step_s: float = 0.02) -> bool:
    """Poll ``condition`` until it holds or ``timeout_s`` passes."""
    deadline = time.monotonic() + timeout_s
    while not condition():
        if time.monotonic() >= deadline:
            return False
        time.sleep(step_s)
    return True


# -- the child roles ------------------------------------------------------------------


def _subscribe(listen: str, count: int, timeout_s: float) -> int:
    import zenoh

    from services.bus import DecodeError, KeySpace, RejectCounter, SensorSample
    from services.bus.zenoh_config import bound_endpoints, decode_sample, embedded_config

    rejects = RejectCounter()
    received: dict[str, list[int]] = {}
    lock = threading.Lock()
    done = threading.Event()
    probed = threading.Event()
    n_valid = 0
    mismatched = 0

    def on_sample(sample: zenoh.Sample) -> None:
        nonlocal n_valid, mismatched
        try:
            message = decode_sample(sample, SensorSample)
        except DecodeError as exc:
            rejects.record(exc)
            return
        if message.signal == PROBE_SIGNAL:
            if not probed.is_set():
                probed.set()
                print("PROBED", flush=True)
            return
        key_signal = str(sample.key_expr).rsplit("/", 1)[-1]
        with lock:
            if key_signal != message.signal:
                mismatched += 1
            received.setdefault(message.signal, []).append(message.seq)
            n_valid += 1
            if n_valid >= count:
                done.set()

    with zenoh.open(embedded_config(listen=[listen], admin_space=True)) as session:
        with session.declare_subscriber(KeySpace().sensors(), on_sample):
            endpoint = bound_endpoints(session)[0]
            print(f"READY {endpoint}", flush=True)
            done.wait(timeout_s)
        with lock:
            result = {
                "received": received,
                "rejects": rejects.snapshot(),
                "mismatched": mismatched,
            }
    print(f"RESULT {json.dumps(result)}", flush=True)
    return 0


def _router(listen: str) -> int:
    import zenoh

    from services.bus.zenoh_config import bound_endpoints, router_config

    with zenoh.open(router_config(listen=[listen])) as session:
        endpoint = bound_endpoints(session)[0]
        print(f"READY {endpoint}", flush=True)
        sys.stdin.read()  # until the parent closes our stdin
    return 0


def _router_file(path: str) -> int:
    import zenoh

    with zenoh.open(zenoh.Config.from_file(path)):
        print("READY", flush=True)
        sys.stdin.read()  # until the parent closes our stdin
    return 0


def main(argv: list[str]) -> int:
    role, *args = argv
    if role == "subscribe":
        return _subscribe(args[0], int(args[1]), float(args[2]))
    if role == "router":
        return _router(args[0])
    if role == "router-file":
        return _router_file(args[0])
    raise SystemExit(f"unknown role {role!r}")


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
