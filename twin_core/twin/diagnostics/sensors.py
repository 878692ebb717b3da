"""Sensor checks: stale, bad value, out of range, frozen (stuck).

Per signal, in engineering units:

    age_s     time since its last sample                             → stale
    bad_s     how long its samples have been NaN                      → bad value
    range_s   how long it has read at or beyond its instrument range  → out of range
    frozen_s  how long the same value has repeated while samples come → stuck

A transmitter's reading at or beyond its range end is not the process value (the gateway
clips it: the process is somewhere past it), so it does not update the estimate
(``measurable``); a valve at a range end is fully open or closed, and is.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from twin_core.model.rating import SIGNALS
from twin_core.model.terms import FloatArray
from twin_core.twin.diagnostics.common import IS_VALVE, BoolArray, since
from twin_core.twin.diagnostics.params import DiagnosticParams


@dataclass(frozen=True)
class SensorState:
    """(b, s) arrays; times are sensor time."""

    last: FloatArray  # last finite sample
    changed_at_s: FloatArray  # when the value last changed
    bad_since_s: FloatArray  # NaN: the latest sample was good
    range_since_s: FloatArray


@dataclass(frozen=True)
class SensorInputs:
    """This tick's samples (b, s), as in TickInputs."""

    t_s: float
    value: FloatArray
    present: BoolArray
    age_s: FloatArray
    out_of_range: BoolArray


@dataclass(frozen=True)
class SensorFindings:
    """(b, s): good: a finite sample arrived; stale: none for stale_s; at_limit: it reads
    at its instrument range; diff: |Δy| from the last finite sample (NaN: no good sample);
    last: the last finite sample; frozen_s, bad_s, range_s: how long each has held."""

    good: BoolArray
    stale: BoolArray
    at_limit: BoolArray
    diff: FloatArray
    last: FloatArray
    frozen_s: FloatArray
    bad_s: FloatArray
    range_s: FloatArray


def measurable(p: DiagnosticParams, value: FloatArray) -> BoolArray:
    """Which readings (b, s) in SIGNALS order are process values the estimate may take:
    finite, and for a transmitter strictly inside its instrument range."""
    with np.errstate(invalid="ignore"):
        inside = IS_VALVE | ((value > p.lo) & (value < p.hi))
    out: BoolArray = np.isfinite(value) & inside
    return out


def initial_sensor_state(b: int, t_s: float) -> SensorState:
    """No sample yet: every signal as if its last value changed at t_s."""
    nan = np.full((b, len(SIGNALS)), np.nan)
    return SensorState(nan, np.full_like(nan, float(t_s)), nan.copy(), nan.copy())


def sensor_step(
    state: SensorState, x: SensorInputs, p: DiagnosticParams
) -> tuple[SensorState, SensorFindings]:
    t = x.t_s
    good = x.present & np.isfinite(x.value)
    nan_sample = x.present & ~np.isfinite(x.value)
    stale = x.age_s >= p.stale_s
    bad_since = np.where(
        good, np.nan, np.where(nan_sample & np.isnan(state.bad_since_s), t, state.bad_since_s)
    )
    at_limit = good & ((x.value <= p.lo) | (x.value >= p.hi))
    beyond = (good & at_limit) | (x.present & x.out_of_range)
    range_since = np.where(x.present, since(state.range_since_s, beyond, t), state.range_since_s)
    moved = good & (x.value != state.last)
    changed_at = np.where(moved | nan_sample | stale | at_limit, t, state.changed_at_s)
    diff = np.where(good, np.abs(x.value - state.last), np.nan)
    last = np.where(good, x.value, state.last)
    new = SensorState(last, changed_at, bad_since, range_since)
    return new, SensorFindings(
        good=good,
        stale=stale,
        at_limit=at_limit,
        diff=diff,
        last=last,
        frozen_s=t - changed_at,
        bad_s=np.where(np.isnan(bad_since), 0.0, t - bad_since),
        range_s=np.where(np.isnan(range_since), 0.0, t - range_since),
    )
