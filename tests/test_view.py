"""``boiler-twin view`` on a real demo's recording, and ``demo --web``, looked at in
headless Chromium with every host but loopback unreachable: the panels of the leaking
boiler's tab hold data (the estimate, the forecast and the disturbance in their colours,
each plot row drawn), the page asked nothing of the internet, and a SIGTERM stops the
viewer with its children."""

from __future__ import annotations

import io
import os
import shutil
import signal
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from dashboards.browser import Shot, screenshot
from tests.processes import BoilerTwin, free_port, run_cli

pytestmark = pytest.mark.skipif(shutil.which("chromium") is None, reason="no chromium")

B2_TAB = (210, 50)
"""The title of the third tab, the demo's aurora/b2 (where it is at CLICK_SIZE)."""
ESTIMATE, FORECAST, DISTURBANCE = (31, 119, 180), (255, 127, 14), (214, 39, 40)
"""dashboards/live.py's colours: a twin estimate's mean, a forecast's, a disturbance's."""
WAIT_S, AFTER_CLICK_S = 15.0, 10.0
"""Real seconds the page is given to load, and to draw a tab once clicked (software WebGL)."""
STRIPS = [(0.05 + 0.05 * k, 0.10 + 0.05 * k) for k in range(13)]
"""Horizontal strips of a boiler's plots (fractions of the height, the page's upper 70 %,
where its plots and the alarm panels are; the left half)."""


@dataclass(frozen=True)
class WebDemo:
    """A real demo run with --web (2 boilers for 200 s, the leak on b2 from 100 s): its
    recording, the live viewer's screenshot once the run ended, the demo's output and
    the rerun processes left after it stopped."""

    rrd: Path
    shot: Shot
    output: str
    status: int
    left: list[int]


def viewer_shot(url: str) -> Shot:
    """The viewer at ``url`` in headless Chromium, b2's tab opened, its panels drawn."""
    return screenshot(
        url, wait_s=WAIT_S, clicks=(B2_TAB,), after_click_s=AFTER_CLICK_S, until=panels_hold_data
    )


@pytest.fixture(scope="module")
def web_demo(tmp_path_factory: pytest.TempPathFactory) -> WebDemo:
    out = tmp_path_factory.mktemp("view")
    port, grpc = free_port(), free_port()
    rrd = out / "twin.rrd"
    args = ("--duration", "200", "--speed", "20", "--no-api", "--rrd", str(rrd), "--web")
    with BoilerTwin("demo", *args, "--web-port", str(port), "--web-grpc-port", str(grpc)) as demo:
        line = demo.wait_for("web viewer (offline), open: ", 60.0)
        url = line.split("open: ", 1)[1].strip()
        demo.wait_for("the run ended; the web viewer serves it", 150.0)
        shot = viewer_shot(url)
        (out / "demo-web.png").write_bytes(shot.png)
        status = demo.stop(signal.SIGINT)
    return WebDemo(rrd, shot, demo.output(), status, rerun_processes(grpc))


def pixels_near(image: np.ndarray, rgb: tuple[int, int, int], tol: int = 12) -> int:
    return int((np.abs(image[..., :3].astype(int) - rgb) <= tol).all(axis=-1).sum())


def drawn(image: np.ndarray, rows: tuple[float, float]) -> float:
    """The share of a strip's pixels that are not its background (its commonest colour)
    nor near it: lines, bands, grid and text drawn there."""
    h, w = image.shape[:2]
    area = image[int(rows[0] * h) : int(rows[1] * h), w // 50 : w // 2, :3].astype(int)
    flat = area.reshape(-1, 3)
    colours, counts = np.unique(flat, axis=0, return_counts=True)
    background = colours[counts.argmax()]
    return float((np.abs(flat - background).max(axis=1) > 40).mean())


def rerun_processes(port: int) -> list[int]:
    """Processes of rerun serving on ``port`` (read from /proc)."""
    found = []
    for pid in filter(str.isdigit, os.listdir("/proc")):
        try:
            args = Path(f"/proc/{pid}/cmdline").read_bytes().split(b"\0")
        except OSError:
            continue
        if any(b"rerun" in a for a in args) and str(port).encode() in args:
            found.append(int(pid))
    return found


def measure(png: bytes) -> tuple[dict[str, int], dict[str, float]]:
    """Pixels of each of the twin's colours, and the share drawn of each plot area."""
    image = np.asarray(Image.open(io.BytesIO(png)).convert("RGB"))
    near = {
        "estimate": pixels_near(image, ESTIMATE),
        "forecast": pixels_near(image, FORECAST),
        "disturbance": pixels_near(image, DISTURBANCE),
    }
    return near, {f"{rows[0]:.2f}": drawn(image, rows) for rows in STRIPS}


def panels_hold_data(png: bytes) -> bool:
    """The estimate, forecast and disturbance drawn, and nearly every strip of the plots
    drawn in (an empty panel, "No data" in its middle, leaves two or three blank)."""
    near, shares = measure(png)
    blank = [at for at, share in shares.items() if share < 0.01]
    return min(near.values()) > 150 and len(blank) <= 1


def check_panels(png: bytes) -> None:
    assert panels_hold_data(png), measure(png)


@pytest.mark.timeout(420)
def test_view_serves_the_recording_offline_and_its_panels_hold_data(
    web_demo: WebDemo, tmp_path: Path
) -> None:
    port, grpc = free_port(), free_port()
    with BoilerTwin(
        "view", str(web_demo.rrd), "--port", str(port), "--grpc-port", str(grpc)
    ) as view:
        url = view.wait_for(f"http://127.0.0.1:{port}/?url=", 60.0).strip()
        assert rerun_processes(grpc)
        shot = viewer_shot(url)
        (tmp_path / "view.png").write_bytes(shot.png)
        assert view.stop(signal.SIGTERM) == 0, view.output()
    assert "view: stopped (SIGTERM)" in view.output()
    assert rerun_processes(grpc) == []  # the wrapper and the viewer binary both gone
    assert shot.off_machine() == [], shot.off_machine()
    assert any("127.0.0.1" in u and "re_viewer_bg.wasm" in u for u in shot.requests)
    check_panels(shot.png)


@pytest.mark.timeout(420)
def test_demo_web_streams_the_live_recording_to_the_viewer(web_demo: WebDemo) -> None:
    assert web_demo.status == 0, web_demo.output
    assert web_demo.rrd.exists() and web_demo.left == []
    assert web_demo.shot.off_machine() == []
    check_panels(web_demo.shot.png)


def test_view_refuses_what_is_not_a_recording(tmp_path: Path) -> None:
    text = tmp_path / "notes.rrd"
    text.write_text("not a recording")
    for target, why in (
        (text, "not a rerun recording"),
        (tmp_path / "missing.rrd", "No such file"),
        (tmp_path, "a directory"),
    ):
        done = run_cli("view", str(target))
        assert done.returncode == 2 and why in done.stderr, done.stderr
        assert len(done.stderr.strip().splitlines()) == 1, done.stderr
