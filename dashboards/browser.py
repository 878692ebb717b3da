"""Headless Chromium over its DevTools protocol, with the network closed but loopback:
screenshots of rerun's web viewer (docs/recording_shot.py, tests/test_view.py).

The viewer is WebAssembly drawing into a WebGL canvas, which ``chromium --headless
--screenshot`` does not wait for, and which needs software WebGL on a machine without a
GPU (SwiftShader). So Chromium runs with a DevTools port: the page is loaded, given
``wait_s`` of real time, clicked where asked (a tab's title), and captured; every
request it made and every one its Content-Security-Policy refused are noted. Every host
but loopback is unreachable (``OFFLINE_FLAGS``): names resolve to nothing, and
addresses go to a proxy that is not there.
"""

from __future__ import annotations

import base64
import json
import os
import shutil
import socket
import struct
import subprocess
import tempfile
import time
import urllib.parse
import urllib.request
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Final

CHROMIUM: Final = "chromium"
FLAGS: Final = (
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
OFFLINE_FLAGS: Final = (
    # loopback bypasses a proxy by Chromium's own rule; everything else goes to port 9
    "--proxy-server=127.0.0.1:9",
    "--host-resolver-rules=MAP * ~NOTFOUND, EXCLUDE 127.0.0.1, EXCLUDE localhost",
)
CLICK_SIZE: Final = (800, 450)
"""The page's size while it is clicked (CSS pixels): a frame drawn in software there takes
about a fifth of one at 1600 × 1200 (``_click``)."""
LOOPBACK_HOSTS: Final = frozenset({"127.0.0.1", "localhost", "[::1]"})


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

    def close(self) -> None:
        self.sock.close()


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
        tools = DevTools(str(json.load(r)["webSocketDebuggerUrl"]))
    tools.call("Browser.close")
    tools.close()


@dataclass
class Shot:
    """A screenshot and what the page asked the network for meanwhile."""

    png: bytes
    requests: list[str] = field(default_factory=list)  # every URL requested, in order
    refused: list[str] = field(default_factory=list)  # what the page's CSP refused

    def off_machine(self) -> list[str]:
        """The requests for a host that is not loopback (data: and blob: are local)."""
        out = []
        for url in self.requests:
            parts = urllib.parse.urlsplit(url)
            if parts.scheme in ("http", "https", "ws", "wss") and parts.hostname is not None:
                host = parts.hostname if ":" not in parts.hostname else f"[{parts.hostname}]"
                if host not in LOOPBACK_HOSTS:
                    out.append(url)
        return out


def screenshot(
    url: str,
    *,
    size: str = "1600,1200",
    wait_s: float = 30.0,
    clicks: tuple[tuple[int, int], ...] = (),
    after_click_s: float = 20.0,
    offline: bool = True,
    until: Callable[[bytes], bool] | None = None,
    retry_s: float = 150.0,
) -> Shot:
    """Load ``url`` in headless Chromium (offline: ``OFFLINE_FLAGS``), wait ``wait_s``,
    click each of ``clicks`` (x, y in CSS pixels, at CLICK_SIZE: put them where they are
    at that size), give the page ``after_click_s`` at ``size`` again, and capture it;
    with ``until``, clicked and captured again until ``until(png)`` holds or ``retry_s``
    more have passed (the last capture is returned either way)."""
    chromium = shutil.which(CHROMIUM)
    if chromium is None:
        raise RuntimeError("no chromium on PATH (Debian: apt-get install chromium)")
    profile = Path(tempfile.mkdtemp(prefix="chromium-"))
    devtools = free_port()
    browser = subprocess.Popen(
        [chromium, *FLAGS, *(OFFLINE_FLAGS if offline else ()), f"--user-data-dir={profile}",
         f"--window-size={CLICK_SIZE[0]},{CLICK_SIZE[1]}", f"--remote-debugging-port={devtools}",
         "about:blank"],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )  # fmt: skip
    try:
        page = DevTools(page_socket(devtools))
        page.call("Network.enable")
        page.call("Log.enable")
        page.call("Page.navigate", url=url)
        width, height = (int(v) for v in size.split(","))
        page.call("Emulation.setDeviceMetricsOverride", width=width, height=height,
                  deviceScaleFactor=1, mobile=False)  # fmt: skip
        _wait(page, wait_s)  # the viewer's WebAssembly loads, then the recording
        deadline = time.monotonic() + retry_s
        while True:
            if clicks:  # in the window, at CLICK_SIZE, then the page at its size again
                page.call("Emulation.clearDeviceMetricsOverride")
                _wait(page, 2.0)
                for x, y in clicks:
                    _click(page, x, y)
                    _wait(page, 2.0)
                page.call("Emulation.setDeviceMetricsOverride", width=width, height=height,
                          deviceScaleFactor=1, mobile=False)  # fmt: skip
                _wait(page, after_click_s)  # the software renderer is slow
            data = page.call("Page.captureScreenshot", format="png")["data"]
            if until is None or until(base64.b64decode(str(data))):
                break
            if time.monotonic() > deadline:
                break
        shot = Shot(base64.b64decode(str(data)))
        for event in page.events:
            params = event.get("params")
            if not isinstance(params, dict):
                continue
            if event.get("method") == "Network.requestWillBeSent":
                shot.requests.append(str(params["request"]["url"]))
            elif event.get("method") == "Log.entryAdded":
                text = str(params["entry"].get("text", ""))
                if "Content Security Policy" in text and text.startswith("Fetch API"):
                    shot.refused.append(text.split("cannot load ", 1)[-1].split(". ", 1)[0])
        page.close()
        return shot
    finally:
        try:
            close_browser(devtools)
            browser.wait(30)
        except (OSError, RuntimeError, subprocess.TimeoutExpired):
            browser.kill()
            browser.wait(10)
        shutil.rmtree(profile, ignore_errors=True)


def _click(page: DevTools, x: int, y: int) -> None:
    """A left click at (x, y) that egui takes for one: the pointer there first (egui
    hovers a frame late), then a press, a frame drawn, and the release. egui takes a
    press held over 0.8 s of its frames' clock for a drag, and with software WebGL on a
    loaded machine a frame of 1600 × 1200 took 1 to 3 s: hence CLICK_SIZE."""
    page.call("Input.dispatchMouseEvent", type="mouseMoved", x=x, y=y)
    _wait(page, 1.0)
    page.call("Input.dispatchMouseEvent", type="mousePressed", x=x, y=y, button="left",
              buttons=1, clickCount=1)  # fmt: skip
    page.call("Runtime.evaluate", awaitPromise=True,
              expression="new Promise(r => requestAnimationFrame(() => r(0)))")  # fmt: skip
    page.call("Input.dispatchMouseEvent", type="mouseReleased", x=x, y=y, button="left",
              buttons=0, clickCount=1)  # fmt: skip


def _wait(page: DevTools, seconds: float) -> None:
    """Let ``seconds`` of real time pass, collecting the page's events meanwhile."""
    deadline = time.monotonic() + seconds
    while time.monotonic() < deadline:
        page.call("Runtime.evaluate", expression="0")
        time.sleep(min(0.5, max(deadline - time.monotonic(), 0.0)))
