"""How each boiler's steam demand moves, learned from its steam valve, for the forecast.

A forecast that holds today's demand forever is only right while the demand holds; its
bands must also carry how the demand may move within the horizon. The model here is the
simplest with the right second moments: the effective steam valve u does a random walk,
Var[u(t + τ) − u(t)] = q·τ, whose PSD q [valve fraction²/s] is learned per boiler from the
filter's held steam valve:

    every ``every_s``:  r ← (1 − a)·r + a·((Δu)² − 2σ²)/Δt,   a = 1 − e^(−Δt/memory_s)

an exponentially weighted mean of the squared increments per second, less the valve
sensor's own noise (σ² its variance: two samples' worth in each increment), with the weight of
history it holds (seconds, up to ``memory_s``). Until history accrues, q is blended with a
prior: q = (w·r + w0·q0)/(w + w0). A demand that jumps (a compound Poisson process of rate
λ and jumps J) has the same second moments as a random walk of PSD λ·E[J²], so steps and
ramps alike are covered by the bands, not predicted by the mean. A gap longer than
``max_gap_s`` between checkpoints (a twin restarted, a feed lost) starts a new increment
instead of taking one across it.

Pure functions over (b,) arrays, as the rest of the core.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from twin_core.model.terms import FloatArray


@dataclass(frozen=True)
class DemandParams:
    """How the demand's PSD is learned; defaults for a ship's auxiliary boiler."""

    every_s: float = 10.0  # sensor time between checkpoints
    memory_s: float = 900.0  # the exponential weighting's time constant: about a leg
    max_gap_s: float = 60.0  # a longer gap restarts the increments
    prior_psd: float = 1e-5  # [1/s] before history (voyages: 4e-6-3e-5, bench/forecast_voyage.py)
    prior_weight_s: float = 300.0  # the prior counts as this much history

    def __post_init__(self) -> None:
        for name in ("every_s", "memory_s", "max_gap_s", "prior_weight_s"):
            v = getattr(self, name)
            if not (np.isfinite(v) and v > 0):
                raise ValueError(f"demand {name} must be a positive number, got {v}")
        if not (np.isfinite(self.prior_psd) and self.prior_psd >= 0):
            raise ValueError(f"demand prior_psd must be ≥ 0, got {self.prior_psd}")


@dataclass(frozen=True)
class DemandState:
    """Per boiler: the last checkpoint's sensor time (NaN: none) and steam valve, the
    weighted mean r of (Δu)²/Δt [1/s], and the seconds of history it holds."""

    t_s: FloatArray
    u: FloatArray
    rate: FloatArray
    weight_s: FloatArray

    @staticmethod
    def empty(n: int) -> DemandState:
        nan = np.full(n, np.nan)
        return DemandState(nan, nan.copy(), np.zeros(n), np.zeros(n))

    def rows(self, idx: np.ndarray) -> DemandState:
        return DemandState(self.t_s[idx], self.u[idx], self.rate[idx], self.weight_s[idx])


def observe(
    ds: DemandState,
    p: DemandParams,
    rows: np.ndarray,
    t_s: FloatArray,
    u: FloatArray,
    noise_var: FloatArray,
) -> DemandState:
    """Take the steam valve u (len(rows),) of boilers ``rows`` at sensor times t_s, its
    sensor's noise variance noise_var: a checkpoint where ``every_s`` has passed since the
    last (or there was none)."""
    t0, u0 = ds.t_s[rows], ds.u[rows]
    dt = t_s - t0
    fresh = np.isnan(t0) | (dt > p.max_gap_s) | ~np.isfinite(u0)
    due = fresh | (dt >= p.every_s)
    if not due.any():
        return ds
    take = due & ~fresh & np.isfinite(u)
    with np.errstate(invalid="ignore", divide="ignore"):
        inc = np.where(take, ((u - u0) ** 2 - 2.0 * noise_var) / np.where(take, dt, 1.0), 0.0)
        a = np.where(take, -np.expm1(-np.where(take, dt, 0.0) / p.memory_s), 0.0)
    rate, weight = ds.rate.copy(), ds.weight_s.copy()
    r, w = rate[rows], weight[rows]
    # the first increment is taken whole; after it the weighting forgets at memory_s
    rate[rows] = np.where(take, np.where(w > 0, (1.0 - a) * r + a * inc, inc), r)
    weight[rows] = np.where(take, np.minimum(w + np.where(take, dt, 0.0), p.memory_s), w)
    t_new, u_new = ds.t_s.copy(), ds.u.copy()
    keep = due & np.isfinite(u)
    t_new[rows] = np.where(keep, t_s, t0)
    u_new[rows] = np.where(keep, u, u0)
    return DemandState(t_new, u_new, rate, weight)


def psd(ds: DemandState, p: DemandParams) -> FloatArray:
    """The demand's PSD q (b,) [valve fraction²/s]: history blended with the prior."""
    w, w0 = ds.weight_s, p.prior_weight_s
    out: FloatArray = np.maximum((w * ds.rate + w0 * p.prior_psd) / (w + w0), 0.0)
    return out
