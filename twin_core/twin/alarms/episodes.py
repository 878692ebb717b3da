"""A voyage's alarm transitions read after the fact: episodes with their first-out, and
the alarm-system figures of EEMUA 191 that ``performance`` does not give.

An **episode** is one boiler's cluster of activations: it opens with an activation
that comes more than ``window_s`` after that boiler's previous activation (a quiet
period), and every activation within ``window_s`` of the one before it belongs to it.
Its **first-out** is its first activation; on a tie in time the highest priority, then
the first in ``order`` (the alarm set's). This is the rule the lifecycle marks
``first_out`` by as it runs (``first_out_window_s``, 30 s by default), so a report
of a voyage names the same alarm the operator saw marked.

The figures over fixed 10-minute intervals (EEMUA 191's "alarms per 10 minutes"): the
count in each interval ``[start_s + k·600, start_s + (k+1)·600)``, their mean and peak,
and the share of intervals in flood (more than 10 activations). ``performance`` gives
the sliding-window figures (peak in any 10 minutes from an activation, merged floods,
chattering, the most frequent alarms); ``figures`` puts both together with the alarms
standing at the end (active, acknowledged or not) and those left off the display
(shelved, suppressed, out of service).

Pure: transitions in (``Change``), figures out.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from twin_core.twin.alarms.definitions import PRIORITIES, AlarmError
from twin_core.twin.alarms.lifecycle import MODES
from twin_core.twin.alarms.performance import (
    FLOOD_COUNT,
    FLOOD_WINDOW_S,
    Performance,
    performance,
)

STANDING_STATES: tuple[str, ...] = ("unack", "acked")
"""An alarm standing at the end is active: unacknowledged or acknowledged."""


def is_activation(state: str, previous: str) -> bool:
    """A new alarm for the operator: into unack from normal, rtn_unack or a mode (as
    ``Transition.is_activation`` and the journal count them)."""
    return state == "unack" and previous in ("normal", "rtn_unack", *MODES)


@dataclass(frozen=True)
class Change:
    """One alarm transition, as published: when, which boiler and alarm, into which
    state from which, its priority."""

    t_s: float
    boiler: str
    alarm: str
    state: str
    previous: str
    priority: str

    @property
    def is_activation(self) -> bool:
        return is_activation(self.state, self.previous)


@dataclass(frozen=True)
class Raised:
    """One activation: when, which alarm, its priority (``low`` … ``critical``)."""

    t_s: float
    alarm: str
    priority: str


@dataclass(frozen=True)
class Episode:
    """One boiler's cluster of activations (see the module); ``first_out`` is
    ``raised[0]``, the rest in time order."""

    boiler: str
    number: int  # 1, 2, … per boiler
    raised: tuple[Raised, ...]

    @property
    def first_out(self) -> Raised:
        return self.raised[0]

    @property
    def start_s(self) -> float:
        return self.raised[0].t_s

    @property
    def end_s(self) -> float:
        return max(r.t_s for r in self.raised)


def _rank(priority: str) -> int:
    return PRIORITIES.index(priority) if priority in PRIORITIES else -1


def episodes(
    changes: Sequence[Change], window_s: float, order: Sequence[str] = ()
) -> tuple[Episode, ...]:
    """The episodes of the activations among ``changes`` (any order), by boiler (first
    seen first), then time; ``order`` the alarm set's tags, for ties."""
    if not (math.isfinite(window_s) and window_s >= 0.0):
        raise AlarmError("window_s", f"must be a finite number >= 0, got {window_s}")
    place = {tag: i for i, tag in enumerate(order)}
    raised = [c for c in changes if c.is_activation]
    out: list[Episode] = []
    for boiler in dict.fromkeys(c.boiler for c in raised):
        # time, then highest priority, then the alarm set's order (unknown tags last)
        mine = sorted(
            (c for c in raised if c.boiler == boiler),
            key=lambda c: (c.t_s, -_rank(c.priority), place.get(c.alarm, len(place))),
        )
        groups: list[list[Raised]] = []
        last = -math.inf
        for c in mine:
            r = Raised(c.t_s, c.alarm, c.priority)
            if r.t_s - last > window_s or not groups:
                groups.append([r])
            else:
                groups[-1].append(r)
            last = r.t_s
        out += [Episode(boiler, k + 1, tuple(g)) for k, g in enumerate(groups)]
    return tuple(out)


