"""Alarm-system performance (ISA-18.2 / EEMUA 191 figures) from a list of activations:
rates, floods, chattering, stale and most frequent alarms."""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from typing import Final

import numpy as np
from numpy.typing import NDArray

from twin_core.twin.alarms.definitions import AlarmError, FloatArray

FLOOD_COUNT: Final = 10
"""A flood is more than this many activations within FLOOD_WINDOW_S."""
FLOOD_WINDOW_S: Final = 600.0
CHATTER_COUNT: Final = 3
"""An alarm chatters when it activates this many times or more within CHATTER_WINDOW_S."""
CHATTER_WINDOW_S: Final = 60.0
STALE_AFTER_S: Final = 24 * 3600.0
"""An alarm active for longer than this is stale."""


@dataclass(frozen=True)
class Flood:
    """A period in which every 10-minute window starting at an activation held a flood."""

    start_s: float
    end_s: float
    activations: int


@dataclass(frozen=True)
class Performance:
    """Alarm-system figures over [start_s, end_s] for the activations given.

    rate_per_10min: mean activations per 10 minutes; peak_per_10min: the most within
    any 10-minute window (starting at an activation); floods: the periods above the
    flood count; chattering: (source, most activations in any minute) of each alarm at
    or above the chatter count; stale: (source, active since) of alarms active longer
    than stale_after_s at end_s; most_frequent: (source, count, share) by count.
    """

    start_s: float
    end_s: float
    activations: int
    rate_per_10min: float
    peak_per_10min: int
    floods: tuple[Flood, ...]
    time_in_flood_s: float
    chattering: tuple[tuple[str, int], ...]
    stale: tuple[tuple[str, float], ...]
    most_frequent: tuple[tuple[str, int, float], ...]


def _window_counts(t: FloatArray, window_s: float) -> NDArray[np.intp]:
    """For sorted times t, how many fall in [t_i, t_i + window) for each i."""
    out: NDArray[np.intp] = np.searchsorted(t, t + window_s, side="left") - np.arange(t.size)
    return out


def performance(
    t_s: Sequence[float] | FloatArray,
    sources: Sequence[str],
    start_s: float,
    end_s: float,
    active_since: Iterable[tuple[str, float]] = (),
    *,
    flood_count: int = FLOOD_COUNT,
    flood_window_s: float = FLOOD_WINDOW_S,
    chatter_count: int = CHATTER_COUNT,
    chatter_window_s: float = CHATTER_WINDOW_S,
    stale_after_s: float = STALE_AFTER_S,
    top: int = 10,
) -> Performance:
    """The figures for activations at times ``t_s`` of alarms ``sources`` (a tag, or any
    name that tells alarms apart, e.g. "vessel/boiler/TAG"), and the alarms currently
    active with the time they became active (for stale alarms)."""
    if not (math.isfinite(start_s) and math.isfinite(end_s) and end_s >= start_s):
        raise AlarmError("window", f"need start_s <= end_s, got {start_s}, {end_s}")
    t = np.asarray(t_s, dtype=np.float64)
    if t.shape != (len(sources),):
        raise AlarmError("sources", f"{len(sources)} sources for {t.size} activation times")
    inside = (t >= start_s) & (t <= end_s)
    order = np.argsort(t[inside], kind="stable")
    t = t[inside][order]
    src = [s for s, k in zip(sources, inside, strict=True) if k]
    src = [src[k] for k in order]
    n = int(t.size)
    span = max(end_s - start_s, 1e-9)
    counts = _window_counts(t, flood_window_s) if n else np.zeros(0, dtype=np.intp)
    peak = int(counts.max()) if n else 0
    floods: list[Flood] = []
    flooded_s = 0.0
    for i in np.nonzero(counts > flood_count)[0]:
        lo, hi = float(t[i]), float(t[i + counts[i] - 1])
        if floods and lo <= floods[-1].end_s:
            lo = floods[-1].start_s
            floods.pop()
        k = int(np.searchsorted(t, hi, side="right") - np.searchsorted(t, lo, side="left"))
        floods.append(Flood(lo, hi, k))
    flooded_s = sum(f.end_s - f.start_s for f in floods)
    by: dict[str, list[float]] = {}
    for s, ti in zip(src, t, strict=True):
        by.setdefault(s, []).append(float(ti))
    chattering = []
    for s, times in by.items():
        c = int(_window_counts(np.asarray(times), chatter_window_s).max())
        if c >= chatter_count:
            chattering.append((s, c))
    chattering.sort(key=lambda x: (-x[1], x[0]))
    stale = sorted(
        ((s, float(since)) for s, since in active_since if end_s - since >= stale_after_s),
        key=lambda x: x[1],
    )
    freq = sorted(((s, len(v)) for s, v in by.items()), key=lambda x: (-x[1], x[0]))[:top]
    return Performance(
        start_s=float(start_s),
        end_s=float(end_s),
        activations=n,
        rate_per_10min=n * 600.0 / span,
        peak_per_10min=peak
        if flood_window_s == 600.0
        else int(_window_counts(t, 600.0).max())
        if n
        else 0,
        floods=tuple(floods),
        time_in_flood_s=float(flooded_s),
        chattering=tuple(chattering),
        stale=tuple(stale),
        most_frequent=tuple((s, c, c / n) for s, c in freq),
    )
