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


# The demand's trend: a ramp in progress continues, damped (Holt's damped trend).
#
# The held valve is right while the demand holds and wrong by the rest of a ramp while it
# ramps. The steam valve's samples are averaged over bins of ``bin_s``; the last ``bins``
# bin means give bins − 1 slopes between neighbours. A ramp in progress moves all of them
# the same way; a step moves at most the two slopes of the bin it falls in, and noise
# moves each alone. So a ramp is found where every slope has the same sign, is beyond z of
# its noise's std and at least ``even`` of the steepest (a hold is not made a trend by
# noise, nor a step or a ramp shorter than the bins by where it falls among them); its
# rate v is then the slope across all the bins, else 0. The mean forecast takes the valve
# on as u(τ) = u(0) + v·T·(1 − e^(−τ/T)): the rate decays with the time constant T,
# learned per boiler as the mean remaining run of the ramps it has seen. A ramp whose
# trend ran A s has, at a time drawn uniformly over its run, A/2 left; weighted by how
# long each ran (a longer ramp is met more often), E[A²]/(2·E[A]), from exponentially
# weighted sums over the last ``memory_ramps`` ramps, blended with a prior of ``prior_s``
# worth ``prior_ramps`` ramps.


@dataclass(frozen=True)
class TrendParams:
    """How the steam valve's trend is found and damped; defaults for a 2 Hz valve sensor."""

    bin_s: float = 2.5  # samples averaged per bin [s]
    bins: int = 4  # bins whose neighbouring slopes must agree (bins − 1 slopes)
    z: float = 3.0  # every slope beyond z of its noise std
    even: float = 0.5  # and at least this share of the steepest (a ramp is even)
    prior_s: float = 15.0  # the damping's time constant before any ramp is seen [s]
    prior_ramps: float = 3.0  # the prior counts as this many ramps
    memory_ramps: float = 30.0  # the ramps the weighting holds
    max_gap_s: float = 10.0  # a longer silence of the valve starts the bins afresh

    def __post_init__(self) -> None:
        if not 0.0 <= self.even <= 1.0:
            raise ValueError(f"trend even must be in [0, 1], got {self.even}")
        for name in ("bin_s", "z", "prior_s", "prior_ramps", "memory_ramps", "max_gap_s"):
            v = getattr(self, name)
            if not (np.isfinite(v) and v > 0):
                raise ValueError(f"trend {name} must be a positive number, got {v}")
        if not (isinstance(self.bins, int) and self.bins >= 3):
            raise ValueError(f"trend bins must be an integer ≥ 3, got {self.bins!r}")


@dataclass(frozen=True)
class TrendState:
    """Per boiler: the open bin (its start time, NaN: none; sum and count of its samples),
    the last complete bins' means (b, bins), oldest first (NaN: none yet), and their
    sample counts; the trend v [valve fraction/s] and how long it has run [s]; the ramps'
    exponentially weighted count, Σ A and Σ A² [s, s²]."""

    t0_s: FloatArray
    total: FloatArray
    count: FloatArray
    means: FloatArray
    counts: FloatArray
    rate: FloatArray
    run_s: FloatArray
    ramps: FloatArray
    sum_s: FloatArray
    sum_s2: FloatArray

    @staticmethod
    def empty(n: int, p: TrendParams) -> TrendState:
        z = np.zeros(n)
        return TrendState(
            np.full(n, np.nan), z, z, np.full((n, p.bins), np.nan), np.zeros((n, p.bins)),
            z, z, z, z, z,
        )  # fmt: skip

    def rows(self, idx: np.ndarray) -> TrendState:
        return TrendState(*(getattr(self, f)[idx] for f in self.__dataclass_fields__))

    def with_rows(self, idx: np.ndarray, sub: TrendState) -> TrendState:
        out = {}
        for f in self.__dataclass_fields__:
            a = getattr(self, f).copy()
            a[idx] = getattr(sub, f)
            out[f] = a
        return TrendState(**out)


