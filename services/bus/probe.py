"""Is anyone there? A liveliness probe for healthchecks (docker-compose.yml):

    python -m services.bus.probe --zenoh-config F --liveliness 'fleet/aurora/*/twin/alive'

Opens a session (a config file, or ``--connect E`` as a client), asks zenoh for the
liveliness tokens matching the key expression and exits 0 if at least one answers within
``--timeout`` seconds (printing how many), 1 if none does, 2 with one line for a bad
argument or a session that cannot open.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence

import zenoh

from services.bus.zenoh_config import fleet_config


def cli(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m services.bus.probe", description=__doc__)
    p.add_argument("--liveliness", required=True, metavar="KEYEXPR", help="tokens to look for")
    p.add_argument("--zenoh-config", metavar="FILE", help="a zenoh config file (JSON5)")
    p.add_argument("--connect", action="append", default=[], metavar="ENDPOINT")
    p.add_argument("--timeout", type=float, default=5.0, metavar="S")
    args = p.parse_args(argv)
    try:
        config = fleet_config(args.connect, config_file=args.zenoh_config)
        with zenoh.open(config) as session:
            replies = session.liveliness().get(args.liveliness, timeout=args.timeout)
            found = sum(1 for r in replies if r.ok is not None)
    except (ValueError, zenoh.ZError) as err:
        print(f"probe: error: {err}", file=sys.stderr)
        return 2
    print(f"probe: {found} liveliness tokens on {args.liveliness}")
    return 0 if found else 1


if __name__ == "__main__":
    sys.exit(cli())
