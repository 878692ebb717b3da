"""The voyage store kept from the bus: the twins' states, forecasts and alarm events as
published (the documents of services/bus/schemas.py), for ``boiler-twin recorder
--store`` (a shore site's store of a fleet).

The same tables as a twin's own store, from documents instead of arrays: a state's
variables become its columns, a forecast one row per signal with its curves over the
lead time. Documents are gathered here row by row (on zenoh's threads) and handed to the
writer as one chunk per kind at each ``flush`` (the recorder's timer), since a chunk per
message would cost the writer more than the message. A document that does not have the
fields its kind needs is counted as malformed and left out.
"""

from __future__ import annotations

import threading
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

import numpy as np
import orjson

from services.store.twin import alarm_columns
from services.store.writer import RunInfo, StoreWriter

Row = dict[str, Any]


def state_rows(doc: Mapping[str, Any]) -> list[Row]:
    """A TwinState document as one row of the states table."""
    row: Row = {"t_s": doc["t_s"], "model": doc["model"], "status": doc.get("status", "ok")}
    for name, est in doc["states"].items():
        row[name], row[f"{name}_std"] = est["mean"], est["std"]
    return [row]


def forecast_rows(doc: Mapping[str, Any]) -> list[Row]:
    """A Forecast document as one row per signal of the forecasts table."""
    issued = float(doc["issued_t_s"])
    lead = (np.asarray(doc["t_s"], dtype=np.float64) - issued).tolist()
    by_signal: dict[str, list[Any]] = {}
    for c in doc.get("crossings", []):
        by_signal.setdefault(c["signal"], []).append(c)
    common = {
        "issued_t_s": issued,
        "horizon_s": doc["horizon_s"],
        "coverage": doc.get("coverage", 0.9),
        "assumption": doc.get("assumption", "governors"),
        "demand_std_1min_pct": doc.get("demand_std_1min_pct"),
        "governor_step_s": doc.get("governor_step_s"),
        "lead_s": lead,
    }
    return [
        {
            **common,
            "signal": name,
            "unit": sig["unit"],
            "mean": sig["mean"],
            "lower": sig["lower"],
            "upper": sig["upper"],
            "crossings": orjson.dumps(by_signal[name]).decode() if name in by_signal else None,
        }
        for name, sig in doc["signals"].items()
    ]


def alarm_rows(doc: Mapping[str, Any]) -> list[Row]:
    """An AlarmEvent document as one row of the alarms table."""
    cols = alarm_columns([doc])
    return [{k: v[0] for k, v in cols.items()}]


CONVERTERS: dict[str, Callable[[Mapping[str, Any]], list[Row]]] = {
    "states": state_rows,
    "forecasts": forecast_rows,
    "alarms": alarm_rows,
}


class BusStore:
    """Documents from the bus into the store at ``root`` (see the module)."""

    def __init__(self, root: Path, run: RunInfo, **writer: Any) -> None:
        self.writer = StoreWriter(root, run, **writer)
        self._lock = threading.Lock()
        # (kind, columns) → (partition codes, rows): rows of one kind and one set of columns
        self._rows: dict[tuple[str, tuple[str, ...]], tuple[list[int], list[Row]]] = {}
        self.malformed = 0

    def take(self, kind: str, vessel: str, boiler: str, doc: Any, wall_s: float) -> bool:
        """Keep one document of ``kind`` (states, forecasts, alarms) of a boiler, taken
        in at ``wall_s``; False (counted) if it lacks what its kind needs."""
        try:
            rows = CONVERTERS[kind](doc)
        except (KeyError, TypeError, ValueError, AttributeError):
            with self._lock:
                self.malformed += 1
            return False
        part = self.writer.partition(vessel, boiler)
        with self._lock:
            for row in rows:
                row["wall_s"] = wall_s
                parts, kept = self._rows.setdefault((kind, tuple(row)), ([], []))
                parts.append(part)
                kept.append(row)
        return True

    def flush(self) -> None:
        """Hand what was gathered to the writer, one chunk per kind and set of columns."""
        with self._lock:
            gathered, self._rows = self._rows, {}
        for (kind, names), (parts, rows) in gathered.items():
            cols = {n: [r[n] for r in rows] for n in names}
            self.writer.append(kind, np.asarray(parts), cols)

    def close(self) -> list[str]:
        """Flush, close the writer; what went wrong, in lines for a summary."""
        self.flush()
        lines = self.writer.close().problems()
        if self.malformed:
            lines.append(f"store: {self.malformed} documents without their kind's fields")
        return lines
