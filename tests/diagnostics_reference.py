"""A stored summary of ``diagnostics.step``'s outputs over the fault suite of
tests/test_diagnostics.py (its ``suite`` fixture: every fault kind but fouling, seed 11,
240 s), taken from the single-function step before it was split into detector families:
the composed step is held to it.

The summary per boiler and condition value: the sum of its finite values over every tick
and the number of ticks it was NaN; the values themselves every SNAPSHOT_EVERY ticks; the
ticks each signal was left out, each boiler secured, trusted, and the sum of ``believed``.

Rewrite it (after a change meant to change the outputs) with

    PYTHONPATH=. .venv/bin/python -m tests.diagnostics_reference
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from twin_core.twin import diagnostics as dg

PATH = Path(__file__).parent / "data" / "diagnostics_reference.npz"
SNAPSHOT_EVERY = 600


class Summary:
    """Accumulates the summary tick by tick (``add`` is a run_batch ``on_tick``)."""

    def __init__(self) -> None:
        self.ticks = 0
        self.parts: dict[str, np.ndarray] = {}
        self.snapshots: list[np.ndarray] = []

    def _sum(self, name: str, x: np.ndarray) -> None:
        x = np.asarray(x, dtype=np.float64)
        self.parts[name] = self.parts.get(name, np.zeros_like(x)) + x

    def add(self, t_s: float, out: dg.Output) -> None:
        v = out.values
        finite = np.isfinite(v)
        self._sum("finite_sum", np.where(finite, v, 0.0))
        self._sum("nan_ticks", np.isnan(v))
        self._sum("inf_ticks", np.isinf(v))
        self._sum("exclude_ticks", out.exclude)
        self._sum("secured_ticks", out.secured)
        self._sum("trusted_ticks", out.trusted)
        self._sum("believed_sum", out.believed)
        self.ticks += 1
        if self.ticks % SNAPSHOT_EVERY == 0:
            self.snapshots.append(v.copy())

    def arrays(self) -> dict[str, np.ndarray]:
        return {
            **self.parts,
            "snapshots": np.array(self.snapshots),
            "ticks": np.array(self.ticks),
            "conditions": np.array(dg.CONDITIONS),
        }


def write() -> None:
    from tests.test_diagnostics import DURATION_S, TEST_CASES, run_suite

    summary = Summary()
    run_suite(summary.add)
    np.savez_compressed(PATH, **summary.arrays())
    print(f"{PATH}: {len(TEST_CASES) + 1} boilers, {DURATION_S:g} s, {summary.ticks} ticks")


if __name__ == "__main__":
    write()
