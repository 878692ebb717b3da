"""Calibration of the Bell–Åström model: its plant coefficients fitted to a recorded voyage
(docs/calibrate.md, "bell_astrom").

The seed model is linear and stepped exactly (twin_core.model.calibrate); this one is
not (x1^(9/8), the level's steam quality), so the predictor is an **extended** Kalman
filter, linearised at every bin about its own prediction, compiled over lanes as the
seed's ``innovations`` is. What the sensors give: the drum pressure (x1) and the level
(y3, a nonlinear function of x1, x3 and the valves); the electric output x2 has no
sensor and feeds back into neither, so the filter runs on (x1, x3) and ``c_e``, ``e_0``,
``tau_e`` are held (reported undetermined: "an electric-output reading").

    x[k+1] = F(x[k], u[k]) + w[k]            RK4 over the bin, inputs held (the valves' bin means)
    y[k]   = h(x[k] + f(x[k], u[k])·dt/2, u[k]) + o + v'[k]     the bin mean, to first order
    e[k]   = y[k] − ŷ[k|k−1]                 h = (x1, y3), o the pressure transmitter's offset

with ``cov(v') = R + Hx·Q·Hxᵀ/4`` and ``cov(w, v') = Q·Hxᵀ/2`` (the bin mean sees half a
bin's process noise, as in the seed's predictor). The filter's covariance is propagated
bin by bin (no steady state: the linearisation moves with the load), and the criterion
is the Gaussian likelihood of the innovations as a sum of squares, the whitened
``L[k]⁻¹·e[k]`` and one row ``sqrt(Σ log(det S[k] / det R))``. Everything after the
residuals (Levenberg–Marquardt over the batch, the sandwich intervals, the held
coefficients' spread, the two halves, the identifiability report) is the seed's
(``calibrate.fit_rounds``); the coefficients are fitted as multiples of nominal.

The four density coefficients enter only as ratios to ``tau_r``
(``dx3/dt = (c_r·u3 − (c_v·u2 − r_0)·x1) / tau_r``): one direction of the Jacobian is flat
and ``tau_r`` is held (``bell_astrom.GAUGE``); its spread (``prior``) is then in the
others' intervals (a ``--tolerance`` of 0.15 determines c_r, c_v and r_0 with it; their
ratios to tau_r, the density's dynamics, the voyage fixes far better).
``prediction_error``: a parameter set's forecast error ``horizon_s`` ahead from each
window's measured start, the level inverted for x3.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, Final

import numba
import numpy as np

from twin_core.model import calibrate as seedcal
from twin_core.model.calibrate import OFFSET, Calibration, CalibrationError, Options, Voyage
from twin_core.model.models import Model, bell_astrom
from twin_core.model.rating import KG_CM2_TO_BAR, Rating
from twin_core.model.terms import FloatArray

MODEL: Final = "bell_astrom"
NOISE: Final = ("q_pressure", "q_density")
"""The process noise of x1 and x3 (log of its std over that of the bin mean's noise)."""
_FD_STEP: Final = 1e-6
Q_FLOOR: Final = 0.01
"""The least process noise of each state, as a share of its reading's noise (std)."""

# the model's own equations (bell_astrom.py), compiled for the filter's scalar loop
_pressure_rate: Callable[..., float] = numba.njit(cache=True)(bell_astrom.pressure_rate)
_density_rate: Callable[..., float] = numba.njit(cache=True)(bell_astrom.density_rate)
_quality: Any = numba.njit(cache=True)(bell_astrom.steam_quality)
_evaporation: Callable[..., float] = numba.njit(cache=True)(bell_astrom.evaporation_of)


@numba.njit(cache=True)
def _level(x1: float, x3: float, u1: float, u2: float, u3: float) -> float:
    # y3 = 0.05·(0.13073·x3 + 100·αcs + qe/9 − 67.975), bell_astrom.level_of
    return 0.05 * (
        0.13073 * x3 + 100.0 * _quality(x1, x3) + _evaporation(x1, u1, u2, u3) / 9.0 - 67.975
    )


def level_gain() -> float:
    """∂y3/∂x3 at the operating point [m per kg/m³]: the scale of x3's process noise."""
    x1, _, x3 = bell_astrom.OPERATING_X
    u1, u2, u3 = bell_astrom.OPERATING_U
    return float((_level(x1, x3 + 0.5, u1, u2, u3) - _level(x1, x3 - 0.5, u1, u2, u3)) / 1.0)


def _check(model: Model) -> None:
    if model.name != MODEL:
        raise CalibrationError(f"calibrate_bell fits model {MODEL!r}, not {model.name!r}")


grid: Final = seedcal.bin_means
"""The seed's ``grid`` for this model: ``y`` is (x1 [kg/cm²], y3 [m])."""


@numba.njit(cache=True)
def _step(
    x1: float, x3: float, u1: float, u2: float, u3: float, c: FloatArray, dt: float
) -> tuple[float, float]:
    """One RK4 step of (x1, x3) over ``dt`` with the inputs held; c = (c_s, c_f, c_w, c_r,
    c_v, r_0, tau_r)."""
    k1a = _pressure_rate(x1, u1, u2, u3, c[0], c[1], c[2])
    k1b = _density_rate(x1, u2, u3, c[3], c[4], c[5], c[6])
    y = x1 + 0.5 * dt * k1a
    k2a = _pressure_rate(y, u1, u2, u3, c[0], c[1], c[2])
    k2b = _density_rate(y, u2, u3, c[3], c[4], c[5], c[6])
    y = x1 + 0.5 * dt * k2a
    k3a = _pressure_rate(y, u1, u2, u3, c[0], c[1], c[2])
    k3b = _density_rate(y, u2, u3, c[3], c[4], c[5], c[6])
    y = x1 + dt * k3a
    k4a = _pressure_rate(y, u1, u2, u3, c[0], c[1], c[2])
    k4b = _density_rate(y, u2, u3, c[3], c[4], c[5], c[6])
    return (
        x1 + dt / 6.0 * (k1a + 2.0 * k2a + 2.0 * k3a + k4a),
        x3 + dt / 6.0 * (k1b + 2.0 * k2b + 2.0 * k3b + k4b),
    )


@numba.njit(cache=True)
def _density_of(y3: float, x1: float, u1: float, u2: float, u3: float) -> float:
    """x3 whose level is y3 at pressure x1 (the level rises with x3; Newton from the
    operating point)."""
    x3 = 427.9
    for _ in range(30):
        g = (_level(x1, x3 + 0.01, u1, u2, u3) - _level(x1, x3 - 0.01, u1, u2, u3)) / 0.02
        d = (_level(x1, x3, u1, u2, u3) - y3) / g
        x3 -= d
        if abs(d) < 1e-10:
            break
    return x3


@numba.njit(cache=True)
def _first_state(
    yp: float, yl: float, off: float, u1: float, u2: float, u3: float, q: FloatArray, r: FloatArray
) -> tuple[float, float, float, float, float]:
    """x1, x3 and P (p11, p12, p22) from a lane's first bin with a reading."""
    x1 = yp - off
    x3 = _density_of(yl, x1, u1, u2, u3)
    g0 = (_level(x1, x3 + 0.01, u1, u2, u3) - _level(x1, x3 - 0.01, u1, u2, u3)) / 0.02
    return x1, x3, r[0] + 10.0 * q[0], 0.0, r[1] / (g0 * g0) + 10.0 * q[1]


@numba.njit(cache=True)
def _linearised(
    x1: float, x3: float, u1: float, u2: float, u3: float, c: FloatArray, dt: float
) -> tuple[float, float, float, float, float, float, float, float]:
    """The bin's step linearised at the estimate: F's f11, f31; the bin mean's pressure
    m1 and its level; the level's slopes hx1, hx3; Hm's h11, h21 (h12 0, h22 hx3)."""
    # A = ∂f/∂x: f1 depends on x1 alone, f3 on x1 alone (x3 is an integrator)
    a11 = -1.125 * c[0] * u2 * x1**0.125
    a31 = -(c[4] * u2 - c[5]) / c[6]
    # F = I + A·dt + A²·dt²/2 (A² = [[a11², 0], [a31·a11, 0]])
    f11 = 1.0 + a11 * dt + 0.5 * a11 * a11 * dt * dt
    f31 = a31 * dt + 0.5 * a31 * a11 * dt * dt
    # the bin mean's state, x + f·dt/2, and its Jacobian M = I + A·dt/2
    m1 = x1 + 0.5 * dt * _pressure_rate(x1, u1, u2, u3, c[0], c[1], c[2])
    m3 = x3 + 0.5 * dt * _density_rate(x1, u2, u3, c[3], c[4], c[5], c[6])
    lev = _level(m1, m3, u1, u2, u3)
    hx1 = (_level(m1 + 0.01, m3, u1, u2, u3) - _level(m1 - 0.01, m3, u1, u2, u3)) / 0.02
    hx3 = (_level(m1, m3 + 0.01, u1, u2, u3) - _level(m1, m3 - 0.01, u1, u2, u3)) / 0.02
    # Hm = Hx·M: rows (pressure, level), columns (x1, x3)
    g11 = 1.0 + 0.5 * dt * a11
    g31 = 0.5 * dt * a31
    return f11, f31, m1, lev, hx1, hx3, g11, hx1 * g11 + hx3 * g31


@numba.njit(cache=True)
def _predicted(
    f11: float, f31: float, p11: float, p12: float, p22: float, q: FloatArray
) -> tuple[tuple[float, float, float, float], tuple[float, float, float]]:
    """F·P (fp11, fp12, fp21, fp22) and P ← F·P·Fᵀ + Q (pp11, pp12, pp22), F = [[f11, 0],
    [f31, 1]]."""
    fp11, fp12 = f11 * p11, f11 * p12
    fp21, fp22 = f31 * p11 + p12, f31 * p12 + p22
    return (fp11, fp12, fp21, fp22), (
        fp11 * f11 + q[0],
        fp11 * f31 + fp12,
        fp21 * f31 + fp22 + q[1],
    )


@numba.njit(cache=True)
def _correction(  # the 2 × 2 algebra written out
    e1: float, e2: float, h11: float, h21: float, hx1: float, hx3: float,
    p11: float, p12: float, p22: float, fp: tuple[float, float, float, float],
    pp: tuple[float, float, float], q: FloatArray, r: FloatArray,
) -> tuple[float, float, float, float, float, float, float, float]:  # fmt: skip
    """One reading's innovation (e1, e2) whitened (w0, w1), log(det S / det R), the gain's
    correction of the predicted state (dx1, dx3) and P after the reading."""
    q1, q3, r1, r3 = q[0], q[1], r[0], r[1]
    fp11, fp12, fp21, fp22 = fp
    h12, h22 = 0.0, hx3
    # S = Hm·P·Hmᵀ + R + Hx·Q·Hxᵀ/4 (Hx: rows (1, 0) and (hx1, hx3))
    hp11, hp12 = h11 * p11 + h12 * p12, h11 * p12 + h12 * p22
    hp21, hp22 = h21 * p11 + h22 * p12, h21 * p12 + h22 * p22
    s11 = hp11 * h11 + hp12 * h12 + r1 + 0.25 * q1
    s12 = hp11 * h21 + hp12 * h22 + 0.25 * q1 * hx1
    s22 = hp21 * h21 + hp22 * h22 + r3 + 0.25 * (hx1 * hx1 * q1 + hx3 * hx3 * q3)
    # G = F·P·Hmᵀ + Q·Hxᵀ/2 (rows x1, x3; columns pressure, level)
    gg11 = fp11 * h11 + fp12 * h12 + 0.5 * q1
    gg12 = fp11 * h21 + fp12 * h22 + 0.5 * q1 * hx1
    gg21 = fp21 * h11 + fp22 * h12
    gg22 = fp21 * h21 + fp22 * h22 + 0.5 * q3 * hx3
    det = s11 * s22 - s12 * s12
    k11 = (gg11 * s22 - gg12 * s12) / det
    k12 = (gg12 * s11 - gg11 * s12) / det
    k21 = (gg21 * s22 - gg22 * s12) / det
    k22 = (gg22 * s11 - gg21 * s12) / det
    # whitened by S = L·Lᵀ
    l11 = np.sqrt(s11)
    l21 = s12 / l11
    l22 = np.sqrt(s22 - l21 * l21)
    w0 = e1 / l11
    return (
        w0, (e2 - l21 * w0) / l22, np.log(det / (r1 * r3)),
        k11 * e1 + k12 * e2, k21 * e1 + k22 * e2,
        # P ← F·P·Fᵀ + Q − K·Gᵀ
        pp[0] - (k11 * gg11 + k12 * gg12),
        pp[1] - (k11 * gg21 + k12 * gg22),
        pp[2] - (k21 * gg21 + k22 * gg22),
    )  # fmt: skip


@numba.njit(cache=True, nogil=True, parallel=True)
def innovations(
    coef: FloatArray,  # (L, 7) c_s, c_f, c_w, c_r, c_v, r_0, tau_r
    offset: FloatArray,  # (L,) of the pressure reading [kg/cm²]
    q: FloatArray,  # (L, 2) process noise variances of x1, x3 per bin
    r: FloatArray,  # (L, 2) measurement variances of the bin means of x1, y3
    lane_boiler: np.ndarray,  # (L,) int
    u: FloatArray,  # (b, T, 3), no NaN
    y: FloatArray,  # (b, T, 2), NaN: no reading
    dt: float,
    w: FloatArray,  # (L, T, 2) out: the whitened innovations, 0 where no reading
    logdet: FloatArray,  # (L, T) out: log(det S / det R), 0 where no reading
) -> None:
    """Each lane's extended Kalman predictor over its boiler's voyage (see the module),
    from the state its first bin with a reading gives."""
    w[:] = 0.0
    logdet[:] = 0.0
    for i in numba.prange(coef.shape[0]):
        bi, c = lane_boiler[i], coef[i]
        x1 = x3 = p11 = p12 = p22 = 0.0
        started = False
        for k in range(u.shape[1]):
            u1, u2, u3 = u[bi, k, 0], u[bi, k, 1], u[bi, k, 2]
            ok = np.isfinite(y[bi, k, 0]) and np.isfinite(y[bi, k, 1])
            if not started:
                if not ok:
                    continue
                x1, x3, p11, p12, p22 = _first_state(
                    y[bi, k, 0], y[bi, k, 1], offset[i], u1, u2, u3, q[i], r[i]
                )
                started = True
            f11, f31, m1, lev, hx1, hx3, h11, h21 = _linearised(x1, x3, u1, u2, u3, c, dt)
            nx1, nx3 = _step(x1, x3, u1, u2, u3, c, dt)
            fp, pp = _predicted(f11, f31, p11, p12, p22, q[i])
            if not ok:  # no reading: the prediction alone
                x1, x3 = nx1, nx3
                p11, p12, p22 = pp
                continue
            e1 = y[bi, k, 0] - m1 - offset[i]
            e2 = y[bi, k, 1] - lev
            w0, w1, ld, dx1, dx3, p11, p12, p22 = _correction(
                e1, e2, h11, h21, hx1, hx3, p11, p12, p22, fp, pp, q[i], r[i]
            )
            w[i, k, 0], w[i, k, 1], logdet[i, k] = w0, w1, ld
            x1, x3 = nx1 + dx1, nx3 + dx3


COEFS: Final = tuple(s.name for s in bell_astrom.PARAM_SPECS)
HELD: Final = (*bell_astrom.ELECTRIC, bell_astrom.GAUGE)
"""Never fitted: no sensor sees the turbine's, and tau_r is the density equation's scale."""
_PLANT: Final = ("c_s", "c_f", "c_w", "c_r", "c_v", "r_0", "tau_r")
"""The coefficients the filter takes, in ``innovations``' order."""


@dataclass
class _Problem:
    """``calibrate.Residuals`` of the extended predictor."""

    names: tuple[str, ...]  # COEFS, the offset, NOISE
    scale: FloatArray  # (P,) the fit's units
    noise: FloatArray  # (2,) the scale of each state's process noise: var of (x1, x3)
    u: FloatArray
    y: FloatArray
    r: FloatArray  # (b, 2) measurement variances of the bin means
    mask: FloatArray  # (b, T)
    dt_s: float
    chunk: int
    log: list[str] = field(default_factory=list)

    def residuals(self, theta: FloatArray, jacobian: bool) -> tuple[FloatArray, FloatArray | None]:
        with np.errstate(all="ignore"):
            return self._residuals(theta, jacobian)

    def _residuals(self, theta: FloatArray, jacobian: bool) -> tuple[FloatArray, FloatArray | None]:
        b, p = theta.shape
        nc = len(COEFS)
        sets = theta[:, None, :]
        if jacobian:
            sets = np.repeat(sets, p + 1, axis=1)
            sets[:, 1:] += _FD_STEP * np.eye(p)[None]
        plant = [self.names.index(n) for n in _PLANT]
        out_r, out_j = [], []
        for lo in range(0, b, self.chunk):
            sl = slice(lo, lo + self.chunk)
            th = sets[sl]
            cb, q, _ = th.shape
            lanes = th.reshape(cb * q, -1) * self.scale
            coef = np.ascontiguousarray(lanes[:, plant])
            r = np.repeat(self.r[sl], q, axis=0)
            # q = scale·(e^(2θ) + floor²): a model as exact as the plant (valves logged at
            # the governors' rate) takes θ → −∞, its filter then open loop; the floor
            # keeps it a filter (and the likelihood flat there, not a cliff)
            theta_q = th.reshape(cb * q, -1)[:, nc + 1 : nc + 3]
            qv = self.noise * (np.exp(2.0 * theta_q) + Q_FLOOR**2)
            T = self.u.shape[1]
            w = np.empty((cb * q, T, 2))
            ld = np.empty((cb * q, T))
            lane_boiler = np.repeat(np.arange(cb), q)
            offset = np.ascontiguousarray(lanes[:, nc])
            innovations(coef, offset, qv, r, lane_boiler, self.u[sl], self.y[sl], self.dt_s, w, ld)
            mask = np.repeat(self.mask[sl], q, axis=0)
            w *= mask[..., None]
            row = np.sqrt(np.maximum((ld * mask).sum(axis=1), 0.0))
            res = np.concatenate([w.reshape(cb * q, -1), row[:, None]], axis=1)
            bad = ~np.isfinite(res).all(axis=1) | (coef[:, 6] <= 0)
            res[bad] = np.nan
            res = res.reshape(cb, q, -1)
            out_r.append(res[:, 0])
            if jacobian:
                out_j.append(np.swapaxes((res[:, 1:] - res[:, :1]) / _FD_STEP, 1, 2))
        return np.concatenate(out_r), (np.concatenate(out_j) if jacobian else None)


def calibrate(
    voyage: Voyage,
    model: Model,
    rating: Rating,
    nominal: Mapping[str, float] | None = None,
    options: Options | None = None,
) -> Calibration:
    """Fit every boiler of the voyage (see the module); ``nominal``: the coefficients the
    fit starts from and judges against (default: the model's nominal set)."""
    _check(model)
    options = options or Options()
    base = model.param_set().with_overrides(dict(nominal or {}), model.param_specs).values
    v = seedcal.smoothed(voyage, model, options.smooth_s)
    b = len(v.boilers)
    mask, heard, used = seedcal.counted(v, options)
    unknown = sorted(set(options.hold) - set(COEFS))
    if unknown:
        raise CalibrationError(f"hold: {unknown[0]!r} is no coefficient of {model.name}")
    names = (*COEFS, OFFSET, *NOISE)
    # the offset's unit in the fit: 1 % of the rated pressure, in kg/cm² (as the seed's)
    off_scale = 0.01 * rating.nominal_pressure_bar_g / KG_CM2_TO_BAR
    scale = np.array([*(base[n] for n in COEFS), off_scale, 1.0, 1.0])
    g = level_gain()
    r = np.where(heard[:, None], v.noise, 1.0)
    # each state's process noise is relative to what its reading's noise means for it
    noise = np.array([np.median(r[heard, 0]), np.median(r[heard, 1]) / g**2])
    prob = _Problem(names, scale, noise, seedcal._filled(v.u), v.y, r, mask, v.dt_s, options.chunk)
    theta = np.ones((b, len(names)))
    theta[:, len(COEFS) :] = 0.0
    free = np.tile(used[:, None] > 0, (1, len(names)))
    free[:, [names.index(n) for n in (*options.hold, *HELD)]] = False
    pct = options.offset_tolerance * rating.nominal_pressure_bar_g / KG_CM2_TO_BAR / off_scale
    limit = np.array([*([options.tolerance] * len(COEFS)), pct, np.inf, np.inf])
    judged = np.arange(len(names)) < len(COEFS) + 1
    prior = np.array([*([options.prior] * len(COEFS)), pct, 0.0, 0.0])
    block = max(1, round(options.block_s / v.dt_s))
    theta, cov, j_all, res, determined, halves, split = seedcal.fit_rounds(
        prob, theta, free, judged, limit, prior, block, len(COEFS), options
    )
    return Calibration(
        model.name,
        v.dt_s,
        options,
        tuple(
            seedcal._boiler_fit(
                v.boilers[i], model, rating, names, scale, theta[i], cov[i], j_all[i],
                determined[i], res[i], noise, int(used[i]), options.hold,
                (theta[i] + halves[0][i], theta[i] + halves[1][i]), split[i],
                excitation=bell_astrom.EXCITATION, states=bell_astrom.MEASURED_STATES,
            )
            for i in range(b)
        ),
    )  # fmt: skip


def prediction_error(
    voyage: Voyage,
    model: Model,
    rating: Rating,
    params: Mapping[str, float] | Sequence[Mapping[str, float]],
    horizon_s: float = 60.0,
    offsets_bar: Sequence[float] | None = None,
) -> dict[str, float]:
    """RMS error of the model's prediction ``horizon_s`` ahead over every window of the
    voyage and every boiler, each from its first bin's measured state (pressure less the
    offset, x3 from the level), on the recorded valves; in bar and mm (the seed's
    ``prediction_error`` for this model)."""
    _check(model)
    b = len(voyage.boilers)
    sets = seedcal.param_sets(model, params, b)
    coef = np.array([[s[n] for n in _PLANT] for s in sets])
    win = seedcal.windows(voyage, horizon_s + voyage.dt_s)
    offset = np.zeros(b) if offsets_bar is None else np.asarray(offsets_bar, dtype=float)
    err = np.zeros((b, win.keep.shape[1], 2))
    _forecast(coef, offset / KG_CM2_TO_BAR, win.u, win.y, voyage.dt_s, err)
    e = err[win.keep]
    if e.shape[0] == 0:
        raise CalibrationError(f"no window of {horizon_s:g} s has every reading")
    rms = np.sqrt((e**2).mean(axis=0))
    return {
        "drum_pressure_bar": float(rms[0] * KG_CM2_TO_BAR),
        "level_mm": float(rms[1] * 1000.0),
        "windows": float(e.shape[0]),
    }


@numba.njit(cache=True, nogil=True, parallel=True)
def _forecast(
    coef: FloatArray,  # (b, 7)
    offset: FloatArray,  # (b,) [kg/cm²]
    u: FloatArray,  # (b, W, h, 3)
    y: FloatArray,  # (b, W, h, 2)
    dt: float,
    err: FloatArray,  # (b, W, 2) out: measured − predicted at the window's last bin
) -> None:
    b, nw, h, _ = u.shape
    for i in numba.prange(b):
        for j in range(nw):
            x1 = y[i, j, 0, 0] - offset[i]
            x3 = _density_of(y[i, j, 0, 1], x1, u[i, j, 0, 0], u[i, j, 0, 1], u[i, j, 0, 2])
            # the first bin's mean is the state half a bin in: step back by the rates
            x1 -= 0.5 * dt * _pressure_rate(x1, u[i, j, 0, 0], u[i, j, 0, 1], u[i, j, 0, 2],
                                            coef[i, 0], coef[i, 1], coef[i, 2])  # fmt: skip
            x3 -= 0.5 * dt * _density_rate(x1, u[i, j, 0, 1], u[i, j, 0, 2], coef[i, 3],
                                           coef[i, 4], coef[i, 5], coef[i, 6])  # fmt: skip
            for k in range(h - 1):
                x1, x3 = _step(x1, x3, u[i, j, k, 0], u[i, j, k, 1], u[i, j, k, 2], coef[i], dt)
            u1, u2, u3 = u[i, j, h - 1, 0], u[i, j, h - 1, 1], u[i, j, h - 1, 2]
            m1 = x1 + 0.5 * dt * _pressure_rate(x1, u1, u2, u3, coef[i, 0], coef[i, 1], coef[i, 2])
            m3 = x3 + 0.5 * dt * _density_rate(x1, u2, u3, coef[i, 3], coef[i, 4], coef[i, 5],
                                               coef[i, 6])  # fmt: skip
            err[i, j, 0] = y[i, j, h - 1, 0] - offset[i] - m1
            err[i, j, 1] = y[i, j, h - 1, 1] - _level(m1, m3, u1, u2, u3)
