"""Sensors as a data-acquisition gateway sees them: rates, noise, quantization, ranges.

Each signal of ``twin_core.model.rating.SIGNALS`` has a ``SensorSpec`` (data): its sampling rate
[Hz], the standard deviation of its white measurement noise, its quantization step and
the physical range of the instrument, all in the signal's engineering unit. A
``SensorBank`` holds the specs as arrays over signals; ``sample`` takes the true
engineering values of every boiler at sensor time ``t_s`` and the per-sensor state and
returns the samples that are due, vectorized over boilers and signals:

    due      = next_due_s ≤ t_s                                   (one sample per call at most)
    raw      = gain·true + offset + N(0, σ²) + N(0, σ_f²) + spike  (gain … spike: sensor faults)
    value    = clip(round(raw / q)·q, lo, hi)                     (flagged out_of_range if clipped)
    stuck    → the value held since the fault's onset; nan → NaN; dropout → no sample

Samples carry the measurement time ``t_s`` and a per-signal sequence number that counts
up by one per sample published, so a gap seen by a subscriber is a loss (a dropout
publishes nothing and does not advance it). The two level transmitters are separate
signals with independent noise. Randomness comes from the ``numpy.random.Generator``
passed in; the same generator state and calls give the same samples.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, replace
from typing import Any, Final

import numpy as np
from numpy.typing import NDArray

from twin_core.model.rating import SIGNALS, UNITS, Rating

BoolArray = NDArray[np.bool_]
IntArray = NDArray[np.int64]

SPIKE_PROBABILITY: Final = 0.05
"""Chance that a sample taken during a spike fault is an outlier (the first always is)."""

_TIME_EPS_S: Final = 1e-9


@dataclass(frozen=True)
class SensorSpec:
    """One instrument: rate [Hz]; noise std, quantization step and range in ``unit``."""

    signal: str
    unit: str
    rate_hz: float
    noise_std: float
    quantum: float  # 0: no quantization
    lo: float
    hi: float

    def __post_init__(self) -> None:
        where = f"sensor {self.signal}"
        if not (math.isfinite(self.rate_hz) and self.rate_hz > 0):
            raise ValueError(f"{where}: rate_hz must be a positive number, got {self.rate_hz}")
        for name in ("noise_std", "quantum"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0):
                raise ValueError(f"{where}: {name} must be a number >= 0, got {value}")
        if not (math.isfinite(self.lo) and math.isfinite(self.hi) and self.lo < self.hi):
            raise ValueError(f"{where}: range [{self.lo}, {self.hi}] must be finite, lo < hi")

    @property
    def period_s(self) -> float:
        return 1.0 / self.rate_hz

    @property
    def decimals(self) -> int | None:
        """Decimal places of the quantum if it is a power of ten (0.01 → 2), else None."""
        if self.quantum <= 0:
            return None
        d = -math.log10(self.quantum)
        return max(0, round(d)) if abs(d - round(d)) < 1e-9 else None


@dataclass(frozen=True)
class SpecRule:
    """How one signal's spec follows from a rating: its rate, and its noise as a fraction
    of the span of its range. The quantization step is the largest power of ten not
    above 1/1000 of the span (24 bar → 0.01 bar, 1000 mm → 1 mm, 100 % → 0.1 %)."""

    rate_hz: float
    noise_fraction: float  # noise std / span of the range

    def spec(self, signal: str, lo: float, hi: float) -> SensorSpec:
        span = hi - lo
        quantum = 10.0 ** math.floor(math.log10(span / 1000.0))
        return SensorSpec(
            signal, UNITS[signal], self.rate_hz, self.noise_fraction * span, quantum, lo, hi
        )


RULES: Final[Mapping[str, SpecRule]] = {
    # assumption: figures typical of marine boiler instrumentation, not a vendor's sheet
    "drum_pressure": SpecRule(10.0, 0.001),  # 0.1 % of span
    "level_a": SpecRule(10.0, 0.004),  # the drum surface is turbulent: ±4 mm on 1000 mm
    "level_b": SpecRule(10.0, 0.004),
    "fuel_valve": SpecRule(2.0, 0.002),
    "feed_valve": SpecRule(2.0, 0.002),
    "steam_valve": SpecRule(2.0, 0.002),
    "steam_flow": SpecRule(2.0, 0.005),  # a differential-pressure flow meter
}
"""Rate and noise of every signal (data). Rates: 10 Hz pressure and levels, 2 Hz valves
and steam flow."""


def ranges(rating: Rating) -> dict[str, tuple[float, float]]:
    """Physical range of each instrument from the boiler's rating: pressure 0 … 1.5×
    nominal; levels ± the level span (the gauge glass); valves 0 … 100 %; steam flow
    0 … 1.25× rated."""
    p = rating.nominal_pressure_bar_g
    level = rating.level_span_mm
    flow = rating.rated_steam_t_h
    return {
        "drum_pressure": (0.0, 1.5 * p),
        "level_a": (-level, level),
        "level_b": (-level, level),
        "fuel_valve": (0.0, 100.0),
        "feed_valve": (0.0, 100.0),
        "steam_valve": (0.0, 100.0),
        "steam_flow": (0.0, 1.25 * flow),
    }


def default_rating(model_name: str) -> Rating:
    """The rating used for each model when none is given (data).

    seed: the small marine boiler of ``Rating()`` (16 bar(g), ±500 mm, 20 t/h).
    bell_astrom: the 160 MW drum boiler at its operating point, x1 = 108 kg/cm² (105.9
    bar) and a rated steam flow of 3.6·(1.1·0.69 − 0.19)·108 = 221 t/h; level ±500 mm.
    """
    if model_name == "seed":
        return Rating()
    if model_name == "bell_astrom":
        return Rating(
            nominal_pressure_bar_g=105.9,
            level_span_mm=500.0,
            rated_steam_t_h=3.6 * (1.1 * 0.69 - 0.19) * 108.0,
        )
    raise ValueError(f"no default rating for model {model_name!r}")


def default_specs(rating: Rating, signals: Sequence[str] = SIGNALS) -> tuple[SensorSpec, ...]:
    """The spec of every signal for a boiler of this rating."""
    bounds = ranges(rating)
    unknown = [s for s in signals if s not in RULES]
    if unknown:
        raise ValueError(f"unknown signal {unknown[0]!r}; signals: {list(SIGNALS)}")
    return tuple(RULES[s].spec(s, *bounds[s]) for s in signals)


def with_overrides(
    specs: Iterable[SensorSpec], overrides: Mapping[str, Mapping[str, float]]
) -> tuple[SensorSpec, ...]:
    """Specs with some fields replaced, e.g. ``{"level_a": {"rate_hz": 20}}``."""
    specs = tuple(specs)
    names = {s.signal for s in specs}
    for signal, given in overrides.items():
        if signal not in names:
            raise ValueError(f"sensor override {signal!r}: not a signal; signals: {sorted(names)}")
        for field in given:
            if field not in ("rate_hz", "noise_std", "quantum", "lo", "hi"):
                raise ValueError(f"sensor override {signal}.{field}: not a field of a spec")
    out = []
    for s in specs:
        changes: dict[str, Any] = dict(overrides.get(s.signal, {}))
        out.append(replace(s, **changes))
    return tuple(out)
