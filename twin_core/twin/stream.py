"""Putting asynchronous sensor samples in time order, with a defined treatment for each case.

Samples arrive at different rates, late, out of order, duplicated or not at all. The
twin advances on sensor time, not wall time; each boiler's clock is the newest
measurement time seen from it. A sample is

- **accepted** and applied in time order once its boiler's clock has passed it by the
  lateness window (``release``), even if it arrived out of order;
- **duplicate**: its (signal, sequence number) was seen already: dropped and counted;
- **too late**: older than what has been applied for its boiler: rejected and counted,
  since applying it would rewrite the past;
- **future**: more than ``max_future_s`` ahead of the boiler's clock: rejected and counted,
  so one bad timestamp cannot drag the clock forward;
- a sequence number that jumps counts the samples **missed** in between.

Between samples each signal holds its last value and ages; past ``stale_after_s`` it is
marked stale. ``quality`` gives ages and stale flags for the state to carry.

This is bookkeeping, not numerics: a small class with its state inside, no clock, no
I/O (time is an argument, as everywhere in the core).
"""

from __future__ import annotations

import math
from collections import Counter
from dataclasses import dataclass
from enum import Enum

import numpy as np

from twin_core.model.terms import FloatArray


class Verdict(Enum):
    ACCEPTED = "accepted"
    OUT_OF_ORDER = "out_of_order"  # accepted, arrived after a newer sample of its signal
    DUPLICATE = "duplicate"
    TOO_LATE = "too_late"
    FUTURE = "future"


REJECTED = frozenset({Verdict.DUPLICATE, Verdict.TOO_LATE, Verdict.FUTURE})


