"""Sensors as a data-acquisition gateway sees them: rates, noise, quantization, ranges.

Each signal of ``twin_core.rating.SIGNALS`` has a ``SensorSpec`` (data): its sampling rate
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

from twin_core.rating import SIGNALS, UNITS, Rating
from twin_core.terms import FloatArray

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


@dataclass(frozen=True)
class SensorBank:
    """Specs of the signals every boiler carries, as arrays over signals (s,)."""

    specs: tuple[SensorSpec, ...]
    period_s: FloatArray
    noise_std: FloatArray
    quantum: FloatArray
    lo: FloatArray
    hi: FloatArray

    @property
    def signals(self) -> tuple[str, ...]:
        return tuple(s.signal for s in self.specs)

    @property
    def units(self) -> tuple[str, ...]:
        return tuple(s.unit for s in self.specs)

    def index(self, signal: str) -> int:
        try:
            return self.signals.index(signal)
        except ValueError:
            raise ValueError(f"unknown signal {signal!r}; signals: {list(self.signals)}") from None


def make_bank(specs: Iterable[SensorSpec]) -> SensorBank:
    specs = tuple(specs)
    if not specs:
        raise ValueError("a sensor bank needs at least one sensor")
    if len({s.signal for s in specs}) != len(specs):
        raise ValueError("a sensor bank must not name a signal twice")

    def column(name: str) -> FloatArray:
        return np.array([float(getattr(s, name)) for s in specs])

    return SensorBank(
        specs,
        column("period_s"),
        column("noise_std"),
        column("quantum"),
        column("lo"),
        column("hi"),
    )


@dataclass(frozen=True)
class SensorState:
    """Per boiler and signal (b, s): when the next sample is due, the sequence number of
    the next sample, the last value published (NaN: none yet) and the value a stuck
    sensor holds (NaN: not stuck)."""

    next_due_s: FloatArray
    seq: IntArray
    last: FloatArray
    held: FloatArray


def initial_sensor_state(bank: SensorBank, batch: int, t0_s: float = 0.0) -> SensorState:
    """Every sensor due at ``t0_s``, sequence numbers from 0."""
    shape = (batch, len(bank.specs))
    nan = np.full(shape, np.nan)
    return SensorState(np.full(shape, float(t0_s)), np.zeros(shape, np.int64), nan, nan.copy())


@dataclass(frozen=True)
class SensorEffects:
    """What active sensor faults do to each boiler's signals (b, s); see twin_core.faults.

    ``gain`` and ``offset`` act on the true value (bias and drift are offsets),
    ``noise_std`` adds noise of its own, ``spike`` is the size of outliers (0: none) and
    ``spike_now`` forces one (the first sample of a spike fault); ``stuck``, ``nan`` and
    ``dropout`` are masks.
    """

    gain: FloatArray
    offset: FloatArray
    noise_std: FloatArray
    spike: FloatArray
    spike_now: BoolArray
    stuck: BoolArray
    nan: BoolArray
    dropout: BoolArray

    @staticmethod
    def none(batch: int, n_signals: int) -> SensorEffects:
        shape = (batch, n_signals)
        z = np.zeros(shape)
        f = np.zeros(shape, dtype=bool)
        return SensorEffects(np.ones(shape), z, z.copy(), z.copy(), f, f.copy(), f.copy(), f.copy())


@dataclass(frozen=True)
class Samples:
    """The samples of one call, all measured at ``t_s``: where ``emitted`` (b, s) holds,
    ``value`` (NaN under a nan fault), ``seq`` and ``out_of_range`` apply."""

    t_s: float
    emitted: BoolArray
    value: FloatArray
    seq: IntArray
    out_of_range: BoolArray

    @property
    def count(self) -> int:
        return int(self.emitted.sum())

    def per_signal(self) -> IntArray:
        """Number of samples of each signal, over boilers (s,)."""
        return np.asarray(self.emitted.sum(axis=0), dtype=np.int64)


def quantize(bank: SensorBank, raw: FloatArray) -> FloatArray:
    """Round to each signal's quantization step; a power-of-ten step rounds to its
    decimals, so the values print short (16.01, not 16.009999999999998)."""
    out = raw.copy()
    for j, spec in enumerate(bank.specs):
        if spec.quantum <= 0:
            continue
        d = spec.decimals
        if d is not None:
            out[..., j] = np.round(raw[..., j], d)
        else:
            out[..., j] = np.round(raw[..., j] / spec.quantum) * spec.quantum
    return out


def sample(
    bank: SensorBank,
    state: SensorState,
    true: FloatArray,
    t_s: float,
    rng: np.random.Generator,
    effects: SensorEffects | None = None,
) -> tuple[SensorState, Samples]:
    """The samples due at ``t_s`` from the true engineering values ``true`` (b, s).

    At most one sample per sensor per call: a sensor whose rate exceeds the rate of the
    calls is sampled at the rate of the calls (the caller keeps its step below every
    period). The noise is drawn for every sensor on every call, due or not, so the
    random stream depends only on the number of calls.
    """
    b, s = true.shape
    fx = effects if effects is not None else SensorEffects.none(b, s)
    noise = rng.standard_normal((b, s))
    fault_noise = rng.standard_normal((b, s))
    u_spike = rng.random((b, s))
    due = state.next_due_s <= t_s + _TIME_EPS_S
    # the next due time: the first grid point of each sensor's clock after t_s
    periods = np.floor((t_s - state.next_due_s) / bank.period_s + _TIME_EPS_S) + 1.0
    next_due = np.where(due, state.next_due_s + periods * bank.period_s, state.next_due_s)

    raw = fx.gain * true + fx.offset + bank.noise_std * noise + fx.noise_std * fault_noise
    spiking = (fx.spike != 0.0) & (fx.spike_now | (u_spike < SPIKE_PROBABILITY))
    raw = np.where(spiking, raw + fx.spike, raw)
    quantized = quantize(bank, raw)
    out_of_range = (quantized < bank.lo) | (quantized > bank.hi)
    value = np.clip(quantized, bank.lo, bank.hi) + 0.0  # + 0.0: no "-0.0" on the wire
    # a stuck sensor keeps the last value it published before the fault (or its first)
    onset = fx.stuck & np.isnan(state.held)
    held = np.where(onset, np.where(np.isnan(state.last), value, state.last), state.held)
    held = np.where(fx.stuck, held, np.nan)
    value = np.where(fx.stuck, held, value)
    out_of_range &= ~fx.stuck
    value = np.where(fx.nan, np.nan, value)
    out_of_range &= ~fx.nan
    emitted = due & ~fx.dropout
    seq = state.seq
    new_state = SensorState(
        next_due_s=next_due,
        seq=seq + emitted,
        last=np.where(emitted & ~fx.nan, value, state.last),
        held=held,
    )
    return new_state, Samples(float(t_s), emitted, value, seq, out_of_range & emitted)
