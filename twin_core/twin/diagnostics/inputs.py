"""What the twin has each tick (``TickInputs``), and the forecast limits and crossing
times the predictive conditions read."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from twin_core.model.models import Model
from twin_core.model.rating import SIGNALS, VARIABLE, Rating, to_model
from twin_core.model.terms import FloatArray
from twin_core.twin import augmented as aug
from twin_core.twin.alarms import AlarmTable
from twin_core.twin.diagnostics.common import FORECAST_LIMITS, LIMIT_ALARM, SIG, BoolArray
from twin_core.twin.estimation import FilterParams, FilterState, Innovations
from twin_core.twin.forecast import Crossing, Limit


@dataclass(frozen=True)
class TickInputs:
    """What the twin has at sensor time ``t_s``, all arrays over boilers first.

    value (b, s): the sample of each signal that arrived this tick, engineering units
        (NaN where none arrived, or where the sample itself is NaN); present (b, s): a
        sample arrived (it may be NaN); age_s (b, s): time since each signal's last
        sample; out_of_range (b, s): the gateway flagged it.
    nu, S, nis (b, s): innovation [unit], its variance [unit²] and ν²/S of this tick's
        update, NaN where the signal did not update the estimate (valves, absent).
    s (b, ns), u (b, m): the filter's augmented state and held inputs after the update;
    level_est_mm (b,): the estimated drum level; crossing_s (b, len(FORECAST_LIMITS)):
        seconds from t_s to the latest forecast's crossing of each limit (inf: none
        within its horizon; NaN: no forecast).
    pressure_est_bar, pressure_std_bar, level_std_mm (b,): the estimated drum pressure
        and the standard deviations of the two estimates.
    """

    t_s: float
    value: FloatArray
    present: BoolArray
    age_s: FloatArray
    out_of_range: BoolArray
    nu: FloatArray
    S: FloatArray
    nis: FloatArray
    s: FloatArray
    u: FloatArray
    level_est_mm: FloatArray
    crossing_s: FloatArray
    pressure_est_bar: FloatArray
    pressure_std_bar: FloatArray
    level_std_mm: FloatArray


def tick_inputs(
    t_s: float,
    fp: FilterParams,
    state: FilterState,
    innovations: Innovations,
    value: FloatArray,
    present: BoolArray,
    age_s: FloatArray,
    *,
    out_of_range: BoolArray | None = None,
    crossing_s: FloatArray | None = None,
) -> TickInputs:
    """TickInputs from the estimator's objects; engineering values in SIGNALS order."""
    b = fp.batch
    nu = np.full((b, len(SIGNALS)), np.nan)
    S = nu.copy()
    nis = nu.copy()
    for k, sig in enumerate(innovations.signals):
        j = SIG[sig]
        g = fp.gain[:, j]  # model = gain·engineering + offset
        nu[:, j] = innovations.nu[:, k] / g
        S[:, j] = innovations.S[:, k] / g**2
        nis[:, j] = innovations.nis[:, k]
    var = VARIABLE[fp.model.name]
    v, d_s, _ = aug.observe(fp.am, state.s, state.u, (var["level_a"], var["drum_pressure"]))
    std = np.sqrt(np.maximum(np.einsum("bki,bij,bkj->bk", d_s, state.P, d_s), 0.0))
    ia, ip = SIG["level_a"], SIG["drum_pressure"]
    # model = gain·engineering + offset
    level = (v[:, 0] - fp.offset[:, ia]) / fp.gain[:, ia]
    pressure = (v[:, 1] - fp.offset[:, ip]) / fp.gain[:, ip]
    cross = np.full((b, len(FORECAST_LIMITS)), np.nan) if crossing_s is None else crossing_s
    oor = np.zeros((b, len(SIGNALS)), dtype=bool) if out_of_range is None else out_of_range
    return TickInputs(
        float(t_s), value, present, age_s, oor, nu, S, nis, state.s, state.u, level, cross,
        pressure, std[:, 1] / np.abs(fp.gain[:, ip]), std[:, 0] / np.abs(fp.gain[:, ia]),
    )  # fmt: skip


def forecast_limits(
    table: AlarmTable, model: Model, ratings: Rating | Sequence[Rating]
) -> list[Limit]:
    """The forecast limits (model variables) of the predictive alarms: LALL, LAHH, PAH,
    PAL at the set points of the process alarms of those tags (per boiler)."""
    b = table.batch
    per = [ratings] * b if isinstance(ratings, Rating) else list(ratings)
    var = VARIABLE[model.name]
    out = []
    for name in FORECAST_LIMITS:
        j = table.alarms.index(LIMIT_ALARM[name])
        d = table.defs[j]
        signal = "level_a" if d.signal.startswith("level") else d.signal
        sp = table.setpoint[:, j]
        value = np.array(
            [float(to_model(model, r, signal, np.array(sp[i]))) for i, r in enumerate(per)]
        )
        below = d.comparison in ("<", "<=")
        out.append(Limit(name, var[signal], value, "below" if below else "above"))
    return out


def crossing_times(crossings: Sequence[Crossing], issued_t_s: FloatArray, t_s: float) -> FloatArray:
    """Seconds from ``t_s`` to each crossing (b, len(FORECAST_LIMITS)); inf where none."""
    by = {c.limit.name: c for c in crossings}
    cols = []
    for name in FORECAST_LIMITS:
        c = by.get(name)
        if c is None:
            cols.append(np.full(issued_t_s.shape, np.nan))
            continue
        lead = np.where(np.isnan(c.mean_s), np.inf, c.mean_s)
        cols.append(np.maximum(issued_t_s + lead - t_s, 0.0))
    return np.stack(cols, axis=1)
