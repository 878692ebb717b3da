"""The twin's outgoing messages, built as JSON straight from the core's arrays.

A fleet of a thousand boilers publishes ten thousand states a second; building each
through pydantic would cost more than the filter. These functions write the documents of
services/bus/schemas.py (TwinState, Forecast) with orjson from arrays, and the tests
decode every kind with the strict codec, so the two cannot drift apart.
"""

from __future__ import annotations

import math
from collections.abc import Iterator, Sequence

import numpy as np
import orjson

from services.bus import encode
from services.bus.schemas import UNITS, AlarmList, Forecast, TwinState
from services.journal.store import to_status
from twin_core.model.models import Model
from twin_core.model.rating import SIGNALS, Rating
from twin_core.model.rating import UNITS as SIGNAL_UNITS
from twin_core.model.terms import FloatArray
from twin_core.twin.alarms import statuses
from twin_core.twin.estimation import Estimate
from twin_core.twin.fleet import FleetTwin, LimitSpec
from twin_core.twin.forecast import Forecast as CoreForecast
from twin_core.twin.forecast import engineering_bands

FORECAST_SIGNALS: dict[str, str] = {
    "drum_pressure": "drum_pressure",
    "level_a": "drum_level",
    "steam_flow": "steam_flow",
    "fuel_valve": "fuel_valve",
    "feed_valve": "feed_valve",
    "steam_valve": "steam_valve",
}
"""Signals a forecast carries (the level once, as ``drum_level``) and their names."""


def unit_of(model: Model, name: str) -> str:
    """The bus unit of a model variable ("1" where the model's unit is not a bus unit)."""
    unit = model.units.get(name, "1")
    return unit if unit in UNITS else "1"


def state_documents(
    t_s: FloatArray,
    model: Model,
    idx: np.ndarray,
    e: Estimate,
    engineering: dict[str, tuple[FloatArray, FloatArray]],
    status: Sequence[str],
    ages: FloatArray,
) -> Iterator[bytes]:
    """One TwinState JSON document per boiler in ``idx`` (indices into the batch), each
    made when it is asked for (a publisher sends the first before the last is built)."""
    names = (*e.names, *engineering)
    units = [unit_of(model, n) for n in e.names] + [
        SIGNAL_UNITS["level_a" if k == "drum_level" else k] for k in engineering
    ]
    # the model's variables, then the engineering signals, one row per document
    mean_l = np.column_stack([e.mean[idx], *(m[idx] for m, _ in engineering.values())]).tolist()
    std_l = np.column_stack([e.std[idx], *(s[idx] for _, s in engineering.values())]).tolist()
    cov = e.cov[idx]
    cov = np.ascontiguousarray(0.5 * (cov + cov.transpose(0, 2, 1)))  # rows written by orjson
    age = ages[idx]
    with np.errstate(invalid="ignore"):
        known = (np.isfinite(age) & (age >= 0)).tolist()
    age_l = age.tolist()
    times = t_s[idx].tolist()
    cov_names = list(e.names)
    for r, i in enumerate(idx.tolist()):
        m, s = mean_l[r], std_l[r]
        doc = {
            "schema": TwinState.SCHEMA,
            "t_s": times[r],
            "model": model.name,
            "states": {
                n: {"mean": m[k], "std": s[k], "unit": units[k]} for k, n in enumerate(names)
            },
            "covariance": {"names": cov_names, "matrix": cov[r]},
            "status": status[i],
            "input_age_s": {
                SIGNALS[j]: a
                for j, (a, ok) in enumerate(zip(age_l[r], known[r], strict=True))
                if ok
            },
        }
        yield orjson.dumps(doc, option=orjson.OPT_SERIALIZE_NUMPY)


def forecast_documents(
    fc: CoreForecast,
    model: Model,
    rating: Rating,
    limits: Sequence[LimitSpec],
    boilers: np.ndarray,
    bands: dict[str, tuple[FloatArray, FloatArray, FloatArray]] | None = None,
) -> Iterator[bytes]:
    """One Forecast JSON document per boiler of ``fc`` (in its batch order: ``boilers``
    of the fleet), each made when it is asked for; ``limits`` are the engineering-unit
    limits of its crossings."""
    spec = {lim.tag: lim for lim in limits}
    thresholds = {lim.tag: lim.at(boilers).tolist() for lim in limits}
    if bands is None:
        bands = engineering_bands(fc, model, rating)
    lead = fc.lead_s
    horizon = float(lead[-1])
    b = fc.mean.shape[1]
    # rows of (b, T) C-contiguous arrays, which orjson writes as lists without a detour
    # through Python floats (OPT_SERIALIZE_NUMPY; NaN as null, like a float's)
    per_signal = {
        name: tuple(np.ascontiguousarray(a.T, dtype=np.float64) for a in bands[sig])
        for sig, name in FORECAST_SIGNALS.items()
        if sig in bands
    }
    units = {name: SIGNAL_UNITS[sig] for sig, name in FORECAST_SIGNALS.items()}
    t0 = fc.t0_s.tolist()
    times = np.ascontiguousarray(fc.t0_s[:, None] + lead[None, :], dtype=np.float64)
    for i in range(b):
        signals = {
            name: {"unit": units[name], "mean": m[i], "lower": lo[i], "upper": hi[i]}
            for name, (m, lo, hi) in per_signal.items()
        }
        crossings = []
        for c in fc.crossings:
            m_s = float(c.mean_s[i])
            if math.isnan(m_s):
                continue
            early, late = float(c.early_s[i]), float(c.late_s[i])
            lim = spec[c.limit.name]
            crossings.append(
                {
                    "signal": FORECAST_SIGNALS[lim.signal],
                    "limit": c.limit.name,
                    "threshold": thresholds[lim.tag][i],
                    "direction": "falling" if c.limit.direction == "below" else "rising",
                    "t_s": t0[i] + m_s,
                    "probability": None,
                    "earliest_t_s": None if math.isnan(early) else t0[i] + early,
                    "latest_t_s": None if math.isnan(late) else t0[i] + late,
                    "text": c.describe(i),
                }
            )
        yield orjson.dumps(
            {
                "schema": Forecast.SCHEMA,
                "issued_t_s": t0[i],
                "horizon_s": horizon,
                "t_s": times[i],
                "coverage": fc.band,
                "assumption": fc.assumption,
                "signals": signals,
                "crossings": crossings,
            },
            option=orjson.OPT_SERIALIZE_NUMPY,
        )


def alarm_list(twin: FleetTwin, boiler: int, include_normal: bool = False) -> bytes:
    """The AlarmList of one boiler: its alarms not in normal (or all), highest first."""
    t = float(twin.state.t_s[boiler]) if twin.initialized[boiler] else 0.0
    items = [to_status(st) for st in statuses(twin.table, twin.bank, boiler, include_normal)]
    return encode(AlarmList(t_s=t, alarms=items))
