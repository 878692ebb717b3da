"""rerun's web viewer served on loopback, offline: a recording, or a live twin's stream.

The viewer ships inside the rerun wheel: ``rerun --serve-web --bind 127.0.0.1`` serves
its page and WebAssembly over HTTP and hosts a gRPC server (the recording given, or what
an SDK streams to it). Its page asks the internet for four things, none of which it
needs (seen in headless Chromium's DevTools with every host but loopback unreachable,
rerun 0.41; docs/recording.md): the Inter web font of its loading text
(``fonts.googleapis.com``), the examples of its welcome screen
(``app.rerun.io/version/…/examples_manifest.json``), its newest release
(``api.github.com/repos/rerun-io/rerun/releases/latest``) and usage statistics
(``tel.rerun.io/api/pog``). So the page is served through a small front on loopback
that forwards every request to rerun's own HTTP port, drops the font's links from
``index.html`` and sends a Content-Security-Policy with every answer that lets the page
connect to loopback only: the browser refuses the other three itself, and no request
leaves the machine (the viewer logs "Failed to fetch" for them in the browser's console
and works on).

``WebViewer`` runs it: the rerun process in a session of its own (``bin/rerun`` is a
wrapper; the real binary is its child, and both are stopped as a group), the front on a
thread. ``url`` is what a browser opens; ``grpc_url`` what a twin streams to
(``TwinRecorder(viewer_url=…)``, ``boiler-twin twin --viewer``).
"""

from __future__ import annotations

import contextlib
import os
import re
import signal
import socket
import subprocess
import sys
import threading
import time
import urllib.error
import urllib.parse
import urllib.request
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path
from types import TracebackType
from typing import Final

LOOPBACK: Final = "127.0.0.1"
CSP: Final = (
    "connect-src 'self' http://127.0.0.1:* http://localhost:* ws://127.0.0.1:* data: blob:; "
    "font-src 'self' data:; style-src 'self' 'unsafe-inline'; "
    "script-src 'self' 'unsafe-inline' 'unsafe-eval' 'wasm-unsafe-eval'"
)
"""What the page may load: from loopback only (its scripts and styles from itself)."""
_FONT_LINKS: Final = re.compile(
    rb"<link[^>]*(?:fonts\.googleapis\.com|fonts\.gstatic\.com)[^>]*/?>", re.S
)
START_TIMEOUT_S: Final = 30.0


STOP_WAIT_S: Final = 5.0
"""Seconds rerun's process group has to end after SIGTERM before SIGKILL."""


class ViewerError(RuntimeError):
    """The web viewer could not start; the message says why, in one line."""


def free_port() -> int:
    with socket.socket() as s:
        s.bind((LOOPBACK, 0))
        return int(s.getsockname()[1])


def _listening(port: int) -> bool:
    with socket.socket() as s:
        s.settimeout(0.2)
        return s.connect_ex((LOOPBACK, port)) == 0


def _group_gone(proc: subprocess.Popen[bytes], wait_s: float) -> bool:
    """Whether every process of ``proc``'s group ended within ``wait_s`` (the wrapper
    reaped: its child, the binary, is not ours to wait for)."""
    deadline = time.monotonic() + wait_s
    while time.monotonic() < deadline:
        proc.poll()
        try:
            os.killpg(proc.pid, 0)
        except ProcessLookupError:
            return True
        time.sleep(0.05)
    return False


def offline_page(html: bytes) -> bytes:
    """rerun's ``index.html`` without its web font's links (the canvas has its fonts)."""
    return _FONT_LINKS.sub(b"", html)


def _front(upstream: int) -> type[BaseHTTPRequestHandler]:
    """A request handler forwarding GETs to rerun's HTTP port ``upstream``."""

    class Front(BaseHTTPRequestHandler):
        def do_GET(self) -> None:
            path = urllib.parse.urlsplit(self.path).path or "/"
            try:
                with urllib.request.urlopen(f"http://{LOOPBACK}:{upstream}{path}", timeout=30) as r:
                    body, status, kind = r.read(), r.status, r.headers.get("Content-Type")
            except urllib.error.HTTPError as err:
                body, status, kind = err.read(), err.code, err.headers.get("Content-Type")
            except OSError as err:
                self.send_error(502, f"rerun's web server: {err}")
                return
            if path in ("/", "/index.html"):
                body = offline_page(body)
            self.send_response(status)
            if kind:
                self.send_header("Content-Type", kind)
            self.send_header("Content-Length", str(len(body)))
            self.send_header("Content-Security-Policy", CSP)
            self.send_header("Cache-Control", "no-store")
            self.end_headers()
            self.wfile.write(body)

        def log_message(self, *args: object) -> None:
            pass

    return Front


