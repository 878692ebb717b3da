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

import heapq
import math
from collections import Counter, deque
from dataclasses import dataclass
from enum import Enum

import numpy as np

from twin_core.terms import FloatArray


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
    seq_memory: int = 256  # sequence numbers remembered per signal for duplicate detection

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


class StreamAligner:
    """Time ordering and data quality for a fleet's sensor samples."""

    def __init__(self, n_boilers: int, n_signals: int, policy: StreamPolicy | None = None):
        self.policy = policy or StreamPolicy()
        self.n_boilers, self.n_signals = n_boilers, n_signals
        self.clock_s = np.full(n_boilers, -np.inf)  # newest measurement time per boiler
        self.applied_s = np.full(n_boilers, -np.inf)  # time up to which samples were released
        self.last_t = np.full((n_boilers, n_signals), -np.inf)
        self.last_value = np.full((n_boilers, n_signals), np.nan)
        self.last_seq = np.full((n_boilers, n_signals), -1, dtype=np.int64)
        self._seen: list[list[deque[int]]] = [
            [deque(maxlen=self.policy.seq_memory) for _ in range(n_signals)]
            for _ in range(n_boilers)
        ]
        self._heap: list[Sample] = []
        self.counts: Counter[str] = Counter()
        self.missed = np.zeros((n_boilers, n_signals), dtype=np.int64)

    def offer(self, s: Sample) -> Verdict:
        """Take one arriving sample; returns what was done with it (and counts it)."""
        seen = self._seen[s.boiler][s.signal]
        if s.seq in seen:
            return self._count(Verdict.DUPLICATE)
        if s.t_s < self.applied_s[s.boiler]:
            return self._count(Verdict.TOO_LATE)
        clock = self.clock_s[s.boiler]
        if math.isfinite(clock) and s.t_s > clock + self.policy.max_future_s:
            return self._count(Verdict.FUTURE)
        seen.append(s.seq)
        newest_seq = self.last_seq[s.boiler, s.signal]
        if newest_seq >= 0 and s.seq > newest_seq + 1:
            self.missed[s.boiler, s.signal] += s.seq - newest_seq - 1
        verdict = Verdict.ACCEPTED
        if s.seq < newest_seq:
            verdict = Verdict.OUT_OF_ORDER
            # it fills a gap counted as missed when the newer one came
            self.missed[s.boiler, s.signal] = max(0, self.missed[s.boiler, s.signal] - 1)
        else:
            self.last_seq[s.boiler, s.signal] = s.seq
        self.clock_s[s.boiler] = max(clock, s.t_s)
        heapq.heappush(self._heap, s)
        return self._count(verdict)

    def release(self, fleet_clock_s: float | None = None) -> list[Sample]:
        """Samples whose clock has passed them by the lateness window, in time order.

        The clock is each boiler's own, or with ``fleet_clock_s`` one for the whole fleet
        (a twin that advances every boiler together): then everything up to
        ``fleet_clock_s − lateness_s`` is released and anything older arriving later is
        too late.
        """
        if fleet_clock_s is None:
            return self._release(self.clock_s - self.policy.lateness_s)
        horizon = np.full(self.n_boilers, fleet_clock_s - self.policy.lateness_s)
        out = self._release(horizon)
        self.applied_s = np.maximum(self.applied_s, horizon)
        return out

    def flush(self) -> list[Sample]:
        """Everything still held, in time order (at shutdown)."""
        return self._release(np.full(self.n_boilers, np.inf))

    def _release(self, horizon: FloatArray) -> list[Sample]:
        out: list[Sample] = []
        keep: list[Sample] = []
        while self._heap:
            s = heapq.heappop(self._heap)
            if s.t_s <= horizon[s.boiler]:
                out.append(s)
                self.applied_s[s.boiler] = max(self.applied_s[s.boiler], s.t_s)
                self.last_t[s.boiler, s.signal] = s.t_s
                self.last_value[s.boiler, s.signal] = s.value
            else:
                keep.append(s)
        for s in keep:
            heapq.heappush(self._heap, s)
        self.counts["released"] += len(out)
        return out

    def quality(self, now_s: float | FloatArray) -> tuple[FloatArray, np.ndarray]:
        """Age of each signal's last applied value at ``now_s`` (per boiler), and stale flags."""
        now = np.broadcast_to(np.asarray(now_s, dtype=float), (self.n_boilers,))[:, None]
        age: FloatArray = now - self.last_t
        stale = ~(age <= self.policy.stale_after_s)  # never seen: infinite age, stale
        return age, stale

    @property
    def pending(self) -> int:
        return len(self._heap)

    def _count(self, v: Verdict) -> Verdict:
        self.counts[v.value] += 1
        return v
