"""Services run as real processes for the end-to-end tests: start, wait ready, stop."""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path
from types import TracebackType
from typing import Any, Self

REPO = Path(__file__).resolve().parents[1]
START_S = 120.0
"""How long a twin is given to say it is ready: the first to start in a fresh clone compiles
numba's kernels into the empty cache, which took over 30 s at a load of 3 on 2 cores
(tests/test_api_live.py's module fixture failed so); later starts load them in about 1 s."""


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def run_cli(
    *args: str, cwd: Path | None = None, timeout_s: float = 120.0
) -> subprocess.CompletedProcess[str]:
    """``python -m boiler_twin ARGS`` run to its end, its output captured."""
    return subprocess.run(
        [sys.executable, "-m", "boiler_twin", *args],
        capture_output=True,
        text=True,
        timeout=timeout_s,
        cwd=cwd,
    )


class BoilerTwin:
    """``python -m boiler_twin COMMAND ARGS`` with stdout and stderr read on threads."""

    def __init__(self, command: str, *args: str, env: dict[str, str] | None = None) -> None:
        """``env``: variables added to this process's environment."""
        env = {**os.environ, **(env or {})}
        env["PYTHONPATH"] = os.pathsep.join(p for p in (str(REPO), env.get("PYTHONPATH", "")) if p)
        env["PYTHONUNBUFFERED"] = "1"
        self.command = command
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "boiler_twin", command, *args],
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
            cwd=REPO,
            env=env,
        )
        self.lines: list[str] = []
        self.stdout: list[str] = []
        self.stderr: list[str] = []
        self._cv = threading.Condition()
        assert self.proc.stdout is not None and self.proc.stderr is not None
        self._threads = [
            threading.Thread(target=self._read, args=(self.proc.stdout, True), daemon=True),
            threading.Thread(target=self._read, args=(self.proc.stderr, False), daemon=True),
        ]
        for t in self._threads:
            t.start()

    def _read(self, stream: Any, is_stdout: bool) -> None:
        for line in stream:
            with self._cv:
                self.lines.append(line.rstrip("\n"))
                (self.stdout if is_stdout else self.stderr).append(line.rstrip("\n"))
                self._cv.notify_all()

    def wait_for(self, text: str, timeout_s: float = 30.0) -> str:
        """The first output line containing ``text``; AssertionError with the output if none."""
        deadline = time.monotonic() + timeout_s
        with self._cv:
            while True:
                for line in self.lines:
                    if text in line:
                        return line
                left = deadline - time.monotonic()
                if left <= 0 or (self.proc.poll() is not None and not self._alive_readers()):
                    break
                self._cv.wait(min(left, 0.1))
        raise AssertionError(f"{self.command}: no line with {text!r}; output:\n" + self.output())

    def _alive_readers(self) -> bool:
        return any(t.is_alive() for t in self._threads)

    def output(self) -> str:
        with self._cv:
            return "\n".join(self.lines)

    def stop(self, sig: signal.Signals = signal.SIGINT, timeout_s: float = 20.0) -> int:
        if self.proc.poll() is None:
            self.proc.send_signal(sig)
        try:
            rc = self.proc.wait(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()
            for t in self._threads:
                t.join(timeout=5.0)
            raise AssertionError(
                f"boiler-twin {self.proc.args[3]} did not exit within {timeout_s:g} s of "
                f"{sig.name}; "
                f"it printed:\n{self.output()}"
            ) from None
        for t in self._threads:
            t.join(timeout=5.0)
        return rc

    def wait(self, timeout_s: float = 60.0) -> int:
        rc = self.proc.wait(timeout=timeout_s)
        for t in self._threads:
            t.join(timeout=5.0)
        return rc

    def summary(self) -> dict[str, Any]:
        """The JSON summary a service prints last with --json-summary."""
        data: dict[str, Any] = json.loads(self.stdout[-1])
        return data

    def kill(self) -> None:
        """SIGKILL, if it still runs, and reap it."""
        if self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait()

    def __enter__(self) -> Self:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.kill()
