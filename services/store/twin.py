"""The twin's rows of the voyage store, made from the core's arrays where the twin has them.

``TwinStore`` sits beside the rerun recorder at the same call sites (the intake's
offer, the publishing of states and forecasts, the alarm publisher) and turns what
they hold into columns for the ``StoreWriter``: a whole drain's samples, a round's
states, a forecast of the fleet, in one ``append`` each, with no Python loop over
samples or boilers on the twin's threads (only over the boilers whose forecast
predicts a crossing, to write its text).
"""

from __future__ import annotations

import threading
from collections.abc import Mapping, Sequence
from typing import TYPE_CHECKING, Any

import numpy as np
import orjson
import pyarrow as pa

from services.bus import BoilerId
from services.store.writer import StoreWriter
from twin_core.model.rating import SIGNALS
from twin_core.model.rating import UNITS as SIGNAL_UNITS
from twin_core.model.terms import FloatArray
from twin_core.twin.diagnostics.common import COLUMN
from twin_core.twin.estimation import Estimate
from twin_core.twin.stream import CODES

if TYPE_CHECKING:
    from services.bus.schemas import AlarmEvent
    from twin_core.twin.forecast import Forecast

DIAGNOSES: tuple[str, ...] = (
    "process.leak_pct",
    "process.feed_loss_pct",
    "process.fuel_loss_pct",
    "process.fouling_pct_h",
    "process.leak_fit_pct",
    "process.feed_loss_fit_pct",
    "process.fuel_loss_fit_pct",
    "process.unexplained_pct",
    "process.departure_pct",
    "fuel_valve.error",
    "feed_valve.error",
)
"""The diagnostics' condition values a state row carries (docs/alarms.md names each)."""


def diagnosis_column(condition: str) -> str:
    """A condition's column in ``states``: ``process.leak_pct`` → ``process_leak_pct``."""
    return condition.replace(".", "_")


_I32 = pa.int32()
_SIGNAL_NAMES = pa.array(list(SIGNALS))
_VERDICTS = pa.array([v.value for v in CODES])


def coded(codes: np.ndarray, names: pa.Array) -> pa.DictionaryArray:
    """Strings given as codes into ``names``, as a dictionary array (no string per row)."""
    return pa.DictionaryArray.from_arrays(pa.array(codes.astype(np.int32), _I32), names)


def lists(values: np.ndarray) -> pa.ListArray:
    """Rows of a (n, k) array as n lists of k floats."""
    n, k = values.shape
    offsets = pa.array(np.arange(n + 1, dtype=np.int32) * k, _I32)
    return pa.ListArray.from_arrays(offsets, pa.array(values.reshape(-1), pa.float64()))