def observe_trend(
    ts: TrendState,
    p: TrendParams,
    rows: np.ndarray,
    t_s: FloatArray,
    u: FloatArray,
    noise_var: FloatArray,
) -> TrendState:
    """Take the steam valve u (len(rows),) of boilers ``rows`` at sensor times t_s, its
    sensor's noise variance noise_var: into the open bin, or closing it (and updating the
    trend) where ``bin_s`` has passed since it opened."""
    s = ts.rows(rows)
    ok = np.isfinite(u)
    with np.errstate(invalid="ignore"):
        gap = ~(t_s - s.t0_s <= p.max_gap_s)  # NaN (no bin) counts as a gap
        close = ok & ~gap & (t_s - s.t0_s >= p.bin_s) & (s.count > 0)
    means, counts = s.means.copy(), s.counts.copy()
    # a gap forgets the bins (a ramp is not taken across a silence); the ramps' sums stay
    means[gap & ok] = np.nan
    counts[gap & ok] = 0.0
    closed = np.where(close, s.total / np.where(close, s.count, 1.0), np.nan)
    means[close] = np.column_stack([means[close, 1:], closed[close]])
    counts[close] = np.column_stack([counts[close, 1:], s.count[close]])
    # the slopes between neighbouring bins, and the noise std of one: √(σ²/n₁ + σ²/n₂)/bin_s
    slopes = np.diff(means, axis=1) / p.bin_s
    with np.errstate(divide="ignore", invalid="ignore"):
        sd = np.sqrt(noise_var[:, None] * (1 / counts[:, 1:] + 1 / counts[:, :-1])) / p.bin_s
        same = np.all(slopes > 0, axis=1) | np.all(slopes < 0, axis=1)
        least, most = np.min(np.abs(slopes), axis=1), np.max(np.abs(slopes), axis=1)
        found = same & (least > p.z * np.max(sd, axis=1)) & (least >= p.even * most)
    # the ramp's rate: the slope across all the bins (unbiased, and the least noisy)
    whole = (means[:, -1] - means[:, 0]) / (p.bin_s * (p.bins - 1))
    fresh = np.where(found, whole, 0.0)
    rate = np.where(close, fresh, np.where(gap & ok, 0.0, s.rate))
    # a ramp's run: grows while the trend keeps its sign; its end (or turn) is a ramp seen
    was, now = s.rate != 0, rate != 0
    cont = close & was & now & (np.sign(rate) == np.sign(s.rate))
    ended = close & was & ~cont  # a ramp cut by a gap is not counted
    keep = 1.0 - 1.0 / p.memory_ramps
    ramps = np.where(ended, keep * s.ramps + 1.0, s.ramps)
    sum_s = np.where(ended, keep * s.sum_s + s.run_s, s.sum_s)
    sum_s2 = np.where(ended, keep * s.sum_s2 + s.run_s**2, s.sum_s2)
    run = np.where(cont, s.run_s + p.bin_s, np.where(close & now, p.bin_s, s.run_s))
    run = np.where((close | (gap & ok)) & ~now, 0.0, run)
    opened = (close | gap) & ok
    t0 = np.where(opened, t_s, s.t0_s)
    total = np.where(opened, u, np.where(ok, s.total + np.where(ok, u, 0.0), s.total))
    count = np.where(opened, 1.0, np.where(ok, s.count + 1.0, s.count))
    sub = TrendState(t0, total, count, means, counts, rate, run, ramps, sum_s, sum_s2)
    return ts.with_rows(rows, sub)


def trend(ts: TrendState, p: TrendParams) -> tuple[FloatArray, FloatArray]:
    """The steam valve's trend v (b,) [valve fraction/s] and its damping time constant
    T (b,) [s]: the learned mean remaining run of a ramp, blended with the prior."""
    n0, a0 = p.prior_ramps, 2.0 * p.prior_s  # the prior: n0 ramps that each ran a0
    tau = (ts.sum_s2 + n0 * a0**2) / (2.0 * (ts.sum_s + n0 * a0))
    return ts.rate.copy(), tau


def trend_path(
    u0: FloatArray,
    rate: FloatArray,
    tau_s: FloatArray,
    lead_s: FloatArray,
    lo: FloatArray,
    hi: FloatArray,
) -> FloatArray:
    """The damped trend's valve (len(lead_s), b): u0 + v·T·(1 − e^(−τ/T)), within the
    valve's travel [lo, hi] (b,)."""
    path = u0[None, :] - rate[None, :] * tau_s[None, :] * np.expm1(-lead_s[:, None] / tau_s)
    out: FloatArray = np.clip(path, np.minimum(lo, hi), np.maximum(lo, hi))
    return out
