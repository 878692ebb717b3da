"""The twin's per-scan cost on a small fleet, split into offer, advance and diagnose.

One process, one code base: run it under two checkouts (``PYTHONPATH=<checkout>``) in
the same session to compare them; the machine is noisy, so alternate the runs. Wall time
per part, and the process's CPU time per scan (the steadier figure on a shared machine).

    PYTHONPATH=. .venv/bin/python bench/twin_scan.py [--boilers 2] [--scans 600] [--groups 1]

``--groups G`` serves the boilers as G core fleets of n/G boilers, scanned one after
the other (what a twin service does with a manifest whose boilers the twin cannot put
in one fleet: a rating or alarm set of their own; before 2026-12-25 a coefficient set).
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from twin_core.twin.fleet import FleetTwin, TwinConfig

VALUES = np.array([16.0, 0.0, 0.0, 59.0, 22.0, 15.0, 3.0])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--boilers", type=int, default=2)
    ap.add_argument("--scans", type=int, default=600)
    ap.add_argument("--groups", type=int, default=1, help="core fleets the boilers are split into")
    args = ap.parse_args()
    n, warm = args.boilers, args.scans // 3
    if not 1 <= args.groups <= n or n % args.groups:
        ap.error(f"--groups {args.groups} must divide --boilers {n}")
    m = n // args.groups
    twins = [FleetTwin(m, TwinConfig()) for _ in range(args.groups)]
    b = np.repeat(np.arange(m), len(VALUES))
    j = np.tile(np.arange(len(VALUES)), m)
    spent, cpu = np.zeros(3), np.zeros(3)
    for k in range(args.scans):
        for twin in twins:
            c0, t0 = time.process_time(), time.perf_counter()
            twin.offer_many(b, j, np.full(len(b), 0.1 * k), np.full(len(b), k), VALUES[j])
            c1, t1 = time.process_time(), time.perf_counter()
            twin.advance(defer_diagnostics=True)
            c2, t2 = time.process_time(), time.perf_counter()
            twin.diagnose_pending()
            c3, t3 = time.process_time(), time.perf_counter()
            if k >= warm:
                spent += (t1 - t0, t2 - t1, t3 - t2)
                cpu += (c1 - c0, c2 - c1, c3 - c2)
    per, per_cpu = (x / (args.scans - warm) * 1e3 for x in (spent, cpu))
    print(
        f"{n} boilers in {args.groups} fleet(s), per scan: offer {per[0]:.2f} ms, "
        f"advance {per[1]:.2f} ms, "
        f"diagnose {per[2]:.2f} ms, total {per.sum():.2f} ms; CPU: offer {per_cpu[0]:.2f}, "
        f"advance {per_cpu[1]:.2f}, diagnose {per_cpu[2]:.2f}, total {per_cpu.sum():.2f} ms"
    )


if __name__ == "__main__":
    main()
