"""A screenshot of a twin recording in rerun's web viewer, in headless Chromium, offline.

    .venv/bin/python docs/recording_shot.py out/demo/twin.rrd docs/img/recording.png \\
        --click 210,50     # the third tab's title at 1600×1200: the demo's aurora/b2

Serves the recording as ``boiler-twin view`` does (dashboards.web_viewer: rerun's web
viewer from the wheel, on loopback, its page kept from the internet), lets Debian's
Chromium (``apt-get install chromium``) render it with software WebGL and every host but
loopback unreachable (dashboards.browser), and takes the screenshot after ``--wait``
seconds of real time (``--click`` a tab's title first). Prints the PNG's path and any
request the page made off the machine (none, with rerun 0.41).
"""

from __future__ import annotations

import argparse
import io
import sys
from pathlib import Path

import numpy as np
from PIL import Image

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:  # run as a script from a checkout
    sys.path.insert(0, str(ROOT))

from dashboards.browser import screenshot  # noqa: E402
from dashboards.web_viewer import WebViewer  # noqa: E402

ESTIMATE = np.array([31, 119, 180])
"""dashboards/live.py's colour of an estimate's mean: on a boiler's tab, not the fleet's."""


def shows_estimates(png: bytes) -> bool:
    """Whether a boiler's estimates are drawn (a click on its tab was taken)."""
    image = np.asarray(Image.open(io.BytesIO(png)).convert("RGB")).astype(int)
    return int((np.abs(image - ESTIMATE) <= 12).all(axis=-1).sum()) > 150


def shot(
    rrd: Path, png: Path, size: str, wait_s: float, clicks: tuple[tuple[int, int], ...]
) -> None:
    with WebViewer(rrd) as viewer:
        until = shows_estimates if clicks else None  # clicked again until a tab opened
        taken = screenshot(viewer.url, size=size, wait_s=wait_s, clicks=clicks, until=until)
    png.parent.mkdir(parents=True, exist_ok=True)
    png.write_bytes(taken.png)
    print(png)
    for url in taken.off_machine():
        print(f"requested off the machine: {url}", file=sys.stderr)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("rrd", type=Path)
    parser.add_argument("png", type=Path)
    parser.add_argument(
        "--click",
        action="append",
        default=[],
        help="X,Y: a click there (a boiler's tab) first; repeat",
    )
    parser.add_argument("--size", default="1600,1200")
    parser.add_argument("--wait", type=float, default=30.0, help="seconds the page renders")
    args = parser.parse_args()
    clicks = tuple((int(x), int(y)) for x, y in (c.split(",") for c in args.click))
    shot(args.rrd, args.png, args.size, args.wait, clicks)


if __name__ == "__main__":
    main()