class TwinStore:
    """A twin loop's rows for the store (see the module); ``boilers``: the loop's, in its
    fleet's order. The counters give each sample its place: ``arrival`` (in the loop's
    order), ``batch`` (each offer) and ``round`` (each step of the loop that can diagnose
    a waiting round: an advance of the filter, and the diagnosis the loop asks for when
    nothing more waits; services/twin/replay.py reads the gaps)."""

    def __init__(
        self, writer: StoreWriter, boilers: Sequence[BoilerId], forecast_every_s: float = 0.0
    ) -> None:
        """``forecast_every_s``: sensor-time seconds between the forecasts of a boiler that
        are kept (0: every one issued)."""
        self.writer = writer
        self.parts = np.array([writer.partition(b.vessel, b.boiler) for b in boilers])
        self.forecast_every_s = forecast_every_s
        self.last_forecast = np.full(len(boilers), -np.inf)
        self.arrival = self.batch = self.round = 0
        self._lock = threading.Lock()  # forecasts come from the forecaster's thread

    def samples(
        self,
        taken: tuple[np.ndarray, ...],
        codes: np.ndarray,
        source_names: Mapping[int, str],
        wall_s: float | None = None,
    ) -> None:
        """One offer's samples, ``taken`` as the core was given them (boiler, signal, t_s,
        seq, value, source code, epoch), with the aligner's verdict ``codes``."""
        b, j, t, q, v, src, ep = taken
        n = len(b)
        if not n:
            return
        names = pa.array([source_names.get(k, "") for k in range(int(src.max()) + 1)])
        self.writer.append(
            "samples",
            self.parts[b],
            {
                "arrival": np.arange(self.arrival, self.arrival + n, dtype=np.int64),
                "batch": np.full(n, self.batch, dtype=np.int64),
                "round": np.full(n, self.round, dtype=np.int64),
                "t_s": t,
                "signal": coded(j, _SIGNAL_NAMES),
                "value": pa.array(v, pa.float64(), from_pandas=True),  # NaN: null
                "seq": q,
                "source": coded(src, names),
                "epoch": ep,
                "verdict": coded(codes, _VERDICTS),
            },
            wall_s,
        )
        self.arrival += n
        self.batch += 1

    def advanced(self) -> None:
        """A step of the loop is done (an advance of the filter, or a diagnosis of what
        waited): samples offered from now on are the next round's."""
        self.round += 1

    def states(
        self,
        t_s: FloatArray,
        due: np.ndarray,
        model: str,
        e: Estimate,
        engineering: Mapping[str, tuple[FloatArray, FloatArray]],
        status: Sequence[str],
        held: FloatArray | None = None,
    ) -> None:
        """The states of the boilers ``due`` (row r of ``e`` and ``engineering`` is
        boiler ``due[r]``), every variable's mean and std in a column of its own;
        ``held`` (len(due), conditions): the diagnostics' last condition values
        (``TwinState.held``), of which the ``DIAGNOSES`` are kept."""
        n = len(due)
        cols: dict[str, Any] = {"t_s": t_s, "model": [model] * n, "status": list(status)}
        std = e.std
        for k, name in enumerate(e.names):
            cols[name], cols[f"{name}_std"] = e.mean[:, k], std[:, k]
        for name, (m, s) in engineering.items():
            cols[name], cols[f"{name}_std"] = m, s
        if held is not None:
            for cond in DIAGNOSES:
                values = held[:, COLUMN[cond]]
                cols[diagnosis_column(cond)] = pa.array(values, pa.float64(), from_pandas=True)
        self.writer.append("states", self.parts[due], cols)

    def forecasts(
        self,
        fc: Forecast,
        bands: Mapping[str, tuple[FloatArray, FloatArray, FloatArray]],
        signals: Mapping[str, str],
        idx: np.ndarray,
        crossings: Any,
    ) -> None:
        """A forecast of the boilers ``idx``, of those whose last kept forecast is
        ``forecast_every_s`` old or more: one row per boiler and signal (``signals``: core
        signal → published name), its curves as lists over the lead time;
        ``crossings[r]``: the crossings of its r-th boiler as published."""
        with self._lock:
            keep = np.flatnonzero(fc.t0_s - self.last_forecast[idx] >= self.forecast_every_s)
            if not len(keep):
                return
            self.last_forecast[idx[keep]] = fc.t0_s[keep]
        sigs = [s for s in signals if s in bands]
        b, k = len(keep), len(sigs)
        n = b * k

        def curves(which: int) -> pa.ListArray:
            # (T+1, b) per signal → rows boiler-major, signal-minor, each (T+1,)
            stacked = np.stack([bands[s][which][:, keep].T for s in sigs], axis=1)
            return lists(np.ascontiguousarray(stacked.reshape(n, -1)))

        names = [signals[s] for s in sigs]
        lead = np.broadcast_to(fc.lead_s, (n, len(fc.lead_s)))
        # the demand's 1σ move over a minute [% of travel]; null where held, as on the bus
        psd = fc.demand_psd
        walk = np.full(b, np.nan) if psd is None else 100 * np.sqrt(60 * psd[keep])
        self.writer.append(
            "forecasts",
            np.repeat(self.parts[idx[keep]], k),
            {
                "issued_t_s": np.repeat(fc.t0_s[keep], k),
                "signal": names * b,
                "unit": [SIGNAL_UNITS[s] for s in sigs] * b,
                "horizon_s": np.full(n, float(fc.lead_s[-1])),
                "coverage": np.full(n, fc.band),
                "assumption": [fc.assumption] * n,
                "demand_std_1min_pct": pa.array(np.repeat(walk, k), from_pandas=True),
                "governor_step_s": np.full(n, fc.governor_step_s),
                "lead_s": lists(np.ascontiguousarray(lead)),
                "mean": curves(0),
                "lower": curves(1),
                "upper": curves(2),
                "crossings": _crossing_text(fc, keep, names, crossings),
            },
        )

    def close(self) -> list[str]:
        """Write what waits and close the writer; what went wrong, in lines for a summary."""
        return self.writer.close().problems()

    def alarms(self, boilers: Sequence[int], events: Sequence[AlarmEvent]) -> None:
        """Alarm transitions as published, ``boilers[i]`` the fleet index of ``events[i]``."""
        if events:
            rows = alarm_columns([ev.model_dump() for ev in events])
            self.writer.append("alarms", self.parts[np.asarray(boilers)], rows)


def _crossing_text(fc: Forecast, keep: np.ndarray, names: list[str], crossings: Any) -> list[Any]:
    """Per row (boiler ``keep[r]``, signal ``names[i]``) the JSON of its crossings, or None."""
    k = len(names)
    text: list[str | None] = [None] * (len(keep) * k)
    hit = np.zeros(len(keep), dtype=bool)
    for c in fc.crossings:
        hit |= ~np.isnan(c.mean_s[keep])
    for r in np.flatnonzero(hit).tolist():
        per_signal: dict[int, list[dict[str, Any]]] = {}
        for item in crossings[int(keep[r])]:
            per_signal.setdefault(r * k + names.index(item["signal"]), []).append(item)
        for row, items in per_signal.items():
            text[row] = orjson.dumps(items).decode()
    return text


ALARM_FIELDS = ("t_s", "alarm", "state", "previous", "priority", "message", "value", "limit")
ALARM_FIELDS_OPTIONAL = ("user", "comment")
FAULT_FIELDS = ("t_s", "fault_id", "kind", "target", "start_s", "end_s", "magnitude", "active")


def alarm_columns(docs: Sequence[Mapping[str, Any]]) -> dict[str, list[Any]]:
    """AlarmEvent documents (as published, or ``model_dump``-ed) as the alarms' columns."""
    cols = {f: [d[f] for d in docs] for f in ALARM_FIELDS}
    cols.update({f: [d.get(f) for d in docs] for f in ALARM_FIELDS_OPTIONAL})
    return cols


def fault_columns(docs: Sequence[Mapping[str, Any]]) -> dict[str, list[Any]]:
    """FaultTruth documents as the faults' columns."""
    return {f: [d.get(f) for d in docs] for f in FAULT_FIELDS}
