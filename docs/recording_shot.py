"""A screenshot of a twin recording in rerun's web viewer, in headless Chromium.

    .venv/bin/python docs/recording_shot.py out/demo/twin.rrd docs/img/recording.png \\
        --click 210,50     # the third tab's title at 1600×1200: the demo's aurora/b2

Serves rerun's web viewer, which ships inside the rerun wheel, on loopback (``rerun
--serve-web --bind 127.0.0.1``), and beside it over HTTP the recording, which the page
loads by URL (with the blueprint inside it; ``--click`` a tab's title to open it); lets
Debian's Chromium (``apt-get install chromium``) render them with software WebGL, and
takes the screenshot over Chromium's DevTools protocol after ``--wait`` seconds of real
time (the viewer is WebAssembly, which a headless ``--screenshot`` does not wait for).
"""

from __future__ import annotations

import argparse
import base64
import json
import os
import shutil
import signal
import socket
import struct
import subprocess
import sys
import tempfile
import threading
import time
import urllib.parse
import urllib.request
from functools import partial
from http.server import SimpleHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path

CHROMIUM_FLAGS = (
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--use-angle=swiftshader",
    "--enable-unsafe-swiftshader",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--hide-scrollbars",
)


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


class DevTools:
    """The least of a WebSocket client (RFC 6455: one masked text frame out, whole frames
    in) that speaks Chromium's DevTools protocol to one page, on loopback."""

    def __init__(self, ws_url: str) -> None:
        rest = ws_url.removeprefix("ws://")
        hostport, path = rest.split("/", 1)
        host, port = hostport.split(":")
        self.sock = socket.create_connection((host, int(port)), timeout=60)
        key = base64.b64encode(os.urandom(16)).decode()
        self.sock.sendall(
            f"GET /{path} HTTP/1.1\r\nHost: {hostport}\r\nUpgrade: websocket\r\n"
            f"Connection: Upgrade\r\nSec-WebSocket-Key: {key}\r\n"
            "Sec-WebSocket-Version: 13\r\n\r\n".encode()
        )
        head = b""
        while b"\r\n\r\n" not in head:
            head += self.sock.recv(1)
        if b" 101 " not in head.split(b"\r\n", 1)[0]:
            raise RuntimeError(f"no WebSocket from {ws_url}: {head[:80]!r}")
        self.next_id = 0
        self.events: list[dict[str, object]] = []  # what came between the answers

    def _exact(self, n: int) -> bytes:
        out = b""
        while len(out) < n:
            part = self.sock.recv(n - len(out))
            if not part:
                raise RuntimeError("DevTools closed the connection")
            out += part
        return out

    def _frame(self) -> bytes:
        b0, b1 = self._exact(2)
        n = b1 & 0x7F
        if n == 126:
            n = struct.unpack(">H", self._exact(2))[0]
        elif n == 127:
            n = struct.unpack(">Q", self._exact(8))[0]
        data = self._exact(n)
        return data if b0 & 0x80 else data + self._frame()  # FIN, or a continuation

    def call(self, method: str, **params: object) -> dict[str, object]:
        self.next_id += 1
        payload = json.dumps({"id": self.next_id, "method": method, "params": params}).encode()
        mask = os.urandom(4)
        n = len(payload)
        head = bytes([0x81]) + (
            bytes([0x80 | n]) if n < 126 else bytes([0x80 | 126]) + struct.pack(">H", n)
        )
        body = bytes(c ^ mask[i % 4] for i, c in enumerate(payload))
        self.sock.sendall(head + mask + body)
        while True:
            msg = json.loads(self._frame())
            if msg.get("id") == self.next_id:
                result: dict[str, object] = msg.get("result", {})
                return result
            self.events.append(msg)


def page_socket(port: int, timeout_s: float = 30.0) -> str:
    """The DevTools WebSocket of the browser's first page."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        try:
            with urllib.request.urlopen(f"http://127.0.0.1:{port}/json/list") as r:
                pages = [p for p in json.load(r) if p.get("type") == "page"]
            if pages:
                return str(pages[0]["webSocketDebuggerUrl"])
        except OSError:
            pass
        time.sleep(0.5)
    raise RuntimeError(f"no DevTools on port {port}")


def close_browser(port: int) -> None:
    """Ask Chromium to close (its processes leave the wrapper's process group)."""
    with urllib.request.urlopen(f"http://127.0.0.1:{port}/json/version") as r:
        DevTools(str(json.load(r)["webSocketDebuggerUrl"])).call("Browser.close")


class _Files(SimpleHTTPRequestHandler):
    """The recording and the layout, to the viewer's page on another port (CORS)."""

    def end_headers(self) -> None:
        self.send_header("Access-Control-Allow-Origin", "*")
        super().end_headers()

    def log_message(self, *args: object) -> None:
        pass


def shot(rrd: Path, png: Path, size: str, wait_s: float, click: tuple[int, int] | None) -> None:
    work = Path(tempfile.mkdtemp(prefix="recording-shot-"))
    shutil.copy(rrd, work / "twin.rrd")
    files = ThreadingHTTPServer(("127.0.0.1", 0), partial(_Files, directory=str(work)))
    threading.Thread(target=files.serve_forever, daemon=True).start()
    web, grpc = free_port(), free_port()
    viewer = subprocess.Popen(
        [sys.executable, "-m", "rerun_cli", "--serve-web", "--bind", "127.0.0.1",
         "--web-viewer-port", str(web), "--port", str(grpc)],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        start_new_session=True,  # the wrapper and the viewer binary: one group to stop
    )  # fmt: skip
    try:
        time.sleep(3.0)
        here = f"http://127.0.0.1:{files.server_address[1]}"
        sources = "&".join(
            "url=" + urllib.parse.quote(f"{here}/{name}", safe="") for name in ("twin.rrd",)
        )
        devtools = free_port()
        browser = subprocess.Popen(
            ["chromium", *CHROMIUM_FLAGS, f"--user-data-dir={work / 'profile'}",
             f"--window-size={size}", f"--remote-debugging-port={devtools}",
             f"http://127.0.0.1:{web}/?{sources}"],
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
        )  # fmt: skip
        try:
            page = DevTools(page_socket(devtools))
            time.sleep(wait_s)  # the viewer's WebAssembly loads, then the recording
            if click is not None:  # a tab's title, say
                x, y = click
                for kind in ("mouseMoved", "mousePressed", "mouseReleased"):
                    page.call(
                        "Input.dispatchMouseEvent", type=kind, x=x, y=y, button="left", clickCount=1
                    )
                time.sleep(max(20.0, wait_s / 2))  # the software renderer is slow
            data = page.call("Page.captureScreenshot", format="png")["data"]
            png.parent.mkdir(parents=True, exist_ok=True)
            png.write_bytes(base64.b64decode(str(data)))
        finally:
            close_browser(devtools)
            browser.wait(30)
    finally:
        os.killpg(viewer.pid, signal.SIGTERM)
        viewer.wait(10)
        files.shutdown()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("rrd", type=Path)
    parser.add_argument("png", type=Path)
    parser.add_argument("--click", default=None, help="X,Y: a click there (a tab) first")
    parser.add_argument("--size", default="1600,1200")
    parser.add_argument("--wait", type=float, default=30.0, help="seconds the page renders")
    args = parser.parse_args()
    click = tuple(int(v) for v in args.click.split(",")) if args.click else None
    shot(args.rrd, args.png, args.size, args.wait, click)  # type: ignore[arg-type]
    print(args.png)


if __name__ == "__main__":
    main()
