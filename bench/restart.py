"""False alarms of a twin restarted during faults, with and without its snapshot.

The cases of tests/test_twin_restart.py (tests/restarts.py: four boilers, each with its
own fault, restarted twice per voyage while the faults are active, a few seconds of
samples lost, compared for 40 s with the twin that ran on), run twice: restarted with
the snapshot (resumed), and with the alarm states alone (as before snapshots). Prints,
per restart, the alarms the restarted twin raised that the unrestarted one did not
(false) and the active ones it lost (forgotten).

    PYTHONPATH=. .venv/bin/python bench/restart.py [--window 40]
"""

from __future__ import annotations

import argparse

from tests.restarts import run
from tests.test_twin_restart import VOYAGES


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--window", type=float, default=40.0)
    args = ap.parse_args()
    totals = {True: [0, 0, 0], False: [0, 0, 0]}
    print("seed  restart  gap   snapshot  false  forgotten  which")
    for seed, onset, restarts in VOYAGES:
        for resume in (True, False):
            _, done = run(seed, onset, restarts, args.window, resume=resume)
            for r in done:
                t = totals[resume]
                t[0] += 1
                t[1] += len(r.false_alarms)
                t[2] += len(r.forgotten)
                which = ", ".join(
                    [f"+b{b + 1} {a}" for b, a in sorted(r.false_alarms)]
                    + [f"-b{b + 1} {a}" for b, a in sorted(r.forgotten)]
                )
                print(
                    f"{seed:>4}  {r.at_s:>7.0f}  {r.gap_s:>3.0f}   {'yes' if resume else 'no':<8}"
                    f"  {len(r.false_alarms):>5}  {len(r.forgotten):>9}  {which}"
                )
    for resume, (n, false, lost) in totals.items():
        print(
            f"{'with' if resume else 'without'} the snapshot: {false} false alarms and "
            f"{lost} forgotten in {n} restarts of a fleet of 4 faulty boilers"
        )


if __name__ == "__main__":
    main()