@dataclass(frozen=True)
class StreamPolicy:
    """How long to wait for late samples, when a signal is stale, what is too far ahead."""

    lateness_s: float = 0.5
    stale_after_s: float = 2.0
    max_future_s: float = 60.0

    def __post_init__(self) -> None:
        for name in ("lateness_s", "stale_after_s", "max_future_s"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                raise ValueError(f"stream policy {name} must be a non-negative number, got {v}")


@dataclass(frozen=True, order=True)
class Sample:
    """One measurement of a boiler's signal, in sensor time."""

    t_s: float
    boiler: int
    signal: int
    seq: int
    value: float


CODES: tuple[Verdict, ...] = tuple(Verdict)
"""Verdict of each code ``offer_many`` returns (its index in this tuple)."""
_ACC, _OOO, _DUP, _LATE, _FUT = (CODES.index(v) for v in Verdict)
SEQ_WINDOW = 64
"""Sequence numbers remembered per signal behind the newest, for duplicate detection."""


@dataclass(frozen=True)
class Released:
    """Samples released together, as arrays in time order (ties: boiler, signal, seq;
    when all have one time, their arrival order)."""

    t_s: FloatArray
    boiler: np.ndarray
    signal: np.ndarray
    seq: np.ndarray
    value: FloatArray

    def __len__(self) -> int:
        return len(self.t_s)

    def samples(self) -> list[Sample]:
        return [
            Sample(t, b, j, q, v)
            for t, b, j, q, v in zip(
                self.t_s.tolist(),
                self.boiler.tolist(),
                self.signal.tolist(),
                self.seq.tolist(),
                self.value.tolist(),
                strict=True,
            )
        ]


def _first_of_each(keys: np.ndarray, n_keys: int) -> np.ndarray:
    """Positions of the first occurrence of each key, in order: O(n), no sort."""
    pos = np.arange(len(keys))
    first = np.full(n_keys, len(keys))
    np.minimum.at(first, keys, pos)
    out: np.ndarray = pos[first[keys] == pos]
    return out


def _last_of_each(keys: np.ndarray, n_keys: int) -> np.ndarray:
    """Positions of the last occurrence of each key, in order: O(n), no sort."""
    pos = np.arange(len(keys))
    last = np.full(n_keys, -1)
    np.maximum.at(last, keys, pos)
    out: np.ndarray = pos[last[keys] == pos]
    return out


class StreamAligner:
    """Time ordering and data quality for a fleet's sensor samples.

    The bookkeeping is in arrays over (boiler, signal), so a whole batch of samples is
    judged in a few numpy operations (``offer_many``); ``offer`` takes one. Duplicates are
    recognised within the last SEQ_WINDOW sequence numbers of a signal; a sequence number
    further behind than that is taken for a replay and counted as a duplicate too.
    """

    def __init__(self, n_boilers: int, n_signals: int, policy: StreamPolicy | None = None):
        self.policy = policy or StreamPolicy()
        self.n_boilers, self.n_signals = n_boilers, n_signals
        self.clock_s = np.full(n_boilers, -np.inf)  # newest measurement time per boiler
        self.applied_s = np.full(n_boilers, -np.inf)  # time up to which samples were released
        self.last_t = np.full((n_boilers, n_signals), -np.inf)
        self.last_value = np.full((n_boilers, n_signals), np.nan)
        self.last_seq = np.full((n_boilers, n_signals), -1, dtype=np.int64)
        # bit k set: sequence number last_seq − k has been seen
        self._window = np.zeros((n_boilers, n_signals), dtype=np.uint64)
        self._pending: list[tuple[FloatArray, np.ndarray, np.ndarray, np.ndarray, FloatArray]] = []
        self._n_pending = 0
        self.counts: Counter[str] = Counter()
        self.missed = np.zeros((n_boilers, n_signals), dtype=np.int64)

    def offer(self, s: Sample) -> Verdict:
        """Take one arriving sample; returns what was done with it (and counts it)."""
        code = self.offer_many(
            np.array([s.boiler]),
            np.array([s.signal]),
            np.array([s.t_s]),
            np.array([s.seq]),
            np.array([s.value]),
        )
        return CODES[int(code[0])]

    def offer_many(
        self,
        boiler: np.ndarray,
        signal: np.ndarray,
        t_s: FloatArray,
        seq: np.ndarray,
        value: FloatArray,
    ) -> np.ndarray:
        """Take arriving samples, in arrival order; the verdict code of each (see CODES).

        Samples of the same (boiler, signal) are judged one after the other, as if offered
        singly; different signals are judged together.
        """
        boiler = np.asarray(boiler, dtype=np.int64)
        signal = np.asarray(signal, dtype=np.int64)
        t_s = np.asarray(t_s, dtype=np.float64)
        seq = np.asarray(seq, dtype=np.int64)
        value = np.asarray(value, dtype=np.float64)
        codes = np.empty(len(t_s), dtype=np.int8)
        todo = np.arange(len(t_s))
        while len(todo):
            # the first remaining sample of each (boiler, signal) goes in this pass
            flat = boiler[todo] * self.n_signals + signal[todo]
            first = _first_of_each(flat, self.n_boilers * self.n_signals)
            now = todo[first]
            codes[now] = self._judge(boiler[now], signal[now], t_s[now], seq[now])
            mask = np.ones(len(todo), dtype=bool)
            mask[first] = False
            todo = todo[mask]
        # held in arrival order, as if offered singly (a release at one time keeps it)
        take = np.flatnonzero((codes == _ACC) | (codes == _OOO))
        if len(take):
            self._pending.append((t_s[take], boiler[take], signal[take], seq[take], value[take]))
            self._n_pending += len(take)
        tally = np.bincount(codes, minlength=len(CODES))
        for k, n in enumerate(tally.tolist()):
            if n:
                self.counts[CODES[k].value] += n
        return codes

    def _judge(self, b: np.ndarray, j: np.ndarray, t: FloatArray, q: np.ndarray) -> np.ndarray:
        """Verdicts of samples with distinct (boiler, signal), and the bookkeeping."""
        newest = self.last_seq[b, j]
        window = self._window[b, j]
        behind = newest - q  # ≥ 0: at or before the newest
        known = newest >= 0
        in_window = known & (behind >= 0) & (behind < SEQ_WINDOW)
        shift = np.clip(behind, 0, SEQ_WINDOW - 1).astype(np.uint64)
        seen = in_window & ((window >> shift) & np.uint64(1)).astype(bool)
        dup = seen | (known & (behind >= SEQ_WINDOW))
        late = ~dup & (t < self.applied_s[b])
        clock = self.clock_s[b]
        future = ~dup & ~late & np.isfinite(clock) & (t > clock + self.policy.max_future_s)
        ok = ~(dup | late | future)
        older = ok & known & (behind > 0)
        codes = np.where(dup, _DUP, np.where(late, _LATE, np.where(future, _FUT, _ACC)))
        codes = np.where(older, _OOO, codes).astype(np.int8)
        # newer: shift the window up; older inside the window: set its bit
        newer = ok & ~older
        gap = np.where(known, q - newest - 1, 0)
        bo, jo = b[newer], j[newer]
        up = np.clip(q[newer] - newest[newer], 0, SEQ_WINDOW).astype(np.uint64)
        moved = np.where(
            up >= SEQ_WINDOW,
            np.uint64(0),
            self._window[bo, jo] << np.minimum(up, np.uint64(SEQ_WINDOW - 1)),
        )
        self._window[bo, jo] = moved | np.uint64(1)
        self.last_seq[bo, jo] = q[newer]
        self.missed[bo, jo] += np.maximum(gap[newer], 0)
        bi, ji = b[older], j[older]
        self._window[bi, ji] |= np.uint64(1) << shift[older]
        # it fills a gap counted as missed when the newer one came
        self.missed[bi, ji] = np.maximum(0, self.missed[bi, ji] - 1)
        np.maximum.at(self.clock_s, b[ok], t[ok])
        return codes

    def release(self, fleet_clock_s: float | None = None) -> list[Sample]:
        """Samples whose clock has passed them by the lateness window, in time order.

        The clock is each boiler's own, or with ``fleet_clock_s`` one for the whole fleet
        (a twin that advances every boiler together): then everything up to
        ``fleet_clock_s − lateness_s`` is released and anything older arriving later is
        too late.
        """
        return self.release_arrays(fleet_clock_s).samples()

    def release_arrays(self, fleet_clock_s: float | None = None) -> Released:
        """``release`` as arrays."""
        if fleet_clock_s is None:
            return self._release(self.clock_s - self.policy.lateness_s)
        horizon = np.full(self.n_boilers, fleet_clock_s - self.policy.lateness_s)
        out = self._release(horizon)
        self.applied_s = np.maximum(self.applied_s, horizon)
        return out

    def flush(self) -> list[Sample]:
        """Everything still held, in time order (at shutdown)."""
        return self._release(np.full(self.n_boilers, np.inf)).samples()

    def _release(self, horizon: FloatArray) -> Released:
        if not self._pending:
            empty = np.zeros(0, dtype=np.int64)
            return Released(np.zeros(0), empty, empty, empty, np.zeros(0))
        t, b, j, q, v = (np.concatenate(parts) for parts in zip(*self._pending, strict=True))
        due = t <= horizon[b]
        keep = ~due
        self._pending = [(t[keep], b[keep], j[keep], q[keep], v[keep])] if keep.any() else []
        self._n_pending = int(np.count_nonzero(keep))
        t, b, j, q, v = t[due], b[due], j[due], q[due], v[due]
        if len(t) and t.min() != t.max():  # one time (the usual release): arrival order
            order = np.lexsort((q, j, b, t))
            t, b, j, q, v = t[order], b[order], j[order], q[order], v[order]
        if len(t):
            np.maximum.at(self.applied_s, b, t)
            # the last in time order of each (boiler, signal) is its newest value
            flat = b * self.n_signals + j
            last = _last_of_each(flat, self.n_boilers * self.n_signals)
            self.last_t[b[last], j[last]] = t[last]
            self.last_value[b[last], j[last]] = v[last]
        self.counts["released"] += len(t)
        return Released(t, b, j, q, v)

    def quality(self, now_s: float | FloatArray) -> tuple[FloatArray, np.ndarray]:
        """Age of each signal's last applied value at ``now_s`` (per boiler), and stale flags."""
        now = np.broadcast_to(np.asarray(now_s, dtype=float), (self.n_boilers,))[:, None]
        age: FloatArray = now - self.last_t
        stale = ~(age <= self.policy.stale_after_s)  # never seen: infinite age, stale
        return age, stale

    @property
    def pending(self) -> int:
        return self._n_pending
