"""Calibration: a boiler's model coefficients fitted to a recorded voyage (docs/calibrate.md).

The voyage comes in as raw samples (``grid``): they are put on a grid of ``dt_s`` bins,
the valve positions as the model's inputs (each valve's readings joined by straight
lines and averaged over the bin; the governed valves then smoothed, ``smoothed``),
pressure and the two level transmitters as the measured outputs (their bin means), all
in model units. The scatter of the samples within their bins gives each output's
measurement noise.

The fit minimises the prediction errors of a steady-state Kalman predictor of the
model (its innovations, whitened, plus the log-determinant of their covariance: the
Gaussian likelihood), with the process noise of each state and its correlation with
the measurement noise as parameters of their own:

    z[k+1] = Ad·z[k] + Bd·u[k] + w[k]           exact step of eqs. (1)-(2), z = x − J·u
    y[k]   = (I + Ad)/2·z[k] + (Bd/2 + J)·u[k] + o + v'[k]     the state's bin mean
    e[k]   = y[k] − ŷ[k|k−1]                      o: the pressure transmitter's offset

so a model that drifts from the boiler is pulled back by each reading and never
dominates the fit (what an open-loop run over a voyage does), and the disturbances a
voyage has (a governor's moves between two logged readings) are a noise the fit knows.
Every boiler is fitted at once: one Levenberg–Marquardt iteration takes one Jacobian of
the whole batch by forward differences, every perturbed coefficient set of every boiler
a lane of one compiled predictor run (``innovations``), then solves each boiler's own
damped Gauss–Newton step.

The 95 % intervals are ``1.96·sqrt(diag(cov))`` with cov the sandwich
``(JᵀJ)⁻¹·(Σ_w J_wᵀ·r_w·r_wᵀ·J_w)·(JᵀJ)⁻¹`` over blocks of 60 s (``(JᵀJ)⁻¹·s²`` when the
innovations are white). A coefficient whose interval is wider than ``tolerance`` of its
nominal value is *undetermined*: it is held at its nominal value and the others are
fitted again; the report names it, the coefficient its Jacobian column is most like,
and what excitation would determine it. The seed model's predictor; bell_astrom's
(twin_core.model.calibrate_bell) shares ``bin_means`` and ``fit_rounds``.
``prediction_error`` measures a parameter set's forecast error ``horizon_s`` ahead, from
each window's measured start.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, replace
from typing import Final, Protocol

import numba
import numpy as np

from twin_core.model import discretize
from twin_core.model.models import Model
from twin_core.model.rating import SIGNALS, VARIABLE, Rating, to_model
from twin_core.model.terms import FloatArray, descriptor

OUTPUTS: Final = ("drum_pressure", "level")
"""The measured outputs the fit predicts (level: the mean of both transmitters)."""
OFFSET: Final = "drum_pressure_offset"
"""The sensor offset fitted with the coefficients [bar]: measured = true + offset."""
_OFFSET_SCALE: Final = 0.01  # the offset's unit in the fit, in φK (16 bar → 0.16 bar)
_FD_STEP: Final = 1e-6  # finite-difference step, in the fit's scaled units
Z95: Final = 1.959963984540054
Z99: Final = 2.5758293035489004
FAST_VALVE_HZ: Final = 5.0
"""A governed valve logged at least this often is not smoothed (``smoothed``)."""

EXCITATION: Final[Mapping[str, str]] = {
    # what moves each term of eqs. (1)-(2) independently of the others (model.md)
    "ta1": "pressure transients: changes of fuel or load faster than Ta1/k",
    "k": "pressure transients: changes of fuel or load faster than Ta1/k",
    "a1": "feed-water moves apart from the load (a level set-point step)",
    "a2": "load changes: steam-valve moves held for minutes, at several loads",
    "a3": "fast steam-valve moves (steps within seconds)",
    "ta2": "feed-water moves (a level set-point step)",
    "b1": "pressure changes at steady feed (a pressure set-point step)",
    "b2": "fast pressure changes (a steam-valve step: the swell)",
    "b3": "load changes: steam-valve moves held for minutes, at several loads",
    "b4": "fast steam-valve moves (steps within seconds)",
    OFFSET: "steady running at several loads (an offset then differs from k·φK)",
}


_GRIDDED: Final = ("drum_pressure", "level_a", "level_b", "fuel_valve", "feed_valve", "steam_valve")


class CalibrationError(ValueError):
    """A voyage that cannot be fitted at all; the message says why."""


@dataclass(frozen=True)
class Voyage:
    """A recorded voyage on a grid: bin k is ``[t0_s + k·dt_s, t0_s + (k+1)·dt_s)``."""

    boilers: tuple[str, ...]
    t0_s: float
    dt_s: float
    u: FloatArray  # (b, T, m) the model's inputs, mean over each bin (NaN: no reading)
    y: FloatArray  # (b, T, 2) phi_k and phi_y, mean over each bin (NaN: no reading)
    samples: FloatArray  # (b, len(SIGNALS)) usable samples per signal
    noise: FloatArray  # (b, 2) variance of a bin mean of each output, from the scatter
    # of the samples within their bins (the instruments' noise and quantization)

    @property
    def bins(self) -> int:
        return int(self.u.shape[1])


def grid(
    model: Model,
    rating: Rating,
    boilers: Sequence[str],
    boiler: np.ndarray,
    signal: np.ndarray,
    t_s: FloatArray,
    value: FloatArray,
    dt_s: float = 1.0,
) -> Voyage:
    """Raw samples (``boiler`` index into ``boilers``, ``signal`` index into SIGNALS,
    time [sensor s], value in the signal's unit, NaN where bad) as bin means."""
    _check_model(model)
    return bin_means(model, rating, boilers, boiler, signal, t_s, value, dt_s)


def bin_means(
    model: Model,
    rating: Rating,
    boilers: Sequence[str],
    boiler: np.ndarray,
    signal: np.ndarray,
    t_s: FloatArray,
    value: FloatArray,
    dt_s: float = 1.0,
) -> Voyage:
    """``grid`` for any model of ``VARIABLE``: ``y`` is the pressure and the level in the
    model's units (bell_astrom: x1 [kg/cm²] and y3 [m]; twin_core.model.calibrate_bell)."""
    if not (np.isfinite(dt_s) and dt_s > 0):
        raise CalibrationError(f"dt_s must be a positive number, got {dt_s}")
    ok = np.isfinite(value) & np.isfinite(t_s)
    boiler, signal, t_s, value = boiler[ok], signal[ok], t_s[ok], value[ok]
    b = len(boilers)
    if t_s.size == 0:
        raise CalibrationError("no usable samples")
    t0 = float(np.floor(t_s.min() / dt_s) * dt_s)
    bins = int((t_s.max() - t0) // dt_s) + 1
    k = ((t_s - t0) // dt_s).astype(np.int64)
    model_value = np.full_like(value, np.nan)
    for j, name in enumerate(SIGNALS):
        if name in _GRIDDED:  # steam flow is no input or output of the fit
            sel = signal == j
            model_value[sel] = to_model(model, rating, name, value[sel])
    counts = np.zeros((b, len(SIGNALS)))
    np.add.at(counts, (boiler, signal), 1.0)

    def mean_of(names: Sequence[str]) -> FloatArray:
        return _bin_stats(names, signal, boiler, k, model_value, b, bins)[0]

    def noise_of(names: Sequence[str]) -> FloatArray:
        _mean, sq, n = _bin_stats(names, signal, boiler, k, model_value, b, bins)
        with np.errstate(invalid="ignore", divide="ignore"):
            pooled = sq.sum(axis=1) / np.maximum(n - 1, 0).sum(axis=1)
            per_bin = n.sum(axis=1) / np.maximum((n > 0).sum(axis=1), 1)
            out: FloatArray = pooled / np.maximum(per_bin, 1.0)
        return np.where(np.isfinite(out) & (out > 0), out, np.nan)

    u = np.stack(
        [_interpolated_means(_valve_signal(model, name), signal, boiler, k, t_s, model_value,
                             b, bins, t0, dt_s)
         for name in model.inputs],
        axis=-1,
    )  # fmt: skip
    y = np.stack([mean_of(["drum_pressure"]), mean_of(["level_a", "level_b"])], axis=-1)
    noise = np.stack([noise_of(["drum_pressure"]), noise_of(["level_a", "level_b"])], axis=-1)
    return Voyage(tuple(boilers), t0, dt_s, u, y, counts, noise)


def _valve_signal(model: Model, name: str) -> int:
    """The index in SIGNALS of the valve that measures the model's input ``name``."""
    measures = VARIABLE[model.name]
    return next(i for i, s in enumerate(SIGNALS) if s.endswith("_valve") and measures[s] == name)


def _interpolated_means(
    j: int,
    signal: np.ndarray,
    boiler: np.ndarray,
    k: np.ndarray,
    t_s: FloatArray,
    value: FloatArray,
    b: int,
    bins: int,
    t0_s: float,
    dt_s: float,
    sub: int = 10,
) -> FloatArray:
    """Per boiler and bin (b, T): the mean over the bin of signal j's samples joined by
    straight lines (a valve read at 2 Hz moves between its readings; a plain mean of the
    readings in a bin would date a ramp up to half a reading's period early). NaN in a
    bin without a reading."""
    out = np.full((b, bins), np.nan)
    at = (np.arange(bins * sub) + 0.5) * (dt_s / sub) + t0_s
    for i in range(b):
        sel = (signal == j) & (boiler == i)
        if not sel.any():
            continue
        order = np.argsort(t_s[sel], kind="stable")
        mean = np.interp(at, t_s[sel][order], value[sel][order]).reshape(bins, sub).mean(axis=1)
        seen = np.bincount(k[sel], minlength=bins) > 0
        out[i] = np.where(seen, mean, np.nan)
    return out


def _bin_stats(
    names: Sequence[str],
    signal: np.ndarray,
    boiler: np.ndarray,
    k: np.ndarray,
    value: FloatArray,
    b: int,
    bins: int,
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Per boiler and bin (b, T): the mean of the named signals' samples, the sum of
    their squared deviations from it, and their count."""
    sel = np.isin(signal, [SIGNALS.index(n) for n in names])
    at = boiler[sel] * bins + k[sel]
    n = np.bincount(at, minlength=b * bins).astype(float)
    total = np.bincount(at, value[sel], minlength=b * bins)
    with np.errstate(invalid="ignore", divide="ignore"):
        mean = total / n
    sq = np.bincount(at, (value[sel] - mean[at]) ** 2, minlength=b * bins)
    f64 = np.float64
    return (
        np.asarray(mean, f64).reshape(b, bins),
        np.asarray(sq, f64).reshape(b, bins),
        np.asarray(n, f64).reshape(b, bins),
    )


GAP_S: Final = 10.0
"""A stretch this long or longer without a reading of pressure or level is a gap."""


def gaps(voyage: Voyage, min_s: float = GAP_S) -> list[list[tuple[float, float]]]:
    """Per boiler, the stretches of at least ``min_s`` with no reading of either output
    (sensor seconds, start and end): the voyage the fit bridges on the model alone, which
    a twin that fell behind or a link that dropped leaves (a hole in the store)."""
    empty = np.logical_not(np.isfinite(voyage.y).any(axis=2)).astype(np.int8)  # (b, T)
    edges = np.diff(np.pad(empty, ((0, 0), (1, 1))), axis=1)  # +1 a gap starts, −1 ends
    (rows, starts), (_, ends) = np.nonzero(edges == 1), np.nonzero(edges == -1)
    long = (ends - starts) * voyage.dt_s >= min_s  # the k-th start and end: one gap
    out: list[list[tuple[float, float]]] = [[] for _ in range(empty.shape[0])]
    for row, a, e in zip(rows[long], starts[long], ends[long], strict=True):
        out[row].append((voyage.t0_s + a * voyage.dt_s, voyage.t0_s + e * voyage.dt_s))
    return out


def _check_model(model: Model) -> None:
    if model.name != "seed":
        raise CalibrationError(
            f"calibration of model {model.name!r} is not supported by the linear predictor; "
            "supported: seed (bell_astrom: twin_core.model.calibrate_bell)"
        )


def smoothed(voyage: Voyage, model: Model, width_s: float) -> Voyage:
    """The voyage with each governed valve (``model.default_measured``) replaced by its
    centred moving mean over ``width_s``.

    A governor moves its valve every control step (10 Hz aboard), much of it in answer
    to the noise of what it measures, and a logger sees 2 of those 10 positions a
    second: the bins' valve means carry a large error of their own, which biases a fit
    towards no effect of the valve at all (errors in variables). The model integrates
    its inputs (the level is an integrator, the pressure a lag of Ta1/k), so a centred
    mean over a few seconds leaves its prediction all but unchanged and cuts that error
    by the square root of the samples averaged. A valve logged at ``FAST_VALVE_HZ`` or
    faster (its governor's rate) is left as it is: there the mean costs more than it
    gains (10 Hz valves, 10 boilers of seed 9501: a3 off by 6.3 % smoothed, 1.1 % not;
    Ta1 2.7 % and 0.9 %), since the fuel governor's answer to a steam-valve move is
    smeared to before the move.
    """
    half = round(width_s / voyage.dt_s / 2)
    if half < 1:
        return voyage
    u = voyage.u.copy()
    kernel = np.ones(2 * half + 1)
    rate = voyage.samples / max(voyage.bins * voyage.dt_s, voyage.dt_s)  # (b, signals) Hz
    for j, name in enumerate(model.inputs):
        if name not in model.default_measured:
            continue
        if np.median(rate[:, _valve_signal(model, name)]) >= FAST_VALVE_HZ:
            continue  # logged at the governor's rate: nothing to smooth away
        col = voyage.u[:, :, j]
        ok = np.isfinite(col)
        total = np.apply_along_axis(np.convolve, 1, np.where(ok, col, 0.0), kernel, "same")
        n = np.apply_along_axis(np.convolve, 1, ok.astype(float), kernel, "same")
        with np.errstate(invalid="ignore", divide="ignore"):
            slow = total / n
            u[:, :, j] = np.where(ok, slow + SHRINK * (col - slow), np.nan)
    return replace(voyage, u=u)


# -- windows -----------------------------------------------------------------------------


@dataclass(frozen=True)
class Windows:
    """The voyage cut into windows of ``h`` bins, per boiler (b, W, h, ·); a window with a
    missing bin is left out (``keep`` False, its values zero)."""

    u: FloatArray  # (b, W, h, m)
    y: FloatArray  # (b, W, h, 2)
    keep: np.ndarray  # (b, W) bool

    @property
    def h(self) -> int:
        return int(self.u.shape[2])


def windows(voyage: Voyage, horizon_s: float) -> Windows:
    """Non-overlapping windows of ``horizon_s``; each kept if every bin has every value."""
    h = round(horizon_s / voyage.dt_s)
    if h < 2:
        raise CalibrationError(f"horizon {horizon_s} s is under two bins of {voyage.dt_s} s")
    w = voyage.bins // h
    if w < 1:
        raise CalibrationError(
            f"the voyage ({voyage.bins * voyage.dt_s:g} s) is shorter than one window "
            f"({horizon_s:g} s)"
        )
    b = len(voyage.boilers)
    u = voyage.u[:, : w * h].reshape(b, w, h, -1)
    y = voyage.y[:, : w * h].reshape(b, w, h, -1)
    keep: np.ndarray = np.asarray(np.isfinite(u).all(axis=(2, 3)) & np.isfinite(y).all(axis=(2, 3)))
    return Windows(
        np.where(keep[:, :, None, None], u, 0.0),
        np.where(keep[:, :, None, None], y, 0.0),
        keep,
    )


# -- the batch simulation of every window ------------------------------------------------


@dataclass(frozen=True)
class Responses:
    """Each window's prediction, apart from its initial state (b, q: coefficient sets):
    ``x̄[k] = G[k]·z0 + forced[k]``."""

    G: FloatArray  # (b, q, h, n, n)
    forced: FloatArray  # (b, q, W, h, n)


def responses(model: Model, params: Mapping[str, FloatArray], u: FloatArray, dt_s: float
              ) -> Responses:  # fmt: skip
    """Every window of every boiler under ``q`` coefficient sets each (params (b, q)),
    all along one batch axis; ``u`` (b, W, h, m)."""
    b, q = next(iter(params.values())).shape
    flat = {k: np.asarray(v, dtype=np.float64).reshape(b * q) for k, v in params.items()}
    d = discretize.discretize(discretize.to_z_form(descriptor(model.definition, flat, b * q)), dt_s)
    n = d.Ad.shape[-1]
    Ad = d.Ad.reshape(b, q, n, n)
    Bd = d.Bd.reshape(b, q, n, -1)
    J = d.J.reshape(b, q, n, -1)
    _, w, h, _ = u.shape
    bu = np.einsum("bqij,bwkj->bqwki", Bd, u)  # Bd·u[k] of every bin
    z = np.zeros((b, q, w, h + 1, n))
    for k in range(h):
        z[:, :, :, k + 1] = np.einsum("bqij,bqwj->bqwi", Ad, z[:, :, :, k]) + bu[:, :, :, k]
    forced = 0.5 * (z[:, :, :, :-1] + z[:, :, :, 1:]) + np.einsum("bqij,bwkj->bqwki", J, u)
    phi = np.empty((b, q, h + 1, n, n))
    phi[:, :, 0] = np.eye(n)
    for k in range(h):
        phi[:, :, k + 1] = np.einsum("bqij,bqjl->bqil", Ad, phi[:, :, k])
    G = 0.5 * (phi[:, :, :-1] + phi[:, :, 1:])
    return Responses(G, forced)


# -- the filter's innovations ------------------------------------------------------------


@dataclass(frozen=True)
class Filter:
    """The steady-state predictor of every lane (boiler × coefficient set), (L, …)."""

    Ad: FloatArray  # (L, n, n)
    Bd: FloatArray  # (L, n, m)
    H: FloatArray  # (L, p, n): the bin mean from the state at the bin's start
    D: FloatArray  # (L, p, m)
    K: FloatArray  # (L, n, p)
    S: FloatArray  # (L, p, p) covariance of the innovations
    R: FloatArray  # (L, p, p) of the measurement noise alone


RICCATI_STEPS: Final = 200
SHRINK = 0.0


def predictor(
    model: Model,
    params: Mapping[str, FloatArray],
    q: FloatArray,
    r: FloatArray,
    dt_s: float,
    rho: FloatArray | None = None,
) -> Filter:
    """The Kalman predictor of every lane (params (L,), process noise variances q (L, n)
    per bin on z, measurement variances r (L, p) of the bin means).

        z[k+1] = Ad·z[k] + Bd·u[k] + w[k]                 w ~ N(0, Q)
        y[k]   = H·z[k] + D·u[k] + v'[k],  H = (I + Ad)/2, D = Bd/2 + J
        v'[k]  = w[k]/2 + v[k]                             (the bin mean sees half of w)

    so ``cov(v') = R + Q/4`` and ``cov(w, v') = Q/2``; the gain from the Riccati
    recursion run to its steady state (a fixed number of steps, so that it is a smooth
    function of the coefficients)."""
    lanes = next(iter(params.values())).shape[0]
    d = _discretized(discretize.to_z_form(descriptor(model.definition, params, lanes)), dt_s)
    n = d.Ad.shape[-1]
    if n != 2:
        raise CalibrationError(f"the predictor is written for two states, not {n}")
    eye = np.eye(n)
    H = 0.5 * (eye + d.Ad)
    D = 0.5 * d.Bd + d.J
    Q = q[:, :, None] * eye
    R = r[:, :, None] * eye
    Rm = R + 0.25 * Q
    N = 0.5 * Q
    if rho is not None:  # a governor's answer to its own measurement's noise
        N = N + (rho * np.sqrt(q * r))[:, :, None] * eye
    K = np.empty((lanes, n, n))
    S = np.empty((lanes, n, n))
    riccati(d.Ad, H, Q, Rm, N, RICCATI_STEPS, K, S)
    return Filter(d.Ad, d.Bd, H, D, K, S, R)


def _discretized(c: discretize.ContinuousZ, dt_s: float) -> discretize.DiscreteZ:
    """``discretize.discretize`` (the zero-order hold's augmented exponential) for every
    lane by ``expm_taylor``: scipy's expm over thousands of 5 × 5 lanes took 74 of 130 s
    of a fit (cProfile, 4 boilers of 1 h)."""
    b, n, m = c.B.shape
    M = np.zeros((b, n + m, n + m))
    M[:, :n, :n] = c.A * dt_s
    M[:, :n, n:] = c.B * dt_s
    Phi = np.empty_like(M)
    expm_taylor(M, Phi)
    return discretize.DiscreteZ(Phi[:, :n, :n].copy(), Phi[:, :n, n:].copy(), c.J, dt_s)


@numba.njit(cache=True, nogil=True, parallel=True)
def expm_taylor(M: FloatArray, out: FloatArray) -> None:
    """``out[i] = expm(M[i])`` for small matrices: scaled by 2^s to a norm under 1/2, the
    Taylor series to 18 terms (a remainder under 1e-18 of the norm's 19th power / 19!),
    squared back s times."""
    L, k, _ = M.shape
    for i in numba.prange(L):
        norm = 0.0
        for r in range(k):
            row = 0.0
            for c in range(k):
                row += abs(M[i, r, c])
            norm = max(norm, row)
        s = 0
        while norm > 0.5:
            norm *= 0.5
            s += 1
        a = M[i] / (2.0**s)
        term = np.eye(k)
        total = np.eye(k)
        for j in range(1, 19):
            term = term @ a / j
            total += term
        for _ in range(s):
            total = total @ total
        out[i] = total


@numba.njit(cache=True, nogil=True, parallel=True)
def riccati(
    A: FloatArray,  # (L, 2, 2)
    H: FloatArray,  # (L, 2, 2)
    Q: FloatArray,  # (L, 2, 2)
    R: FloatArray,  # (L, 2, 2) of the measurement noise (with its share of w)
    N: FloatArray,  # (L, 2, 2) cov(w, v')
    steps: int,
    K: FloatArray,  # (L, 2, 2) out: the predictor's gain
    S: FloatArray,  # (L, 2, 2) out: the innovations' covariance
) -> None:
    """The steady-state predictor of each lane by ``steps`` of the Riccati recursion,
    two states and two outputs, written out:
    S = H·P·Hᵀ + R, K = (A·P·Hᵀ + N)·S⁻¹, P ← A·P·Aᵀ + Q − K·S·Kᵀ."""
    L = A.shape[0]
    for i in numba.prange(L):
        P = np.empty((2, 2))
        HP = np.empty((2, 2))  # H·P
        AP = np.empty((2, 2))  # A·P
        s = np.empty((2, 2))
        g = np.empty((2, 2))  # A·P·Hᵀ + N
        k = np.empty((2, 2))
        a, h = A[i], H[i]
        for r in range(2):
            for c in range(2):
                P[r, c] = 100.0 * Q[i, r, c] + (1.0 if r == c else 0.0)
        for _ in range(steps + 1):
            for r in range(2):
                for c in range(2):
                    HP[r, c] = h[r, 0] * P[0, c] + h[r, 1] * P[1, c]
                    AP[r, c] = a[r, 0] * P[0, c] + a[r, 1] * P[1, c]
            for r in range(2):
                for c in range(2):
                    s[r, c] = HP[r, 0] * h[c, 0] + HP[r, 1] * h[c, 1] + R[i, r, c]
                    g[r, c] = AP[r, 0] * h[c, 0] + AP[r, 1] * h[c, 1] + N[i, r, c]
            det = s[0, 0] * s[1, 1] - s[0, 1] * s[1, 0]
            for r in range(2):
                k[r, 0] = (g[r, 0] * s[1, 1] - g[r, 1] * s[1, 0]) / det
                k[r, 1] = (g[r, 1] * s[0, 0] - g[r, 0] * s[0, 1]) / det
            # P ← A·P·Aᵀ + Q − K·gᵀ  (K·S·Kᵀ = K·gᵀ)
            for r in range(2):
                for c in range(r, 2):
                    v = AP[r, 0] * a[c, 0] + AP[r, 1] * a[c, 1] + Q[i, r, c]
                    v -= k[r, 0] * g[c, 0] + k[r, 1] * g[c, 1]
                    P[r, c] = v
                    P[c, r] = v
        K[i] = k
        S[i] = s


@numba.njit(cache=True, nogil=True, parallel=True)
def innovations(
    Ad: FloatArray,  # (L, n, n)
    Bd: FloatArray,  # (L, n, m)
    H: FloatArray,  # (L, p, n)
    D: FloatArray,  # (L, p, m)
    K: FloatArray,  # (L, n, p)
    offset: FloatArray,  # (L, p)
    lane_boiler: np.ndarray,  # (L,) int: the boiler of each lane
    u: FloatArray,  # (b, T, m), no NaN
    y: FloatArray,  # (b, T, p), NaN: no reading
    e: FloatArray,  # (L, T, p) out: the innovations, 0 where no reading
) -> None:
    """Each lane's predictor run over its boiler's voyage, from the state of its first
    bin with a reading: ``e = y − H·ẑ − D·u − o``, ``ẑ ← Ad·ẑ + Bd·u + K·e``."""
    L, n, _ = Ad.shape
    m = Bd.shape[2]
    p = H.shape[1]
    T = u.shape[1]
    for i in numba.prange(L):
        bi = lane_boiler[i]
        z = np.zeros(n)
        znew = np.zeros(n)
        ek = np.zeros(p)
        rhs = np.zeros(p)
        started = False
        for k in range(T):
            ok = True
            for o in range(p):
                if not np.isfinite(y[bi, k, o]):
                    ok = False
            if not started:
                if not ok:
                    for o in range(p):
                        e[i, k, o] = 0.0
                    continue
                for o in range(p):
                    rhs[o] = y[bi, k, o] - offset[i, o]
                    for j in range(m):
                        rhs[o] -= D[i, o, j] * u[bi, k, j]
                z[:] = np.linalg.solve(np.ascontiguousarray(H[i]), rhs)
                started = True
            for o in range(p):
                ek[o] = 0.0
                if ok:
                    pred = offset[i, o]
                    for c in range(n):
                        pred += H[i, o, c] * z[c]
                    for j in range(m):
                        pred += D[i, o, j] * u[bi, k, j]
                    ek[o] = y[bi, k, o] - pred
            for r in range(n):
                acc = 0.0
                for c in range(n):
                    acc += Ad[i, r, c] * z[c]
                for j in range(m):
                    acc += Bd[i, r, j] * u[bi, k, j]
                for o in range(p):
                    acc += K[i, r, o] * ek[o]
                znew[r] = acc
            for r in range(n):
                z[r] = znew[r]
            for o in range(p):
                e[i, k, o] = ek[o]


# -- the fit -----------------------------------------------------------------------------


@dataclass(frozen=True)
class Estimate:
    """One fitted quantity: value, 95 % half-width, whether the voyage determines it."""

    name: str
    unit: str
    nominal: float
    value: float
    half_width: float  # 95 %; inf where undetermined
    determined: bool
    correlated_with: str = ""  # the other estimate it is most correlated with
    correlation: float = 0.0
    excitation: str = ""  # what would determine it (where undetermined)
    halves: tuple[float, float] | None = None  # fitted on each half of the voyage
    # (linearised about the whole voyage's fit; None in a flat direction)


@dataclass(frozen=True)
class BoilerFit:
    """One boiler's result: every coefficient and the offset, the fit's residuals."""

    boiler: str
    estimates: tuple[Estimate, ...]
    rms: Mapping[str, float]  # of the whitened innovations per output (1: as the model says)
    process_noise: Mapping[str, float]  # per state, std per bin (model units)
    bins: int  # with a reading, used
    singular_values: tuple[float, ...]  # of the column-normalised Jacobian, descending

    @property
    def params(self) -> dict[str, float]:
        """The determined coefficients (overrides of the nominal set)."""
        return {e.name: e.value for e in self.estimates if e.determined and e.name != OFFSET}

    @property
    def undetermined(self) -> list[str]:
        return [e.name for e in self.estimates if not e.determined]

    def estimate(self, name: str) -> Estimate:
        return next(e for e in self.estimates if e.name == name)


@dataclass(frozen=True)
class Options:
    tolerance: float = 0.05
    """Determined: a 95 % interval within ± this fraction of the nominal value."""
    offset_tolerance: float = 0.005
    """The offset determined: a 95 % interval within ± this fraction of the nominal
    pressure (0.08 bar at 16 bar)."""
    smooth_s: float = 5.0
    """Width of the centred moving mean taken of the valves a governor sets (``smoothed``)."""
    burn_s: float = 30.0
    """Innovations left out after the filter's start (its initial transient)."""
    chunk: int = 16
    """Boilers run at a time (memory: about chunk·(P+1)·bins·16 bytes)."""
    max_iter: int = 30
    block_s: float = 60.0
    """Blocks of the innovations taken as independent of each other in the intervals."""
    hold: tuple[str, ...] = ()
    """Coefficients held at their nominal values (not fitted, reported undetermined)."""
    prior: float = 0.05
    """How far a held coefficient may be off its nominal value (std, as a fraction of
    it): its share in the free ones' intervals (``_held_spread``)."""


@dataclass(frozen=True)
class Calibration:
    model: str
    dt_s: float
    options: Options
    fits: tuple[BoilerFit, ...] = field(default_factory=tuple)


NOISE: Final = ("q_pressure", "q_level", "rho_pressure", "rho_level")
"""The process noise of each state (log of its std over that of the bin mean's noise)."""


class Residuals(Protocol):
    """What the solver fits: a model's whitened residuals (b, R) at theta (b, P), and their
    Jacobian (b, R, P) if asked; the last row is the log-determinant's."""

    log: list[str]

    def residuals(
        self, theta: FloatArray, jacobian: bool
    ) -> tuple[FloatArray, FloatArray | None]: ...


@dataclass
class _Problem:
    model: Model
    names: tuple[str, ...]  # coefficients, the offset, the process noises
    scale: FloatArray  # (P,) the fit's units: coefficients as multiples of nominal
    u: FloatArray  # (b, T, m)
    y: FloatArray  # (b, T, 2)
    r: FloatArray  # (b, 2) measurement variances of the bin means
    mask: FloatArray  # (b, T) 1 where a bin's innovation counts
    dt_s: float
    chunk: int
    log: list[str] = field(default_factory=list)

    @property
    def p(self) -> int:
        return len(self.names)

    def residuals(self, theta: FloatArray, jacobian: bool) -> tuple[FloatArray, FloatArray | None]:
        """Whitened innovations and the log-det row (b, R) at theta (b, P) and, if asked,
        the Jacobian (b, R, P) by forward differences, every set along one batch axis."""
        with np.errstate(all="ignore"):
            return self._residuals(theta, jacobian)

    def _residuals(self, theta: FloatArray, jacobian: bool) -> tuple[FloatArray, FloatArray | None]:
        b = theta.shape[0]
        sets = theta[:, None, :]
        if jacobian:
            sets = np.repeat(sets, self.p + 1, axis=1)
            sets[:, 1:] += _FD_STEP * np.eye(self.p)[None]
        out_r, out_j = [], []
        nc = len(self.names) - len(NOISE) - 1
        for lo in range(0, b, self.chunk):
            sl = slice(lo, lo + self.chunk)
            th = sets[sl]
            cb, q, _ = th.shape
            lanes = th.reshape(cb * q, -1)
            coef = {n: lanes[:, i] * self.scale[i] for i, n in enumerate(self.names[:nc])}
            r = np.repeat(self.r[sl], q, axis=0)
            qv = r * np.exp(2.0 * lanes[:, nc + 1 : nc + 3])
            rho = np.tanh(lanes[:, nc + 3 : nc + 5])
            f = predictor(self.model, coef, qv, r, self.dt_s, rho)
            offset = np.zeros((cb * q, 2))
            offset[:, 0] = lanes[:, nc] * _OFFSET_SCALE
            e = np.empty((cb * q, self.u.shape[1], 2))
            # a trial set too far gives no filter: run it on a harmless one, rejected below
            bad: np.ndarray = ~np.asarray(
                np.isfinite(f.H).all(axis=(1, 2)) & np.isfinite(f.K).all(axis=(1, 2))
            )
            if bad.any():
                f = replace(f, H=np.where(bad[:, None, None], np.eye(2), f.H),
                            K=np.where(bad[:, None, None], 0.0, f.K))  # fmt: skip
            lane_boiler = np.repeat(np.arange(cb), q)
            innovations(
                f.Ad, f.Bd, f.H, f.D, f.K, offset, lane_boiler,
                self.u[sl], self.y[sl], e,
            )  # fmt: skip
            # whitened by S = L·Lᵀ: r = L⁻¹·e; a set that gives no valid filter (a trial
            # step too far) gives NaN, which the solver rejects
            det = np.linalg.det(f.S)
            valid = ~bad & np.isfinite(f.S).all(axis=(1, 2)) & (f.S[:, 0, 0] > 0) & (det > 0)
            S = np.where(valid[:, None, None], f.S, np.eye(2))
            Lc = np.linalg.cholesky(S)
            w = np.empty_like(e)  # L⁻¹·e by forward substitution, L lower 2 × 2
            w[..., 0] = e[..., 0] / Lc[:, None, 0, 0]
            w[..., 1] = (e[..., 1] - Lc[:, None, 1, 0] * w[..., 0]) / Lc[:, None, 1, 1]
            w *= np.repeat(self.mask[sl], q, axis=0)[..., None]
            count = np.repeat(self.mask[sl].sum(axis=1), q)
            logdet = np.log(np.linalg.det(S) / np.linalg.det(f.R))
            row = np.sqrt(count * np.maximum(logdet, 0.0))
            res = np.concatenate([w.reshape(cb * q, -1), row[:, None]], axis=1)
            res[~(valid & np.isfinite(res).all(axis=1))] = np.nan
            res = res.reshape(cb, q, -1)
            out_r.append(res[:, 0])
            if jacobian:
                out_j.append(np.swapaxes((res[:, 1:] - res[:, :1]) / _FD_STEP, 1, 2))
        return np.concatenate(out_r), (np.concatenate(out_j) if jacobian else None)


def _solve(prob: Residuals, theta0: FloatArray, free: np.ndarray, max_iter: int) -> FloatArray:
    """Levenberg–Marquardt over every boiler at once: each iteration one Jacobian of the
    whole batch (every boiler's perturbed sets along one axis), then per boiler its own
    damped Gauss–Newton step, accepted where it lowers that boiler's cost, with that
    boiler's own damping. Boilers do not share a trust region, so one that fits badly
    does not slow the others (scipy's least_squares over the block-diagonal problem
    did: one region for all)."""
    theta = theta0.copy()
    b, p = theta.shape
    lam = np.full(b, 1e-3)
    done = ~free.any(axis=1)
    r, _ = prob.residuals(theta, jacobian=False)
    cost = 0.5 * (r**2).sum(axis=1)
    fixed = ~free
    iterations = 0
    for _ in range(max_iter):
        iterations += 1
        _, j = prob.residuals(theta, jacobian=True)
        assert j is not None
        j = j * free[:, None, :]
        jt = np.swapaxes(j, 1, 2)
        A = jt @ j  # batched BLAS, not einsum: J is (b, 2·bins, P)
        g = (jt @ r[..., None])[..., 0]
        diag = np.einsum("bpp->bp", A).copy()
        diag = np.where(fixed | (diag <= 0), 1.0, diag)
        M = A + (lam[:, None] * diag)[:, :, None] * np.eye(p)
        M[fixed] = 0.0
        M += np.einsum("bp,pq->bpq", fixed.astype(float), np.eye(p))
        g[fixed] = 0.0
        step = -_solve_each(M, g)
        step[done] = 0.0
        trial = theta + step
        r_new, _ = prob.residuals(trial, jacobian=False)
        with np.errstate(all="ignore"):
            cost_new = 0.5 * (r_new**2).sum(axis=1)
        better = (cost_new < cost) & ~done
        # converged: a step that gains under 0.01 of a χ² unit
        small = (cost - cost_new) <= np.maximum(1e-2, 1e-9 * cost)
        theta[better] = trial[better]
        r[better] = r_new[better]
        done |= better & small
        done |= ~better & (lam > 1e6)
        cost = np.where(better, cost_new, cost)
        lam = np.where(better, lam / 3.0, lam * 4.0)
        if done.all():
            break
    prob.log.append(
        f"LM: {iterations} iterations, {int(done.sum())}/{b} converged, cost {cost.sum():.6g}"
    )
    return theta


def _solve_each(M: FloatArray, g: FloatArray) -> FloatArray:
    """``M⁻¹·g`` per boiler (b, P); a boiler whose M is singular or not finite (a trial
    set that gave no valid filter) gets no step."""
    ok = np.isfinite(M).all(axis=(1, 2)) & np.isfinite(g).all(axis=1)
    out = np.zeros_like(g)
    for i in np.flatnonzero(ok):
        try:
            out[i] = np.linalg.solve(M[i], g[i])
        except np.linalg.LinAlgError:
            out[i] = np.linalg.lstsq(M[i], g[i], rcond=None)[0]
    return out


def _held_spread(A: FloatArray, free: np.ndarray, prior: FloatArray) -> FloatArray:
    """What the held quantities' own uncertainty adds to the free ones' covariance (P, P),
    one boiler, ``A = JᵀJ``.

    A coefficient held at its nominal value is not the boiler's: it is off by about
    ``prior`` (as a fraction of nominal; the boilers' spread about the model), and the
    free ones whose columns of J are like its own take up its error (a1 held, a2 and k
    absorb a1's share of the pressure's balance). Linearised: the free ones move by
    ``−(J_fᵀJ_f)⁻¹·J_fᵀ·J_h·δ_h``, so their covariance gains ``M·diag(prior²)·Mᵀ``,
    ``M = (J_fᵀJ_f)⁻¹·J_fᵀ·J_h``."""
    p = A.shape[0]
    out = np.zeros((p, p))
    h = ~free & (prior > 0)
    if not free.any() or not h.any():
        return out
    m = np.linalg.pinv(A[np.ix_(free, free)], rcond=1e-12, hermitian=True) @ A[np.ix_(free, h)]
    out[np.ix_(free, free)] = (m * prior[h] ** 2) @ m.T
    return out


def _narrowed(
    A: FloatArray,
    G: FloatArray,
    free: np.ndarray,
    judged: np.ndarray,
    limit: FloatArray,
    prior: FloatArray,
) -> tuple[np.ndarray, FloatArray]:
    """Per boiler, the free quantities the voyage determines and their covariance (b, P, P):
    the widest (its 95 % half-width over its limit) is held, and the others' intervals,
    with its uncertainty now in them (``_held_spread``), judged again, until every one
    left is within its limit. One at a time, since holding one widens those like it (k
    held, a2 takes up its error): holding every wide one at once held k and a2 together
    where a2 alone was determined. Linearised about the fit with every one free (``A``,
    ``G``: ``_scores``); no run of the predictor."""
    b, p, _ = A.shape
    out = free.copy()
    cov = np.zeros((b, p, p))
    for i in range(b):
        f = out[i]
        while True:
            cov[i] = _cov_of(A[i], G[i], f) + _held_spread(A[i], f, prior)
            with np.errstate(invalid="ignore"):
                ratio = np.where(f & judged, Z95 * np.sqrt(np.diag(cov[i])) / limit, 0.0)
            if not (ratio > 1.0).any():
                break
            f[int(np.argmax(np.nan_to_num(ratio, nan=np.inf)))] = False
    return out, cov


def _halves(j: FloatArray, r: FloatArray, block: int) -> tuple[FloatArray, FloatArray, FloatArray]:
    """The fit on each half of the voyage, linearised about the whole voyage's optimum:
    per boiler (b, P) the first half's estimate and the second's (in the fit's units, as
    steps from the optimum) and the variance of their difference (the two halves'
    sandwich covariances added; inf in a flat direction of either half).

    One Gauss–Newton step on each half's rows (its innovations and half of the log-det
    row), from the innovations of the whole voyage's filter: no run of its own. Where
    the model is the boiler's, the two differ by their noise; a coefficient that takes
    up something the model misses (a valve's lag, moves of a governor the log does not
    see) takes up what each half has of it, and they differ by more."""
    b, rows, p = j.shape
    n = rows - 1
    mid = (n // 4) * 2  # a whole number of bins (two rows each)
    steps, var = [], np.zeros((b, p))
    for lo, hi in ((0, mid), (mid, n)):
        jh = np.concatenate([j[:, lo:hi], j[:, n:] / np.sqrt(2.0)], axis=1)
        rh = np.concatenate([r[:, lo:hi], r[:, n:] / np.sqrt(2.0)], axis=1)
        A, G = _scores(jh, rh, block)
        step = np.zeros((b, p))
        for i in range(b):
            f = np.diag(A[i]) > 0
            if f.any():
                inv = np.linalg.pinv(A[i][np.ix_(f, f)], rcond=1e-12, hermitian=True)
                step[i, f] = -inv @ G[i][:, f].sum(axis=0)
            var[i] += np.diag(_cov_of(A[i], G[i], f))
        steps.append(step)
    return steps[0], steps[1], var


def _scores(j: FloatArray, r: FloatArray, block: int) -> tuple[FloatArray, FloatArray]:
    """``A = JᵀJ`` (b, P, P) and the scores ``G`` (b, W, P): ``J_wᵀ·r_w`` of each block w
    of ``block`` bins, and the log-det row's own (the sandwich's meat is ``GᵀG``)."""
    b, rows, p = j.shape
    n = rows - 1  # the innovations, two per bin; the last row is the log-det's
    per = 2 * block
    pad = (-n) % per
    jb = np.concatenate([j[:, :n], np.zeros((b, pad, p))], axis=1).reshape(b, -1, per, p)
    rb = np.concatenate([r[:, :n], np.zeros((b, pad))], axis=1).reshape(b, -1, per)
    g = np.einsum("bwrp,bwr->bwp", jb, rb)
    g = np.concatenate([g, (j[:, n:] * r[:, n:, None])], axis=1)
    A: FloatArray = np.swapaxes(j, 1, 2) @ j
    return A, g


def _cov_of(A: FloatArray, G: FloatArray, free: np.ndarray) -> FloatArray:
    """One boiler's covariance of its free quantities (P, P): the sandwich
    ``(JᵀJ)⁻¹·(Σ_w J_wᵀ·r_w·r_wᵀ·J_w)·(JᵀJ)⁻¹`` over blocks w (``_scores``), which holds
    where the innovations are not white within a block (a model that is not quite the
    boiler's, valves logged slower than they move), and is ``(JᵀJ)⁻¹·s²`` where they
    are. A free one with a share in a flat direction of J (an eigenvalue of the
    column-normalised JᵀJ under 1e-18 of the largest: a singular value under 1e-9) gets
    an infinite variance; a held one's is infinite too."""
    p = A.shape[0]
    cov = np.zeros((p, p))
    np.fill_diagonal(cov, np.inf)
    f = free & (np.diag(A) > 0)
    if not f.any():
        return cov
    d = np.sqrt(np.diag(A)[f])
    w, V = np.linalg.eigh(A[np.ix_(f, f)] / np.outer(d, d))
    tiny = w <= w.max() * 1e-18
    bread = (V * np.where(tiny, 0.0, 1.0 / np.where(tiny, 1.0, w))) @ V.T / np.outer(d, d)
    gf = G[:, f]
    sub = bread @ (gf.T @ gf) @ bread
    flat = (V**2 @ tiny.astype(float)) > 1e-6
    sub[flat, flat] = np.inf
    cov[np.ix_(f, f)] = sub
    return cov


def calibrate(
    voyage: Voyage,
    model: Model,
    rating: Rating,
    nominal: Mapping[str, float] | None = None,
    options: Options = Options(),
) -> Calibration:
    """Fit every boiler of the voyage (see the module); ``nominal``: the coefficients the
    fit starts from and judges against (default: the model's nominal set)."""
    _check_model(model)
    base = model.param_set().with_overrides(dict(nominal or {}), model.param_specs).values
    v = smoothed(voyage, model, options.smooth_s)
    b = len(v.boilers)
    mask, heard, used = counted(v, options)
    coefs = tuple(s.name for s in model.param_specs)
    names = (*coefs, OFFSET, *NOISE)
    scale = np.array([*(base[n] for n in coefs), _OFFSET_SCALE, *([1.0] * len(NOISE))])
    prob = _Problem(
        model,
        names,
        scale,
        _filled(v.u),
        v.y,
        np.where(heard[:, None], v.noise, 1.0),
        mask,
        v.dt_s,
        options.chunk,
    )
    theta = np.ones((b, len(names)))
    theta[:, len(coefs) :] = 0.0
    unknown = sorted(set(options.hold) - set(coefs))
    if unknown:
        raise CalibrationError(f"hold: {unknown[0]!r} is no coefficient of {model.name}")
    free = np.tile(used[:, None] > 0, (1, len(names)))
    free[:, [names.index(n) for n in options.hold]] = False
    limit = np.array(
        [*([options.tolerance] * len(coefs)), options.offset_tolerance / _OFFSET_SCALE,
         *([np.inf] * len(NOISE))]
    )  # fmt: skip
    judged = np.arange(len(names)) < len(coefs) + 1
    prior = np.array(
        [*([options.prior] * len(coefs)), options.offset_tolerance / _OFFSET_SCALE,
         *([0.0] * len(NOISE))]
    )  # fmt: skip
    block = max(1, round(options.block_s / v.dt_s))
    rounds = fit_rounds(prob, theta, free, judged, limit, prior, block, len(coefs), options)
    theta, cov, j_all, r, determined, halves, split = rounds
    return Calibration(
        model.name,
        v.dt_s,
        options,
        tuple(
            _boiler_fit(v.boilers[i], model, rating, names, scale, theta[i], cov[i], j_all[i],
                        determined[i], r[i], prob.r[i], int(used[i]), options.hold,
                        (theta[i] + halves[0][i], theta[i] + halves[1][i]), split[i])
            for i in range(b)
        ),
    )  # fmt: skip


def fit_rounds(
    prob: Residuals,
    theta: FloatArray,
    free: np.ndarray,
    judged: np.ndarray,
    limit: FloatArray,
    prior: FloatArray,
    block: int,
    nc: int,
    options: Options,
) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray, np.ndarray,
           tuple[FloatArray, FloatArray, FloatArray], np.ndarray]:  # fmt: skip
    """The fit's rounds (docs/calibrate.md, Method 4-6), for any model's ``Residuals``:
    LM over the free quantities, the intervals, the widest undetermined one held, the
    two halves compared, up to 4 rounds. ``nc``: the coefficients (then the offset, then
    the noise). Returns theta, cov, the Jacobian and residuals at theta, the determined
    mask, the halves and the mask of those held because the halves disagreed."""
    halves: tuple[FloatArray, FloatArray, FloatArray] = (np.zeros(0),) * 3
    split = np.zeros(theta.shape, dtype=bool)  # held: the halves disagreed
    cov: FloatArray = np.zeros(0)
    j_all: FloatArray | None = None
    r: FloatArray = np.zeros(0)
    determined = free
    for attempt in range(4):
        if free.any():  # a later round starts at the last one's optimum
            theta = _solve(prob, theta, free, options.max_iter if attempt == 0 else 10)
        r, j_all = prob.residuals(theta, jacobian=True)
        assert j_all is not None
        j_all, r = np.nan_to_num(j_all), np.nan_to_num(r)
        j = j_all * free[:, None, :]
        A, G = _scores(j_all, r, block)  # held columns too: their spread (_held_spread)
        narrow, cov = _narrowed(A, G, free, judged, limit, prior)
        # the halves are judged once every free one is narrow (a half's fit with a
        # coefficient in a flat direction free is no fit); a boiler with a wide one
        # first holds it and fits again
        halves = _halves(j * judged, r, block)
        agree = np.abs(halves[0] - halves[1]) <= Z99 * np.sqrt(halves[2])
        settled = (narrow == free).all(axis=1)
        determined = np.where(settled[:, None], narrow & (agree | ~judged), narrow)
        split |= free & ~determined & narrow
        if (determined == free).all() or attempt == 3:
            break
        # hold the undetermined at nominal (offset 0) and fit the others again
        theta = np.where(free & ~determined & judged, np.where(judged, 1.0, 0.0), theta)
        theta[:, nc] = np.where(determined[:, nc], theta[:, nc], 0.0)
        free = determined
    assert j_all is not None
    return theta, cov, j_all, r, determined, halves, split


def counted(v: Voyage, options: Options) -> tuple[FloatArray, np.ndarray, FloatArray]:
    """The bins whose innovations count (b, T: every reading, after the filter's start
    of ``burn_s``), the boilers whose noise the scatter gave (b,), and their bins counted
    (b,); CalibrationError where no boiler has one."""
    reading = np.isfinite(v.y).all(axis=2)
    burn = round(options.burn_s / v.dt_s)
    first = np.argmax(reading, axis=1)
    mask = (reading & (np.arange(v.bins)[None] >= (first + burn)[:, None])).astype(float)
    heard: np.ndarray = np.asarray(np.isfinite(v.noise).all(axis=1))
    used = np.where(heard, mask.sum(axis=1), 0.0)
    if not (used > 0).any():
        raise CalibrationError(
            f"no boiler has pressure and level readings beyond its first {options.burn_s:g} s"
        )
    return mask, heard, used


def param_sets(
    model: Model, params: Mapping[str, float] | Sequence[Mapping[str, float]], b: int
) -> list[dict[str, float]]:
    """Each boiler's whole coefficient set: ``params`` overrides of the nominal set, one
    for all boilers or one per boiler."""
    per = [params] * b if isinstance(params, Mapping) else list(params)
    if len(per) != b:
        raise CalibrationError(f"params for {len(per)} boilers, the voyage has {b}")
    return [dict(model.param_set().with_overrides(dict(p), model.param_specs).values) for p in per]


def _filled(u: FloatArray) -> FloatArray:
    """Inputs with each gap held at the last reading (the first at the first reading)."""
    out = u.copy()
    for i in range(out.shape[0]):
        for j in range(out.shape[2]):
            col = out[i, :, j]
            ok = np.isfinite(col)
            if not ok.any():
                col[:] = 0.0
                continue
            at = np.where(ok, np.arange(col.size), 0)
            np.maximum.accumulate(at, out=at)
            filled = col[at]
            filled[: np.argmax(ok)] = col[np.argmax(ok)]
            out[i, :, j] = filled
    return out


def _boiler_fit(
    boiler: str,
    model: Model,
    rating: Rating,
    names: tuple[str, ...],
    scale: FloatArray,
    theta: FloatArray,
    cov: FloatArray,
    j: FloatArray,
    determined: np.ndarray,
    r: FloatArray,
    noise: FloatArray,
    used: int,
    hold: tuple[str, ...],
    halves: tuple[FloatArray, FloatArray],
    split: np.ndarray,
    excitation: Mapping[str, str] = EXCITATION,
    states: tuple[str, str] = ("phi_k", "phi_y"),
) -> BoilerFit:
    """One boiler's result; ``noise``: the variance each state's fitted process noise is
    relative to, ``states`` their names, ``excitation`` the model's table."""
    nc = len(model.param_specs)
    units = {s.name: s.unit for s in model.param_specs} | {OFFSET: "bar"}
    to_real = np.array([*scale[:nc], _OFFSET_SCALE * rating.nominal_pressure_bar_g])
    sd = np.sqrt(np.maximum(np.diag(cov), 0.0))[: nc + 1]
    norms = np.linalg.norm(j, axis=0)
    cols = j / np.where(norms > 0, norms, 1.0)
    sv = np.linalg.svd(cols[:, determined & (norms > 0)], compute_uv=False)
    gram = cols.T @ cols  # where one is fixed, its column's likeness to the others
    with np.errstate(invalid="ignore", divide="ignore"):
        corr = np.nan_to_num(cov[: nc + 1, : nc + 1] / np.outer(sd, sd))
    out = []
    for i, name in enumerate(names[: nc + 1]):
        det = bool(determined[i])
        like = corr[i] if det else gram[i, : nc + 1]
        cands = [(abs(float(like[k])), k) for k in range(nc + 1) if k != i]
        c, k = max(cands)
        nominal = float(to_real[i]) if name != OFFSET else 0.0
        half = (float(halves[0][i] * to_real[i]), float(halves[1][i] * to_real[i]))
        if det:
            why = ""
        elif name in hold:
            why = "held at nominal (hold)"
        elif split[i]:
            why = (
                "the voyage's two halves disagree on it beyond their intervals: the model "
                f"misses something it takes up; {excitation.get(name, '')}"
            )
        else:
            why = excitation.get(name, "")
        out.append(
            Estimate(
                name=name,
                unit=units[name],
                nominal=nominal,
                value=float(theta[i] * to_real[i]) if det else nominal,
                half_width=float(Z95 * sd[i] * to_real[i]) if det else float("inf"),
                determined=det,
                correlated_with=names[k],
                correlation=round(c, 3),
                excitation=why,
                halves=half if all(np.isfinite(half)) else None,
            )
        )
    w = r[:-1].reshape(-1, 2)
    rms = np.sqrt((w**2).sum(axis=0) / max(used, 1))
    qstd = np.sqrt(noise) * np.exp(theta[nc + 1 : nc + 3])
    return BoilerFit(
        boiler,
        tuple(out),
        {"drum_pressure": float(rms[0]), "level": float(rms[1])},
        {states[0]: float(qstd[0]), states[1]: float(qstd[1])},
        used,
        tuple(float(s) for s in sv),
    )


def prediction_error(
    voyage: Voyage,
    model: Model,
    rating: Rating,
    params: Mapping[str, float] | Sequence[Mapping[str, float]],
    horizon_s: float = 60.0,
    offsets_bar: Sequence[float] | None = None,
) -> dict[str, float]:
    """RMS error of the model's prediction ``horizon_s`` ahead, over every window of the
    voyage and every boiler: each window starts from its first bin's measured state
    (pressure less the offset), runs on the recorded valves and is compared with the bin
    ``horizon_s`` later. ``params``: overrides of the nominal set, one for all boilers
    or one per boiler; in bar and mm."""
    _check_model(model)
    b = len(voyage.boilers)
    sets = param_sets(model, params, b)
    coef = {s.name: np.array([[v[s.name]] for v in sets]) for s in model.param_specs}
    win = windows(voyage, horizon_s + voyage.dt_s)
    offset = np.zeros(b) if offsets_bar is None else np.asarray(offsets_bar, dtype=float)
    offset = offset / rating.nominal_pressure_bar_g
    sq = np.zeros(2)
    n = 0
    for lo in range(0, b, 8):
        sl = slice(lo, lo + 8)
        r = responses(model, {k: v[sl] for k, v in coef.items()}, win.u[sl], voyage.dt_s)
        y = win.y[sl].copy()
        y[..., 0] -= offset[sl, None, None]
        # z0 from the first bin: x̄[0] = G[0]·z0 + forced[0]
        z0 = np.linalg.solve(r.G[:, 0, None, 0], (y[:, :, 0] - r.forced[:, 0, :, 0])[..., None])
        pred = np.einsum("bij,bwj->bwi", r.G[:, 0, -1], z0[..., 0]) + r.forced[:, 0, :, -1]
        err = (y[:, :, -1] - pred)[win.keep[sl]]
        sq += (err**2).sum(axis=0)
        n += err.shape[0]
    if n == 0:
        raise CalibrationError(f"no window of {horizon_s:g} s has every reading")
    rms = np.sqrt(sq / n)
    return {
        "drum_pressure_bar": float(rms[0] * rating.nominal_pressure_bar_g),
        "level_mm": float(rms[1] * rating.level_span_mm),
        "windows": float(n),
    }
