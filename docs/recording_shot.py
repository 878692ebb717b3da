"""A screenshot of a twin recording in rerun's web viewer, in headless Chromium.

    .venv/bin/python docs/recording_shot.py out/demo/twin.rrd docs/img/recording.png \\
        --tab aurora/b2

Serves the recording with the web viewer that ships inside the rerun wheel, on
loopback (``rerun --serve-web --bind 127.0.0.1``), with a blueprint that opens the tab
``--tab`` (a boiler, or "fleet"), and lets Debian's Chromium (``apt-get install
chromium``) render it with software WebGL and save the screenshot.
"""

from __future__ import annotations

import argparse
import os
import signal
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import rerun.blueprint as rrb

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from dashboards.blueprints import twin_blueprint  # noqa: E402
from dashboards.live import APP_ID  # noqa: E402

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


def opening_on(tab: str, boilers: list[str], prefix: str = "fleet") -> rrb.Blueprint:
    """The twin's blueprint with ``tab`` the open one."""
    bp = twin_blueprint(prefix, boilers)
    tabs = bp.root_container
    names = [str(c.name) for c in tabs.contents]
    bp.root_container = rrb.Tabs(*tabs.contents, active_tab=names.index(tab), name=tabs.name)
    return bp


def shot(rrd: Path, png: Path, tab: str, boilers: list[str], size: str, wait_s: float) -> None:
    work = Path(tempfile.mkdtemp(prefix="recording-shot-"))
    rbl = work / "layout.rbl"
    opening_on(tab, boilers).save(APP_ID, str(rbl))
    web, grpc = free_port(), free_port()
    viewer = subprocess.Popen(
        [sys.executable, "-m", "rerun_cli", "--serve-web", "--bind", "127.0.0.1",
         "--web-viewer-port", str(web), "--port", str(grpc), str(rrd), str(rbl)],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        start_new_session=True,  # the wrapper and the viewer binary: one group to stop
    )  # fmt: skip
    try:
        time.sleep(3.0)
        url = f"http://127.0.0.1:{web}/?url=rerun%2Bhttp://127.0.0.1:{grpc}/proxy"
        png.parent.mkdir(parents=True, exist_ok=True)
        subprocess.run(
            ["chromium", *CHROMIUM_FLAGS, f"--user-data-dir={work / 'profile'}",
             f"--window-size={size}", f"--virtual-time-budget={int(wait_s * 1000)}",
             f"--screenshot={png}", url],
            check=True,
            capture_output=True,
            timeout=wait_s + 120,
        )  # fmt: skip
    finally:
        os.killpg(viewer.pid, signal.SIGTERM)
        viewer.wait(10)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("rrd", type=Path)
    parser.add_argument("png", type=Path)
    parser.add_argument("--tab", default="fleet")
    parser.add_argument("--boilers", default="aurora/b1,aurora/b2")
    parser.add_argument("--size", default="1600,1200")
    parser.add_argument("--wait", type=float, default=30.0, help="seconds the page renders")
    args = parser.parse_args()
    shot(args.rrd, args.png, args.tab, args.boilers.split(","), args.size, args.wait)
    print(args.png)


if __name__ == "__main__":
    main()
