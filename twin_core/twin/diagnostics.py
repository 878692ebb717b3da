"""Diagnostics: what the twin has each tick, turned into the condition values alarms read.

Pure and vectorized over boilers. Each tick the twin fills a ``TickInputs`` (the latest
samples, their age, the estimator's innovations, the estimate, the forecast's times to
its limits) and calls

    state, out = step(state, inputs, params)

``out.values`` (b, len(CONDITIONS)) are the condition values by the names of
``CONDITIONS`` (what twin_core.twin.alarms definitions compare); ``out.exclude`` (b, s) are
the signals the estimator should leave out from the next tick on (a level transmitter
not believed); ``out.secured`` (b,) whether each boiler is secured (for suppression by
design); ``out.believed`` (b,) which level transmitter is believed.

Sensor diagnostics, per signal (engineering units; σ is the sensor's specified noise):

    age_s          time since its last sample                             → stale
    bad_s          how long its samples have been NaN                      → bad value
    range_s        how long it has read at or beyond its instrument range  → out of range
    frozen_s       how long the same value has repeated while samples come → stuck
    spikes_per_min isolated outliers (NIS > spike_nis, runs of ≤ 2 samples), decayed over
                   a minute                                                → spiking
    noise_ratio    mean |Δy| between samples (outliers left out, each |Δy| clipped at
                   6·√2·σ) over its expected 2σ/√π, EW over noise_tau_s   → noisy
    step           a jump of the innovation from normal (NIS < 9) to beyond step_sigma in
                   one sample that persists: the size, held step_hold_s    → biased

The two level transmitters: δ = EW mean of (A − B) over disagree_tau_s. When |δ| passes
``disagree_mm`` the transmitter not believed is the one with a sensor fault of its own
(stuck, noisy, bad, out of range), else the one that moved away from its own recent
history (|fast − slow mean|, the slow mean over ref_tau_s) while the other did not: a
real level change moves both. It is *biased* if |δ| rose from a third of the threshold
within ``step_onset_s``, else *drifting*. Where neither can be blamed, ``disagree_mm``.

Process diagnostics come from the two balances the estimate closes, which stay
observable when the filter trades its disturbances against each other: with the
estimated state x̂, the measured inputs u and the effective inputs u_eff (leak, gains),

    r = f(x̂, u_eff) − f(x̂, u) + d_p·e_p          what the disturbances do to the rates

is split, in the pressure and level rows, into a steam draw no meter sees (the largest
α ≥ 0 that both rows support), then a feed deficit (level row), then a fuel deficit
(pressure row): leak_pct = 100·α (of the steam input's range), feed_loss_pct and
fuel_loss_pct in % of what the valve passes. Each is smoothed, less the boiler's own
healthy offset (model mismatch: taken ``baseline_init_s`` after the boiler's first
samples, once the estimate has settled, then learned while the value stays within
``baseline_band`` of it); until it is taken the balances are not judged.
fouling_pct_h is the EW regression slope of the fuel deficit over fouling_tau_s, with the
steam demand as the balances follow it (through a lag of fouling_load_lag_s) as a second
regressor: a boiler's load-dependent mismatch is no trend, also while it settles. A
governed valve is *saturated* while it sits at a limit and its variable
is off set point the way the valve cannot help; it is *stuck* when it moves no more than
its sensor's noise (motion = mean |Δu| over 2σ/√π) although its governor acts on a noisy
measurement.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Final

import numpy as np
from numpy.typing import NDArray

from twin_core.model.instruments import SensorSpec
from twin_core.model.models import Model
from twin_core.model.rating import SIGNALS, VARIABLE, Rating, to_model
from twin_core.model.terms import FloatArray, evaluate_rates
from twin_core.twin import augmented as aug
from twin_core.twin.alarms import AlarmTable
from twin_core.twin.estimation import FilterParams, FilterState, Innovations
from twin_core.twin.forecast import Crossing, Limit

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
    out += [f"{v}.{m}" for v in GOVERNED for m in ("saturated_s", "motion")]
    return tuple(out)


CONDITIONS: Final[tuple[str, ...]] = _names()
"""Every condition value ``step`` produces, in column order."""
_C: Final = {n: k for k, n in enumerate(CONDITIONS)}
_S: Final = {s: k for k, s in enumerate(SIGNALS)}


# -- parameters -------------------------------------------------------------------------


@dataclass(frozen=True)
class DiagnosticParams:
    """Everything fixed about the detectors of a fleet; thresholds in engineering units.

    noise_std, lo, hi: (s,) of every signal in SIGNALS order (sensor specifications);
    pressure_setpoint (b,) [bar(g)] and level_setpoint (b,) [mm]: what the governors hold;
    the model, its per-boiler coefficients (b,) and the filter's augmented model give
    the balances.
    """

    model: Model
    am: aug.AugmentedModel
    noise_std: FloatArray
    lo: FloatArray
    hi: FloatArray
    pressure_setpoint: FloatArray
    level_setpoint: FloatArray
    pressure_band: FloatArray  # (b,) bar: off set point for saturation
    level_band_mm: float = 30.0
    rated_steam_t_h: FloatArray = field(default_factory=lambda: np.array([20.0]))
    level_gain: FloatArray = field(default_factory=lambda: np.array([0.002]))
    stale_s: float = 2.0
    frozen_s: float = 10.0
    noisy_ratio: float = 2.5
    spike_nis: float = 49.0  # 7 σ
    step_sigma: float = 10.0
    step_confirm: int = 10  # samples
    step_hold_s: float = 120.0
    settle_s: float = 60.0
    fouling_max_loss_pct: float = 10.0
    noise_tau_s: float = 20.0
    disagree_tau_s: float = 1.0
    disagree_mm: float = 15.0
    ref_tau_s: float = 120.0
    step_onset_s: float = 5.0
    residual_tau_s: float = 5.0
    baseline_tau_s: float = 1800.0
    baseline_band: float = 0.03  # leak-equivalent
    baseline_init_s: float = 15.0  # from a boiler's first samples until its offset is taken
    fouling_tau_s: float = 900.0
    fouling_min_span_s: float = 60.0
    # the balances follow a change of the steam demand as the operating point does: the
    # pressure loop's slow closed-loop mode (Ta1·s² + (k + Kp)·s + Ki: 32 s on the nominal
    # set and governors); the fouling regression takes the demand through this lag
    fouling_load_lag_s: float = 30.0
    fouling_warmup_s: float = 600.0  # from a boiler's first samples until a slope is believed
    load_ridge: float = 1e-4
    spike_jump_sigma: float = 5.0
    spike_noise_ratio: float = 2.0  # a signal this noisy has no spikes, only noise
    motion_tau_s: float = 15.0
    motion_learn_min: float = 1.6  # a ratio above this is the loop's healthy motion …
    motion_base_min: float = 1.8  # … and a loop whose usual motion is below this is quiet
    motion_base_tau_s: float = 300.0
    saturation_margin_pct: float = 1.0
    saturation_hysteresis_sigma: float = 3.0  # a saturation holds until this far inside
    secured_fuel_pct: float = 1.0
    secured_steam_pct: float = 2.0
    secured_after_s: float = 60.0
    min_valve: float = 0.03  # below this fraction open, a valve's deficit is not judged


def diagnostic_params(
    fp: FilterParams,
    specs: Sequence[SensorSpec],
    ratings: Rating | Sequence[Rating],
    *,
    pressure_setpoint_bar: float | FloatArray | None = None,
    level_setpoint_mm: float | FloatArray = 0.0,
    **overrides: float,
) -> DiagnosticParams:
    """Detectors for the fleet the filter ``fp`` estimates, with sensors ``specs``.

    The pressure set point defaults to each boiler's nominal working pressure.
    """
    b = fp.batch
    by = {s.signal: s for s in specs}
    missing = [s for s in SIGNALS if s not in by]
    if missing:
        raise ValueError(f"specs: no sensor {missing[0]!r}")
    per = [ratings] * b if isinstance(ratings, Rating) else list(ratings)
    if len(per) != b:
        raise ValueError(f"ratings: {len(per)} given for {b} boilers")
    p_nom = np.array([r.nominal_pressure_bar_g for r in per])
    p_sp = p_nom if pressure_setpoint_bar is None else np.broadcast_to(pressure_setpoint_bar, (b,))
    return DiagnosticParams(
        model=fp.model,
        am=fp.am,
        noise_std=np.array([by[s].noise_std for s in SIGNALS]),
        lo=np.array([by[s].lo for s in SIGNALS]),
        hi=np.array([by[s].hi for s in SIGNALS]),
        pressure_setpoint=np.asarray(p_sp, dtype=np.float64).copy(),
        level_setpoint=np.broadcast_to(np.asarray(level_setpoint_mm, float), (b,)).copy(),
        pressure_band=0.03 * p_nom,
        rated_steam_t_h=np.array([r.rated_steam_t_h for r in per]),
        level_gain=fp.gain[:, _S["level_a"]].copy(),
        **overrides,  # type: ignore[arg-type]
    )


# -- inputs -----------------------------------------------------------------------------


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
        j = _S[sig]
        g = fp.gain[:, j]  # model = gain·engineering + offset
        nu[:, j] = innovations.nu[:, k] / g
        S[:, j] = innovations.S[:, k] / g**2
        nis[:, j] = innovations.nis[:, k]
    var = VARIABLE[fp.model.name]
    v, _, _ = aug.observe(fp.am, state.s, state.u, (var["level_a"],))
    ia = _S["level_a"]
    level = (v[:, 0] - fp.offset[:, ia]) / fp.gain[:, ia]  # model = gain·mm + offset
    cross = np.full((b, len(FORECAST_LIMITS)), np.nan) if crossing_s is None else crossing_s
    oor = np.zeros((b, len(SIGNALS)), dtype=bool) if out_of_range is None else out_of_range
    return TickInputs(
        float(t_s), value, present, age_s, oor, nu, S, nis, state.s, state.u, level, cross
    )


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


# -- state ------------------------------------------------------------------------------


@dataclass(frozen=True)
class DiagnosticState:
    """Detector memory, arrays over (b, s) unless noted; times are sensor time."""

    t_s: float
    started_s: float  # when the detectors started
    last: FloatArray  # last finite sample
    changed_at_s: FloatArray  # when the value last changed
    bad_since_s: FloatArray  # NaN: the latest sample was good
    range_since_s: FloatArray
    prev_nis: FloatArray
    run: FloatArray  # length of the current outlier run
    run_nu: FloatArray  # innovation at its start, if it began abruptly
    run_jump: BoolArray  # the run began with a jump of the raw signal
    spikes: FloatArray  # spike count, decayed over a minute
    step: FloatArray  # latched step size
    step_at_s: FloatArray
    abs_diff: FloatArray  # EW mean |Δy|, for noise and motion
    delta: FloatArray  # (b,) EW mean of A − B
    model_mm: FloatArray  # (b,) the model's level, integrated from its predicted rate
    fast: FloatArray  # (b, 3) EW means of A, B and the model's level (fast)
    slow: FloatArray  # (b, 3) the same, slow (their recent history)
    onset_s: FloatArray  # (b,) when |δ| passed a third of the threshold
    blame: NDArray[np.int8]  # (b,) −1 none, 0 A, 1 B
    biased: BoolArray  # (b,) the blamed transmitter jumped (else it drifts)
    reanchored_s: FloatArray  # (b,) when the believed transmitters last changed
    residual: FloatArray  # (b, 2) smoothed balances (leak-equivalent units)
    baseline: FloatArray  # (b, 2) their learned healthy offsets
    load_lag: FloatArray  # (b,) the steam demand through fouling_load_lag_s
    ew_xx: FloatArray  # (b, 3, 3) EW sums x·xᵀ of x = [1, t (h), load_lag] …
    ew_xy: FloatArray  # (b, 3) … and x·y, y the fuel deficit: its trend
    saturated_since_s: FloatArray  # (b, 2) per governed valve
    motion_base: FloatArray  # (b, 2) each governed valve's usual motion ratio
    secured_since_s: FloatArray  # (b,)
    heard_s: FloatArray  # (b,) each boiler's latest tick with samples: its detectors' clock
    first_heard_s: FloatArray  # (b,) its first tick with samples (NaN: none yet)


def initial_state(params: DiagnosticParams, t_s: float = 0.0) -> DiagnosticState:
    """Detectors with no history: every signal as if its last value changed at t_s."""
    b = params.pressure_setpoint.shape[0]
    s = len(SIGNALS)
    nan = np.full((b, s), np.nan)
    z = np.zeros((b, s))
    return DiagnosticState(
        t_s=float(t_s),
        started_s=float(t_s),
        last=nan,
        changed_at_s=np.full((b, s), float(t_s)),
        bad_since_s=nan.copy(),
        range_since_s=nan.copy(),
        prev_nis=nan.copy(),
        run=z,
        run_nu=nan.copy(),
        run_jump=np.zeros((b, s), dtype=bool),
        spikes=z.copy(),
        step=z.copy(),
        step_at_s=nan.copy(),
        abs_diff=np.tile(2.0 * params.noise_std / math.sqrt(math.pi), (b, 1)),
        delta=np.zeros(b),
        model_mm=np.zeros(b),
        fast=np.full((b, 3), np.nan),
        slow=np.full((b, 3), np.nan),
        onset_s=np.full(b, np.nan),
        blame=np.full(b, -1, dtype=np.int8),
        biased=np.zeros(b, dtype=bool),
        reanchored_s=np.full(b, np.nan),
        residual=np.full((b, 2), np.nan),
        baseline=np.full((b, 2), np.nan),
        load_lag=np.full(b, np.nan),
        ew_xx=np.zeros((b, 3, 3)),
        ew_xy=np.zeros((b, 3)),
        saturated_since_s=np.full((b, 2), np.nan),
        motion_base=np.full((b, 2), np.nan),
        secured_since_s=np.full(b, np.nan),
        heard_s=np.full(b, float(t_s)),
        first_heard_s=np.full(b, np.nan),
    )


@dataclass(frozen=True)
class Output:
    """One tick's result: condition values (b, len(CONDITIONS)), the signals to leave
    out of the estimate (b, s), secured boilers (b,), the believed level transmitter
    (b,): 0 A, 1 B, −1 both; trusted (b,): the balances were judged (no sensor fault on
    the pressure or on both levels, the estimate settled since the last exclusion)."""

    values: FloatArray
    exclude: BoolArray
    secured: BoolArray
    believed: NDArray[np.int8]
    trusted: BoolArray

    def __getitem__(self, name: str) -> FloatArray:
        return self.values[:, _C[name]]


def _ew(
    old: FloatArray, new: FloatArray, dt: FloatArray, tau: float, where: BoolArray
) -> FloatArray:
    """Exponentially weighted mean updated where ``where`` (old NaN: start at new); dt
    per boiler, broadcast against ``old``."""
    w = 1.0 - np.exp(-dt / tau) if tau > 0 else 1.0
    upd = np.where(np.isnan(old), new, old + w * (new - old))
    out: FloatArray = np.where(where, upd, old)
    return out


def _since(since: FloatArray, cond: BoolArray, t: float) -> FloatArray:
    out: FloatArray = np.where(cond, np.where(np.isnan(since), t, since), np.nan)
    return out


# -- the step ---------------------------------------------------------------------------


def step(
    state: DiagnosticState, x: TickInputs, p: DiagnosticParams
) -> tuple[DiagnosticState, Output]:
    """Advance every detector to ``x.t_s``; see the module docstring."""
    t = x.t_s
    b = x.value.shape[0]
    # each boiler's detectors run on its own clock: a tick that brings a boiler nothing
    # (others' samples, maybe at the same fleet time) leaves them where they are, and
    # its next samples weigh for all the time since its last (with the fleet's dt
    # instead, a boiler's samples in a second tick at the same time weighed nothing)
    heard: BoolArray = np.asarray(x.present.any(axis=1))
    dt = np.where(heard, np.maximum(t - state.heard_s, 0.0), 0.0)  # (b,)
    dt2 = dt[:, None]
    sigma = p.noise_std
    good = x.present & np.isfinite(x.value)
    nan_sample = x.present & ~np.isfinite(x.value)
    stale = x.age_s >= p.stale_s

    # -- per-signal checks: bad values, range, frozen
    bad_since = np.where(
        good, np.nan, np.where(nan_sample & np.isnan(state.bad_since_s), t, state.bad_since_s)
    )
    at_limit = good & ((x.value <= p.lo) | (x.value >= p.hi))
    beyond = (good & at_limit) | (x.present & x.out_of_range)
    range_since = np.where(x.present, _since(state.range_since_s, beyond, t), state.range_since_s)
    moved = good & (x.value != state.last)
    changed_at = np.where(moved | nan_sample | stale | at_limit, t, state.changed_at_s)
    diff = np.where(good, np.abs(x.value - state.last), np.nan)
    last = np.where(good, x.value, state.last)
    frozen_s = t - changed_at
    bad_s = np.where(np.isnan(bad_since), 0.0, t - bad_since)
    range_s = np.where(np.isnan(range_since), 0.0, t - range_since)

    # -- outliers, spikes and steps (signals with innovations). A run of outliers
    # (NIS > spike_nis) lasts until a normal sample (NIS ≤ 9); between the two it goes on.
    nis = x.nis
    has = ~np.isnan(nis)
    outlier = has & (nis > p.spike_nis)
    normal = has & (nis <= 9.0)
    # a spike jumps in the raw signal, not only against the model, and is over in ≤ 2 samples
    jump = np.nan_to_num(diff) > p.spike_jump_sigma * math.sqrt(2.0) * sigma
    ended = normal & (state.run >= 1) & (state.run <= 2) & state.run_jump
    spikes = state.spikes * np.exp(-dt2 / 60.0) + ended
    going = outlier | (has & ~normal & (state.run > 0))
    run = np.where(going, state.run + 1, np.where(normal, 0.0, state.run))
    starts = outlier & (state.run == 0)
    run_jump = np.where(starts, jump, state.run_jump)
    abrupt = starts & (state.prev_nis <= 9.0) & (nis > p.step_sigma**2)
    run_nu = np.where(
        starts, np.where(abrupt, x.nu, np.nan), np.where(normal, np.nan, state.run_nu)
    )
    # a step: the run began abruptly and, step_confirm samples on, still sits near the jump
    near_jump = np.abs(x.nu - run_nu) < 0.5 * np.abs(run_nu)
    confirm = outlier & (run == p.step_confirm) & ~np.isnan(run_nu) & near_jump
    step_at = np.where(confirm, t, state.step_at_s)
    step_val = np.where(confirm, np.abs(run_nu), state.step)
    held = ~np.isnan(step_at) & (t - step_at <= p.step_hold_s)
    step_val = np.where(held, step_val, 0.0)
    step_at = np.where(held, step_at, np.nan)
    prev_nis = np.where(has, nis, state.prev_nis)

    # -- noise (fast signals) and motion (valves): EW mean |Δy| per sample
    clip = 6.0 * math.sqrt(2.0) * sigma
    use = good & ~np.isnan(diff) & ~at_limit & (run == 0)
    wk = np.where(
        IS_VALVE,
        1.0 - math.exp(-0.5 / p.motion_tau_s),
        1.0 - math.exp(-0.1 / p.noise_tau_s),
    )
    step_diff = np.minimum(diff, np.where(IS_VALVE, np.inf, clip))
    abs_diff = np.where(use, state.abs_diff + wk * (step_diff - state.abs_diff), state.abs_diff)
    ratio = abs_diff / (2.0 * sigma / math.sqrt(math.pi))
    noisy = ratio >= p.noisy_ratio
    # outliers of a noisy signal are its noise, not spikes
    spikes = np.where(ratio >= p.spike_noise_ratio, 0.0, spikes)
    own_fault = (frozen_s >= p.frozen_s) | noisy | (bad_s >= 1.0) | (range_s >= 1.0) | stale

    # -- the level pair: which transmitter moved in a way the model's own level did not
    ia, ib = _S["level_a"], _S["level_b"]
    both = good[:, ia] & good[:, ib]
    delta = _ew(state.delta, x.value[:, ia] - x.value[:, ib], dt, p.disagree_tau_s, both)
    model_mm = state.model_mm + _level_rate_mm(p, x.s, x.u) * dt
    lv = np.concatenate([x.value[:, [ia, ib]], model_mm[:, None]], axis=1)
    g3 = np.concatenate([good[:, [ia, ib]], heard[:, None]], axis=1)
    fast = _ew(state.fast, lv, dt2, p.disagree_tau_s, g3)
    slow = _ew(state.slow, lv, dt2, p.ref_tau_s, g3)
    mag = np.abs(delta)
    third = mag >= p.disagree_mm / 3.0
    onset = np.where(third, np.where(np.isnan(state.onset_s), t, state.onset_s), np.nan)
    moved_own = fast - slow
    dep = np.abs(moved_own[:, :2] - moved_own[:, 2:3])  # each transmitter against the model
    fa, fb = own_fault[:, ia], own_fault[:, ib]
    by_dep = np.where(
        dep[:, 0] - dep[:, 1] > 0.5 * mag, 0, np.where(dep[:, 1] - dep[:, 0] > 0.5 * mag, 1, -1)
    )
    pick = np.where(fa & ~fb, 0, np.where(fb & ~fa, 1, by_dep)).astype(np.int8)
    apart = mag >= p.disagree_mm
    fresh = apart & (state.blame < 0)
    blame = np.where(fresh, pick, state.blame)
    # a fault of its own, found later, takes the blame over
    blame = np.where(apart & fa & ~fb, 0, np.where(apart & fb & ~fa, 1, blame))
    blame = np.where(mag < p.disagree_mm / 2.0, -1, blame).astype(np.int8)
    biased = np.where(fresh, (t - onset) <= p.step_onset_s, state.biased)
    changed_blame = blame != state.blame
    reanchored = np.where(changed_blame, t, state.reanchored_s)

    # -- process: the two balances, classified as the one fault that explains them best
    raw, dirs = _balances(p, x.s, x.u)
    ok: BoolArray = np.asarray(np.isfinite(raw).all(axis=1))
    # (an EW with no history starts at its first value: only on a boiler heard from)
    residual = _ew(state.residual, raw, dt2, p.residual_tau_s, (ok & heard)[:, None])
    # the balances rest on the pressure and on both level transmitters agreeing
    sensors_ok = ~own_fault[:, _S["drum_pressure"]] & ~fa & ~fb & (blame < 0)
    settled = np.isnan(reanchored) | (t - reanchored >= p.settle_s)
    # the healthy offset is taken once the estimate has settled (at the boiler's first
    # samples the disturbances are at their priors and the balances read 0, whatever the
    # boiler's own offset), from healthy sensors, then learnt slowly while the balances
    # stay near it
    first_heard = np.where(heard & np.isnan(state.first_heard_s), t, state.first_heard_s)
    ready = heard & ok & sensors_ok & settled & (t - first_heard >= p.baseline_init_s)
    base0 = np.where(np.isnan(state.baseline) & ready[:, None], residual, state.baseline)
    dev = residual - base0
    near = np.linalg.norm(dev, axis=1) < p.baseline_band
    baseline = _ew(base0, residual, dt2, p.baseline_tau_s, (near & ok & heard)[:, None])
    amounts = _explain(dev, dirs)  # (b, 3): leak, feed, fuel as fractions
    trusted = sensors_ok & settled & ok & np.isfinite(base0).all(axis=1)
    valve_open = x.u[:, [p.am.roles.feed, p.am.roles.fuel]] >= p.min_valve
    leak_pct = np.where(trusted, 100.0 * amounts[:, 0], np.nan)
    feed_pct = np.where(trusted & valve_open[:, 0], 100.0 * amounts[:, 1], np.nan)
    fuel_pct = np.where(trusted & valve_open[:, 1], 100.0 * amounts[:, 2], np.nan)
    # fouling: the EW least-squares slope of the fuel balance, while no sudden loss
    # y = a + slope·t + c·load by EW least squares: the trend the load does not explain;
    # fed only while the balances are judged and no other fault explains them better (a
    # fuel deficit read as 0 while a leak or a feed deficit explains a small residual,
    # then as itself, is a step the regression would take for a trend). The load is the
    # steam demand as the balances follow it: a boiler's load-dependent mismatch settles
    # with the operating point after each change of demand, and against the demand itself
    # that settling (and, while manoeuvring, the demand's jumps every few seconds that the
    # balances average) is a misfit the time column takes for a trend: 18 %/h over the
    # first ten minutes of a voyage that goes from port to sea in them
    wf = 1.0 - np.exp(-dt / p.fouling_tau_s)
    other = (amounts[:, 0] > 0) | (amounts[:, 1] > 0)
    y = np.where(valve_open[:, 1] & trusted & ~other, amounts[:, 2], np.nan)
    fin = np.isfinite(y)
    th = (t - state.started_s) / 3600.0
    load_lag = _ew(state.load_lag, x.u[:, p.am.roles.steam], dt, p.fouling_load_lag_s, heard)
    xr = np.stack([np.ones(b), np.full(b, th), load_lag], axis=1)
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
    sudden = ~(np.nan_to_num(fuel_pct) < p.fouling_max_loss_pct)
    # the estimate's own convergence is no trend: from each boiler's first samples (a
    # boiler first heard long after the twin started gets its warm-up too)
    warm = t - first_heard >= p.fouling_warmup_s
    fouling = np.where(trusted & ~sudden & warm, np.maximum(100.0 * slope, 0.0), np.nan)

    # -- governors: saturation and stuck valves
    ip = _S["drum_pressure"]
    pressure = np.where(stale[:, ip], np.nan, last[:, ip])
    sat_since = state.saturated_since_s.copy()
    motion = np.empty((b, 2))
    motion_base = state.motion_base.copy()
    blind = {
        "fuel_valve": own_fault[:, ip],
        "feed_valve": own_fault[:, ia] | own_fault[:, ib],
    }
    for k, (valve, held_var) in enumerate(GOVERNED.items()):
        j = _S[valve]
        pos = last[:, j]
        lo_hit = pos <= p.lo[j] + p.saturation_margin_pct
        hi_hit = pos >= p.hi[j] - p.saturation_margin_pct
        if held_var == "drum_pressure":
            off, band = pressure - p.pressure_setpoint, p.pressure_band
        else:
            off, band = x.level_est_mm - p.level_setpoint, np.full(b, p.level_band_mm)
        # once seen, a saturation holds until the variable is back inside the band by a
        # few of its sensor's σ: at the band's edge the reading's noise would restart its
        # timer (the pressure transmitter's 0.024 bar against a band of 0.48)
        was = ~np.isnan(state.saturated_since_s[:, k])
        sigma = p.noise_std[_S["drum_pressure" if held_var == "drum_pressure" else "level_a"]]
        keep = np.where(was, band - p.saturation_hysteresis_sigma * sigma, band)
        sat = (hi_hit & (off < -keep)) | (lo_hit & (off > keep))
        sat_since[:, k] = _since(state.saturated_since_s[:, k], sat, t)
        # judged only on a loop that normally moves clearly more than its sensor's noise
        r = ratio[:, j]
        learn = (r >= p.motion_learn_min) & ~(lo_hit | hi_hit | blind[valve])
        motion_base[:, k] = _ew(state.motion_base[:, k], r, dt, p.motion_base_tau_s, learn & heard)
        judged = ~np.isnan(motion_base[:, k]) & (motion_base[:, k] >= p.motion_base_min)
        motion[:, k] = np.where(lo_hit | hi_hit | blind[valve] | ~judged, np.nan, r)
    saturated_s = np.where(np.isnan(sat_since), 0.0, t - sat_since)

    # -- secured: no fire and no steam for a while
    fuel_open = last[:, _S["fuel_valve"]]
    steam_pct = 100.0 * last[:, _S["steam_flow"]] / p.rated_steam_t_h
    quiet = (fuel_open <= p.secured_fuel_pct) & (steam_pct <= p.secured_steam_pct)
    secured_since = _since(state.secured_since_s, quiet, t)
    secured = ~np.isnan(secured_since) & (t - secured_since >= p.secured_after_s)

    # -- assemble
    v = np.full((b, len(CONDITIONS)), np.nan)
    for sig in ("level_a", "level_b", "drum_pressure"):
        j = _S[sig]
        v[:, _C[sig]] = np.where(stale[:, j], np.nan, last[:, j])
    v[:, _C["level_est"]] = x.level_est_mm
    for k, name in enumerate(FORECAST_LIMITS):
        v[:, _C[f"forecast.{name}_s"]] = x.crossing_s[:, k]
    for sig, j in _S.items():
        v[:, _C[f"{sig}.age_s"]] = x.age_s[:, j]
        v[:, _C[f"{sig}.bad_s"]] = bad_s[:, j]
        v[:, _C[f"{sig}.range_s"]] = range_s[:, j]
        v[:, _C[f"{sig}.frozen_s"]] = np.where(stale[:, j], 0.0, frozen_s[:, j])
    for sig in FAST:
        j = _S[sig]
        v[:, _C[f"{sig}.spikes_per_min"]] = spikes[:, j]
        v[:, _C[f"{sig}.noise_ratio"]] = ratio[:, j]
        v[:, _C[f"{sig}.step"]] = step_val[:, j]
    disagree = np.where(mag >= p.disagree_mm / 2.0, mag, 0.0)
    for k, (sig, faulty) in enumerate(zip(LEVEL_PAIR, (fa, fb), strict=True)):
        mine = (blame == k) & ~faulty
        v[:, _C[f"{sig}.bias_mm"]] = np.where(mine & biased, disagree, 0.0)
        v[:, _C[f"{sig}.drift_mm"]] = np.where(mine & ~biased, disagree, 0.0)
    v[:, _C["level.disagree_mm"]] = np.where(blame < 0, disagree, 0.0)
    v[:, _C["process.leak_pct"]] = leak_pct
    v[:, _C["process.feed_loss_pct"]] = feed_pct
    v[:, _C["process.fuel_loss_pct"]] = fuel_pct
    v[:, _C["process.fouling_pct_h"]] = fouling
    for k, valve in enumerate(GOVERNED):
        v[:, _C[f"{valve}.saturated_s"]] = saturated_s[:, k]
        v[:, _C[f"{valve}.motion"]] = motion[:, k]

    # a transmitter is left out when blamed, or faulty on its own while the other is not
    exclude = np.zeros((b, len(SIGNALS)), dtype=bool)
    exclude[:, ia] = (blame == 0) | (fa & ~fb)
    exclude[:, ib] = ((blame == 1) | (fb & ~fa)) & ~exclude[:, ia]
    believed = np.where(exclude[:, ia], 1, np.where(exclude[:, ib], 0, -1)).astype(np.int8)
    new = DiagnosticState(
        t_s=t,
        started_s=state.started_s,
        last=last,
        changed_at_s=changed_at,
        bad_since_s=bad_since,
        range_since_s=range_since,
        prev_nis=prev_nis,
        run=run,
        run_nu=run_nu,
        run_jump=run_jump,
        spikes=spikes,
        step=step_val,
        step_at_s=step_at,
        abs_diff=abs_diff,
        delta=delta,
        model_mm=model_mm,
        fast=fast,
        slow=slow,
        onset_s=onset,
        blame=blame,
        biased=biased,
        reanchored_s=reanchored,
        residual=residual,
        baseline=baseline,
        load_lag=load_lag,
        ew_xx=xx,
        ew_xy=xy,
        saturated_since_s=sat_since,
        motion_base=motion_base,
        secured_since_s=secured_since,
        heard_s=np.where(heard, t, state.heard_s),
        first_heard_s=first_heard,
    )
    return new, Output(v, exclude, secured, believed, trusted)


def _state_rates(p: DiagnosticParams, s: FloatArray, u: FloatArray) -> FloatArray:
    """The model's rates of the filter's states (b, n) at the estimate, inputs held."""
    am, n = p.am, p.am.n
    u_eff = aug.effective_inputs(am, s, u)
    if am.cz is not None:
        # ż = A·z + B·[u_eff; d_p]
        v = np.concatenate([u_eff, s[:, n + aug.OFFSET, None]], axis=1)
        out: FloatArray = np.einsum("bij,bj->bi", am.cz.A, s[:, :n]) + np.einsum(
            "bij,bj->bi", am.cz.B, v
        )
        return out
    x, _, _ = aug.physical(am, s, u)
    f = evaluate_rates(p.model.definition, x, u_eff, am.coeffs)
    f[:, am.roles.pressure] += s[:, n + aug.OFFSET]
    return f


def _level_rate_mm(p: DiagnosticParams, s: FloatArray, u: FloatArray) -> FloatArray:
    """d(level)/dt [mm/s] that the model predicts at the estimate, inputs held."""
    am = p.am
    name = VARIABLE[p.model.name]["level_a"]
    _, d_s, _ = aug.observe(am, s, u, (name,))
    rate = np.einsum("bi,bi->b", d_s[:, 0, : am.n], _state_rates(p, s, u))
    out: FloatArray = rate / p.level_gain
    return out


def _balances(p: DiagnosticParams, s: FloatArray, u: FloatArray) -> tuple[FloatArray, FloatArray]:
    """What the disturbances do to the pressure and level balances, r (b, 2), and the
    signature of each single fault (b, 3, 2): a unit steam draw no meter sees, the loss
    of the whole feed flow, of the whole fuel effect. Rows are scaled by the steam draw's
    signature, so a leak of α reads (α, α)."""
    am, model = p.am, p.model
    ro, n = am.roles, am.n
    u_eff = aug.effective_inputs(am, s, u)
    rows = [ro.pressure, model.states.index(LEVEL_STATE[model.name])]
    if am.cz is not None:
        # linear: ż = A·z + B·[u; d_p], so the disturbances add B·Δv
        B = am.cz.B
        dv = np.concatenate([u_eff - u, s[:, n + aug.OFFSET, None]], axis=1)
        r = np.einsum("bij,bj->bi", B, dv)
        d_steam = B[:, :, ro.steam]
        d_feed = -B[:, :, ro.feed] * u[:, ro.feed, None]
        d_fuel = -B[:, :, ro.fuel] * u[:, ro.fuel, None]
    else:
        x, _, _ = aug.physical(am, s, u)
        f0 = evaluate_rates(model.definition, x, u, am.coeffs)
        r = evaluate_rates(model.definition, x, u_eff, am.coeffs) - f0
        r[:, ro.pressure] += s[:, n + aug.OFFSET]

        def effect(j: int, amount: FloatArray) -> FloatArray:
            du = u.copy()
            du[:, j] = du[:, j] + amount
            out: FloatArray = evaluate_rates(model.definition, x, du, am.coeffs) - f0
            return out

        d_steam = effect(ro.steam, np.ones(s.shape[0]))
        d_feed = effect(ro.feed, -u[:, ro.feed])
        d_fuel = effect(ro.fuel, -u[:, ro.fuel])
    scale = d_steam[:, rows]
    with np.errstate(divide="ignore", invalid="ignore"):
        w = np.where(np.abs(scale) > 1e-12, 1.0 / scale, np.nan)
        dirs = np.stack([d[:, rows] * w for d in (d_steam, d_feed, d_fuel)], axis=1)
        out = r[:, rows] * w
    return out, dirs


def _explain(r: FloatArray, dirs: FloatArray) -> FloatArray:
    """The single fault (leak, feed, fuel) that best explains r (b, 2): its amount ≥ 0 by
    least squares along its signature (b, 3, 2), the others 0 (the sparsest explanation)."""
    dd = np.einsum("bkr,bkr->bk", dirs, dirs)
    c = np.maximum(np.einsum("bkr,br->bk", dirs, r) / np.maximum(dd, 1e-300), 0.0)
    resid = np.linalg.norm(r[:, None, :] - c[:, :, None] * dirs, axis=2)
    best = np.argmin(np.where(np.isfinite(resid), resid, np.inf), axis=1)
    out: FloatArray = np.where(np.arange(3)[None, :] == best[:, None], c, 0.0)
    return np.where(np.isfinite(out), out, 0.0)


def condition_names() -> tuple[str, ...]:
    return CONDITIONS


def select(out: Output, names: Sequence[str]) -> FloatArray:
    """The condition values (b, len(names)) in the order an alarm table reads them."""
    return out.values[:, [_C[n] for n in names]]


__all__ = [
    "CONDITIONS",
    "FORECAST_LIMITS",
    "DiagnosticParams",
    "DiagnosticState",
    "Output",
    "TickInputs",
    "crossing_times",
    "diagnostic_params",
    "forecast_limits",
    "initial_state",
    "select",
    "step",
    "tick_inputs",
]
