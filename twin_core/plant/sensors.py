"""The simulated sensors: a bank of instrument specs as arrays, noise, quantization,
range clipping and sensor faults, sampled at sensor time (the specs and their
equations: twin_core.model.instruments)."""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass

import numpy as np

from twin_core.model.instruments import (
    _TIME_EPS_S,
    SPIKE_PROBABILITY,
    BoolArray,
    IntArray,
    SensorSpec,
)
from twin_core.model.terms import FloatArray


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
    """What active sensor faults do to each boiler's signals (b, s); see twin_core.plant.faults.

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
