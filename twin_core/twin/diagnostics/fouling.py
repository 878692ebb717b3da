"""Fouling: a slow trend of the fuel deficit.

fouling_pct_h is the EW regression slope of the fuel deficit over fouling_tau_s, with the
steam demand as the balances follow it (through a lag of fouling_load_lag_s) as a second
regressor: a boiler's load-dependent mismatch is no trend, also while it settles. A
boiler whose model was calibrated to it (``DiagnosticParams.calibrated``) has no such
mismatch, and no load regressor.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from twin_core.model.terms import FloatArray
from twin_core.twin.diagnostics.common import BoolArray, ew
from twin_core.twin.diagnostics.params import DiagnosticParams


@dataclass(frozen=True)
class FoulingState:
    """The EW least-squares sums of the fuel deficit's trend."""

    load_lag: FloatArray  # (b,) the steam demand through fouling_load_lag_s
    ew_xx: FloatArray  # (b, 3, 3) EW sums x·xᵀ of x = [1, t (h), load_lag] …
    ew_xy: FloatArray  # (b, 3) … and x·y, y the fuel deficit: its trend


@dataclass(frozen=True)
class FoulingInputs:
    """amounts (b, 3), trusted (b,), fuel_open (b,), fuel_pct (b,): the balances'
    findings; steam (b,): the steam demand input; started_s: when the detectors started;
    first_heard_s, dt_s, heard (b,): each boiler's clock."""

    t_s: float
    started_s: float
    dt_s: FloatArray
    heard: BoolArray
    first_heard_s: FloatArray
    amounts: FloatArray
    trusted: BoolArray
    fuel_open: BoolArray
    fuel_pct: FloatArray
    steam: FloatArray


def initial_fouling_state(b: int) -> FoulingState:
    """No samples of the trend yet."""
    return FoulingState(np.full(b, np.nan), np.zeros((b, 3, 3)), np.zeros((b, 3)))


def fouling_step(
    state: FoulingState, x: FoulingInputs, p: DiagnosticParams
) -> tuple[FoulingState, FloatArray]:
    """The new sums and fouling_pct_h (b,) (NaN where not judged)."""
    t, dt = x.t_s, x.dt_s
    b = dt.shape[0]
    # y = a + slope·t + c·load by EW least squares: the trend the load does not explain;
    # fed only while the balances are judged and no other fault explains them better (a
    # fuel deficit read as 0 while a leak or a feed deficit explains a small residual,
    # then as itself, is a step the regression would take for a trend). The load is the
    # steam demand as the balances follow it: a boiler's load-dependent mismatch settles
    # with the operating point after each change of demand, and against the demand itself
    # that settling (and, while manoeuvring, the demand's jumps every few seconds that the
    # balances average) is a misfit the time column takes for a trend.
    wf = 1.0 - np.exp(-dt / p.fouling_tau_s)
    other = (x.amounts[:, 0] > 0) | (x.amounts[:, 1] > 0)
    y = np.where(x.fuel_open & x.trusted & ~other, x.amounts[:, 2], np.nan)
    fin = np.isfinite(y)
    th = (t - x.started_s) / 3600.0
    load_lag = ew(state.load_lag, x.steam, dt, p.fouling_load_lag_s, x.heard)
    # a calibrated boiler's model is its own at every load: no load-dependent mismatch to
    # regress out (the column is 0 and its ridge holds its coefficient at 0)
    load = np.where(p.calibrated, 0.0, load_lag)
    xr = np.stack([np.ones(b), np.full(b, th), load], axis=1)
    xx = np.where(
        fin[:, None, None],
        state.ew_xx + wf[:, None, None] * (xr[:, :, None] * xr[:, None, :] - state.ew_xx),
        state.ew_xx,
    )
    xy = np.where(
        fin[:, None],
        state.ew_xy + wf[:, None] * (xr * np.nan_to_num(y)[:, None] - state.ew_xy),
        state.ew_xy,
    )
    n0 = np.maximum(xx[:, 0, 0], 1e-12)
    var_t = xx[:, 1, 1] / n0 - (xx[:, 0, 1] / n0) ** 2
    ridge = np.diag([1e-9, 1e-9, p.load_ridge])
    coef = np.linalg.solve(xx / n0[:, None, None] + ridge, (xy / n0[:, None])[:, :, None])[:, :, 0]
    slope = np.where(var_t > (p.fouling_min_span_s / 3600.0) ** 2, coef[:, 1], 0.0)
    # a sudden loss is no trend
    sudden = ~(np.nan_to_num(x.fuel_pct) < p.fouling_max_loss_pct)
    # the estimate's own convergence is no trend: from each boiler's first samples (a
    # boiler first heard long after the twin started gets its warm-up too)
    warm = t - x.first_heard_s >= p.fouling_warmup_s
    fouling = np.where(x.trusted & ~sudden & warm, np.maximum(100.0 * slope, 0.0), np.nan)
    return FoulingState(load_lag, xx, xy), fouling
