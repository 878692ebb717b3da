"""Ship to shore: a link cut for a minute, and what shore lost.

    .venv/bin/python bench/shore.py            # a 60 s cut, then a 60 s silence (~4 min)
    .venv/bin/python bench/shore.py --cut 20   # shorter
    .venv/bin/python bench/shore.py --secured  # over the secured link (secure init --shore)

Runs the voyage of tests/test_ship_to_shore.py (a vessel router with sensors, twin and a
recorder; a shore router with a recorder and the API; a TCP link between the routers)
and cuts the link: first closed (the routers see it at once), then silent (connections
open, nothing passes: seen when zenoh's lease runs out). Prints, for each, how soon the
API said the vessel was out of contact, the states and alarm events lost ashore (the
run asserts none: every document aboard is ashore, in order, once), the forecasts shore
did not get (the twin keeps only its last 10 per boiler for recovery, by design) and the
time shore took to catch up after the link healed. ``--secured``: the same over the
routers and client configs of ``boiler-twin secure init --shore`` (mutual TLS on the
link, passwords, access control on both sides; tests/test_shore_security.py).
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from tests.test_ship_to_shore import Topology, run_link_cut
from tests.test_shore_security import secured_topology


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--cut", type=float, default=60.0, help="wall seconds the link is down")
    ap.add_argument("--secured", action="store_true", help="over the secured link")
    args = ap.parse_args()
    print(
        f"{'link':<8} {'cut s':>6} {'seen s':>7} {'caught up s':>12} {'states':>7} "
        f"{'events in cut':>14} {'lost':>5} {'forecasts missed':>17}"
    )
    for silent in (False, True):
        with tempfile.TemporaryDirectory() as tmp:
            top: Topology | None = secured_topology(Path(tmp)) if args.secured else None
            f = run_link_cut(Path(tmp), args.cut, silent=silent, topology=top)
        link = "silent" if silent else "closed"
        print(
            f"{link:<8} {f['cut_s']:>6.0f} {f['cut_seen_by_api_s']:>7.2f} "
            f"{f['catch_up_s']:>12.2f} {f['states_aboard']:>7.0f} "
            f"{f['alarm_events_during_cut']:>14.0f} {f['states_lost_ashore']:>5.0f} "
            f"{f['forecasts_missed_ashore']:>17.0f}",
            flush=True,
        )


if __name__ == "__main__":
    main()
