"""What every detector family shares: the signals it reads, the condition values it
produces (``CONDITIONS``, in column order), and the EW mean and since-timer they update."""

from __future__ import annotations

from typing import Final

import numpy as np
from numpy.typing import NDArray

from twin_core.model.rating import SIGNALS
from twin_core.model.terms import FloatArray

BoolArray = NDArray[np.bool_]

LEVEL_PAIR: Final = ("level_a", "level_b")
FAST: Final = ("drum_pressure", "level_a", "level_b", "steam_flow")
"""Signals with innovations (the estimator's measurements)."""
IS_VALVE: Final = np.array([s.endswith("_valve") for s in SIGNALS])
GOVERNED: Final = {"fuel_valve": "drum_pressure", "feed_valve": "level_est"}
"""Each governed valve and the variable its governor holds."""
LEVEL_STATE: Final = {"seed": "phi_y", "bell_astrom": "x3"}
"""The state whose balance the drum level follows."""
FORECAST_LIMITS: Final = ("LALL", "LAHH", "PAH", "PAL")
"""The limits forecasts are checked against, named as the predictive alarms read them."""
LIMIT_ALARM: Final = {"LALL": "LALL_EST", "LAHH": "LAHH", "PAH": "PAH", "PAL": "PAL"}
"""The process alarm whose set point each forecast limit takes."""

HYPOTHESES: Final = ("leak", "feed_loss", "fuel_loss")
"""The single process faults the balances weigh against each other (rates.hypotheses)."""
PER_SIGNAL: Final = ("age_s", "bad_s", "range_s", "frozen_s")
PER_FAST: Final = ("spikes_per_min", "noise_ratio", "step")


def _names() -> tuple[str, ...]:
    out = ["level_a", "level_b", "level_est", "drum_pressure"]
    out += [f"forecast.{n}_s" for n in FORECAST_LIMITS]
    out += [f"{s}.{m}" for s in SIGNALS for m in PER_SIGNAL]
    out += [f"{s}.{m}" for s in FAST for m in PER_FAST]
    out += [f"{s}.{m}" for s in LEVEL_PAIR for m in ("bias_mm", "drift_mm")]
    out += ["level.disagree_mm"]
    out += ["process.leak_pct", "process.feed_loss_pct", "process.fuel_loss_pct"]
    out += ["process.fouling_pct_h"]
    out += [f"process.{h}_fit_pct" for h in HYPOTHESES]
    out += ["process.unexplained_pct", "process.departure_pct"]
    out += [f"{v}.{m}" for v in GOVERNED for m in ("saturated_s", "motion", "error")]
    return tuple(out)


CONDITIONS: Final[tuple[str, ...]] = _names()
"""Every condition value ``step`` produces, in column order."""
COLUMN: Final = {n: k for k, n in enumerate(CONDITIONS)}
"""Each condition value's column."""
SIG: Final = {s: k for k, s in enumerate(SIGNALS)}
"""Each signal's column in SIGNALS order."""


def ew(
    old: FloatArray, new: FloatArray, dt: FloatArray, tau: float, where: BoolArray
) -> FloatArray:
    """Exponentially weighted mean updated where ``where`` (old NaN: start at new); dt
    per boiler, broadcast against ``old``."""
    w = 1.0 - np.exp(-dt / tau) if tau > 0 else 1.0
    upd = np.where(np.isnan(old), new, old + w * (new - old))
    out: FloatArray = np.where(where, upd, old)
    return out


def since(since: FloatArray, cond: BoolArray, t: float) -> FloatArray:
    """When ``cond`` became true, held while it stays true (NaN while false)."""
    out: FloatArray = np.where(cond, np.where(np.isnan(since), t, since), np.nan)
    return out