@dataclass(frozen=True)
class Intervals:
    """Activations per fixed 10-minute interval of [start_s, end_s]. The last interval
    may be shorter; a tail shorter than a tenth of an interval is no interval of its own
    (its activations count in the interval before)."""

    start_s: float
    interval_s: float
    counts: tuple[int, ...]
    flood_count: int

    @property
    def mean(self) -> float:
        return float(np.mean(self.counts)) if self.counts else 0.0

    @property
    def peak(self) -> int:
        return max(self.counts, default=0)

    @property
    def flooded(self) -> int:
        """Intervals with more than ``flood_count`` activations."""
        return sum(1 for c in self.counts if c > self.flood_count)

    @property
    def flood_share(self) -> float:
        """The share of intervals in flood, 0 … 1 (0 with no interval)."""
        return self.flooded / len(self.counts) if self.counts else 0.0


def intervals(
    t_s: Sequence[float] | np.ndarray,
    start_s: float,
    end_s: float,
    *,
    interval_s: float = FLOOD_WINDOW_S,
    flood_count: int = FLOOD_COUNT,
) -> Intervals:
    """Activations at ``t_s`` counted in fixed intervals from ``start_s`` (see Intervals)."""
    if not (math.isfinite(start_s) and math.isfinite(end_s) and end_s >= start_s):
        raise AlarmError("window", f"need start_s <= end_s, got {start_s}, {end_s}")
    if not interval_s > 0.0:
        raise AlarmError("interval_s", f"must be > 0, got {interval_s}")
    t = np.asarray(t_s, dtype=np.float64)
    t = t[(t >= start_s) & (t <= end_s)]
    whole, rest = divmod(end_s - start_s, interval_s)
    n = int(whole) + (1 if rest >= 0.1 * interval_s or whole == 0 else 0)
    k = np.minimum(((t - start_s) // interval_s).astype(np.int64), n - 1)
    counts = np.bincount(k, minlength=n)[:n]
    return Intervals(float(start_s), float(interval_s), tuple(int(c) for c in counts), flood_count)


@dataclass(frozen=True)
class Standing:
    """An alarm not in normal at the end: its state, its last change and its last
    activation (NaN: none among the transitions given)."""

    boiler: str
    alarm: str
    state: str
    since_s: float
    priority: str
    raised_s: float = math.nan


def last_states(changes: Sequence[Change]) -> tuple[Standing, ...]:
    """Each (boiler, alarm)'s last change (in the order given, which is the order they
    were published in) where it is not back to normal, by time."""
    last: dict[tuple[str, str], Standing] = {}
    for c in changes:
        before = last.get((c.boiler, c.alarm))
        raised = c.t_s if c.is_activation else (before.raised_s if before else math.nan)
        last[(c.boiler, c.alarm)] = Standing(c.boiler, c.alarm, c.state, c.t_s, c.priority, raised)
    return tuple(sorted((s for s in last.values() if s.state != "normal"), key=lambda s: s.since_s))


@dataclass(frozen=True)
class Figures:
    """A voyage's (or a boiler's) alarm-system figures: the sliding-window ones of
    ``performance``, the fixed 10-minute intervals, and what stands at the end."""

    performance: Performance
    intervals: Intervals
    standing: tuple[Standing, ...]  # active (unack or acked) at the end
    hidden: tuple[Standing, ...]  # shelved, suppressed or out of service at the end


def figures(
    changes: Sequence[Change],
    start_s: float,
    end_s: float,
    *,
    source_by_boiler: bool = True,
) -> Figures:
    """The figures of ``changes`` (in published order) over [start_s, end_s]. Sources
    are ``boiler/TAG`` (``source_by_boiler=False``: the tag alone, for one boiler)."""
    raised = [c for c in changes if c.is_activation]
    times = [c.t_s for c in raised]
    sources = [f"{c.boiler}/{c.alarm}" if source_by_boiler else c.alarm for c in raised]
    after = last_states(changes)
    standing = tuple(s for s in after if s.state in STANDING_STATES)
    hidden = tuple(s for s in after if s.state in MODES)
    since = [
        (f"{s.boiler}/{s.alarm}" if source_by_boiler else s.alarm, s.raised_s)
        for s in standing
        if math.isfinite(s.raised_s)
    ]
    return Figures(
        performance=performance(times, sources, start_s, end_s, since),
        intervals=intervals(times, start_s, end_s),
        standing=standing,
        hidden=hidden,
    )
