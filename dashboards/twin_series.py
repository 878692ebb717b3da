"""What of the twin's state a recording keeps, in the units an engineer reads.

The core's estimate is in model units (the seed model's normalized pressure, the filter's
disturbance states as fractions); a recording shows engineering units, so that a panel
can be read without the model at hand. This module turns a batch of the core's results
into named series, ``path → (mean, std)`` over the rows asked for (std NaN: no band), with
the path relative to a boiler's root and each path's unit and meaning in ``SERIES``
(docs/recording.md lists them).

Pure: arrays in, arrays out, nothing of rerun; dashboards/live.py logs what it returns.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from twin_core.model.rating import SIGNALS
from twin_core.model.terms import FloatArray
from twin_core.twin import alarms as al
from twin_core.twin.diagnostics.common import COLUMN
from twin_core.twin.estimation import Estimate
from twin_core.twin.fleet import FleetTwin


@dataclass(frozen=True)
class Series:
    """One recorded quantity: its unit and what it is."""

    unit: str
    meaning: str


ESTIMATES: Mapping[str, Series] = {
    "twin/state/drum_pressure": Series("bar(g)", "the twin's drum pressure estimate"),
    "twin/state/drum_level": Series(
        "mm", "the twin's drum level estimate (what both level transmitters measure)"
    ),
}
"""The engineering estimates (``FleetTwin.engineering``), each with its 90 % band (the
steam flow is an input to both models, measured, not estimated)."""

DISTURBANCES: Mapping[str, Series] = {
    "twin/disturbance/steam_leak": Series(
        "% steam valve",
        "the filter's d_leak: steam lost where no meter sees it, in % of the steam "
        "valve's range (seed: of rated steam)",
    ),
    "twin/disturbance/feed_loss": Series(
        "%", "the filter's 1 - g_feed: the feed water's effect lost, in % of what the valve passes"
    ),
    "twin/disturbance/fuel_loss": Series(
        "%", "the filter's 1 - g_fuel: the fuel's effect lost (fouling, flame), in %"
    ),
    "twin/disturbance/pressure_offset": Series(
        "bar/min", "the filter's d_p: a drift of the pressure balance the model does not have"
    ),
}
"""The filter's hidden disturbance states, each with its 90 % band."""

DIAGNOSES: Mapping[str, Series] = {
    "twin/diagnosis/leak_pct": Series(
        "% steam range",
        "condition process.leak_pct: the steam draw the balances isolate as a leak (0 until "
        "the leak hypothesis has explained them best for its hold time; gap: not judged)",
    ),
    "twin/diagnosis/feed_loss_pct": Series(
        "%", "condition process.feed_loss_pct: the feed deficit the balances isolate"
    ),
    "twin/diagnosis/fuel_loss_pct": Series(
        "%", "condition process.fuel_loss_pct: the fuel deficit of the pressure balance"
    ),
    "twin/diagnosis/fouling_pct_h": Series(
        "%/h", "condition process.fouling_pct_h: the fuel deficit's slow trend"
    ),
}
"""The diagnostics' condition values the process alarms compare (no band)."""

ALARM_COUNTS: Mapping[str, Series] = {
    "twin/alarms/active": Series("1", "alarms whose condition is active (unack or acked)"),
    "twin/alarms/unack": Series("1", "alarms waiting for an acknowledgement (unack, rtn_unack)"),
}
"""How many of a boiler's alarms need attention."""

SERIES: Mapping[str, Series] = {**ESTIMATES, **DISTURBANCES, **DIAGNOSES, **ALARM_COUNTS}
"""Every series recorded from a boiler's state, by path under its root: the estimates
(``FleetTwin.engineering``) and what ``derived_series`` gives."""

_CONDITION = {
    "twin/diagnosis/leak_pct": "process.leak_pct",
    "twin/diagnosis/feed_loss_pct": "process.feed_loss_pct",
    "twin/diagnosis/fuel_loss_pct": "process.fuel_loss_pct",
    "twin/diagnosis/fouling_pct_h": "process.fouling_pct_h",
}
_PRESSURE = SIGNALS.index("drum_pressure")


def disturbances(
    twin: FleetTwin, e: Estimate, rows: np.ndarray
) -> dict[str, tuple[FloatArray, FloatArray]]:
    """The filter's disturbance states of an estimate of the boilers ``rows`` (row r of
    ``e`` is boiler rows[r]), in display units."""
    out: dict[str, tuple[FloatArray, FloatArray]] = {}
    if "d_leak" in e.names:
        m, s = e["d_leak"]
        out["twin/disturbance/steam_leak"] = (100.0 * m, 100.0 * s)
    for name, path in (("g_feed", "feed_loss"), ("g_fuel", "fuel_loss")):
        if name in e.names:
            m, s = e[name]
            out[f"twin/disturbance/{path}"] = (100.0 * (1.0 - m), 100.0 * s)
    if "d_p" in e.names:
        # engineering = (model - offset) / gain, so a rate in model units per second is
        # rate / gain in bar per second
        m, s = e["d_p"]
        gain = twin.fp.gain[rows, _PRESSURE]
        out["twin/disturbance/pressure_offset"] = (60.0 * m / gain, 60.0 * s / np.abs(gain))
    return out


def diagnoses(twin: FleetTwin, rows: np.ndarray) -> dict[str, tuple[FloatArray, FloatArray]]:
    """The process condition values of the last judgement of the boilers ``rows``."""
    held = twin.value.held[rows]
    nan = np.full(len(rows), np.nan)
    return {path: (held[:, COLUMN[cond]], nan) for path, cond in _CONDITION.items()}


def alarm_counts(twin: FleetTwin, rows: np.ndarray) -> dict[str, tuple[FloatArray, FloatArray]]:
    """How many alarms of each of the boilers ``rows`` are active, and unacknowledged."""
    state = twin.bank.state[rows]
    nan = np.full(len(rows), np.nan)
    active = np.isin(state, (al.UNACK, al.ACKED)).sum(axis=1).astype(np.float64)
    unack = np.isin(state, (al.UNACK, al.RTN_UNACK)).sum(axis=1).astype(np.float64)
    return {"twin/alarms/active": (active, nan), "twin/alarms/unack": (unack, nan)}


def derived_series(
    twin: FleetTwin, e: Estimate, rows: np.ndarray
) -> dict[str, tuple[FloatArray, FloatArray]]:
    """The series of ``SERIES`` but the estimates (the disturbances, diagnoses and alarm
    counts, which move slowly) for the boilers ``rows`` (row r of ``e`` is boiler
    rows[r])."""
    out = disturbances(twin, e, rows)
    out.update(diagnoses(twin, rows))
    out.update(alarm_counts(twin, rows))
    return out


def active_alarms(twin: FleetTwin, row: int, tags: Sequence[str]) -> tuple[str, ...]:
    """The tags (``tags``: the table's) of one boiler's alarms that need attention (any
    state but normal), highest priority first."""
    ks = np.flatnonzero(twin.bank.state[row] != al.NORMAL)
    if not len(ks):
        return ()
    order = sorted(ks.tolist(), key=lambda k: (-int(twin.table.priority[k]), k))
    return tuple(tags[k] for k in order)
