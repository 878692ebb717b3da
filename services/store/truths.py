"""Fault truths into the voyage store, where a simulator runs (``boiler-twin sensors``,
the demo): the same FaultTruth documents it publishes on ``.../sim/truth``."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from services.bus import BoilerId
from services.store.twin import fault_columns
from services.store.writer import RunInfo, StoreWriter

if TYPE_CHECKING:
    from services.bus.schemas import FaultTruth


class TruthStore:
    """A simulator's fault truths, per boiler (``boilers``: the simulator's, in order)."""

    def __init__(self, root: Path, run: RunInfo, boilers: Sequence[BoilerId]) -> None:
        self.writer = StoreWriter(root, run)
        self.parts = np.array([self.writer.partition(b.vessel, b.boiler) for b in boilers])

    def __call__(self, truths: Sequence[tuple[int, FaultTruth]]) -> None:
        if truths:
            docs: list[dict[str, Any]] = [t.model_dump() for _, t in truths]
            self.writer.append("faults", self.parts[[b for b, _ in truths]], fault_columns(docs))

    def close(self) -> list[str]:
        return self.writer.close().problems()