class WebViewer:
    """rerun's web viewer on loopback (module docstring): ``with WebViewer(rrd) as v:``
    serves until the block ends; ``port`` the page's, ``grpc_port`` the data's (0: a
    free one). ``recording`` None: an empty server a twin streams to."""

    def __init__(
        self,
        recording: Path | None = None,
        *,
        port: int = 0,
        grpc_port: int = 0,
        memory_limit: str = "1GiB",
    ) -> None:
        self.recording = recording
        self.port = port or free_port()
        self.grpc_port = grpc_port or free_port()
        self.memory_limit = memory_limit
        self._rerun: subprocess.Popen[bytes] | None = None
        self._server: ThreadingHTTPServer | None = None

    @property
    def grpc_url(self) -> str:
        return f"rerun+http://{LOOPBACK}:{self.grpc_port}/proxy"

    @property
    def url(self) -> str:
        return f"http://{LOOPBACK}:{self.port}/?url={urllib.parse.quote(self.grpc_url, safe='')}"

    def start(self) -> WebViewer:
        """Start rerun and the front; ViewerError if either cannot listen in time."""
        for port in (self.port, self.grpc_port):
            if _listening(port):
                raise ViewerError(f"port {port} on {LOOPBACK}: already in use")
        upstream = free_port()
        args = [
            sys.executable, "-m", "rerun_cli", "--serve-web", "--bind", LOOPBACK,
            "--web-viewer-port", str(upstream), "--port", str(self.grpc_port),
            "--server-memory-limit", self.memory_limit,
            "--cors-allow-origin", f"http://{LOOPBACK}:{self.port}",
            "--cors-allow-origin", f"http://localhost:{self.port}",
        ]  # fmt: skip
        if self.recording is not None:
            args.append(str(self.recording))
        env = {**os.environ, "RERUN_ANALYTICS": "0"}  # the binary's own statistics, off
        self._rerun = subprocess.Popen(
            args,
            stdin=subprocess.DEVNULL,
            stdout=subprocess.DEVNULL,
            stderr=subprocess.PIPE,
            env=env,
            start_new_session=True,  # the wrapper and the viewer binary: one group to stop
        )
        deadline = time.monotonic() + START_TIMEOUT_S
        while not (_listening(upstream) and _listening(self.grpc_port)):
            if self._rerun.poll() is not None:
                err = (self._rerun.stderr.read() if self._rerun.stderr else b"").decode()
                last = " ".join((err.strip().splitlines() or ["no message"])[-1].split())
                self.stop()
                raise ViewerError(f"rerun's web viewer ended at start: {last}")
            if time.monotonic() > deadline:
                self.stop()
                raise ViewerError(f"rerun's web viewer did not listen within {START_TIMEOUT_S:g} s")
            time.sleep(0.1)
        if self._rerun.stderr is not None:  # drained, so that rerun never blocks on it
            threading.Thread(target=self._rerun.stderr.read, daemon=True).start()
        try:
            self._server = ThreadingHTTPServer((LOOPBACK, self.port), _front(upstream))
        except OSError as err:
            self.stop()
            raise ViewerError(f"port {self.port} on {LOOPBACK}: {err.strerror}") from None
        self._server.daemon_threads = True
        threading.Thread(target=self._server.serve_forever, name="viewer", daemon=True).start()
        return self

    def alive(self) -> bool:
        """Whether rerun still runs."""
        return self._rerun is not None and self._rerun.poll() is None

    def stop(self) -> None:
        """Stop the front, then rerun's process group (SIGTERM, SIGKILL after 5 s)."""
        if self._server is not None:
            self._server.shutdown()
            self._server.server_close()
            self._server = None
        proc, self._rerun = self._rerun, None
        if proc is None:
            return
        for sig in (signal.SIGTERM, signal.SIGKILL):
            try:
                os.killpg(proc.pid, sig)
            except ProcessLookupError:
                break
            if _group_gone(proc, STOP_WAIT_S):
                break
        with contextlib.suppress(subprocess.TimeoutExpired):
            proc.wait(1.0)

    def __enter__(self) -> WebViewer:
        return self.start()

    def __exit__(
        self,
        kind: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.stop()
