"""Outliers, steps and noise, per signal (engineering units; σ is the sensor's specified
noise):

    spikes_per_min isolated outliers (NIS > spike_nis, runs of ≤ 2 samples), decayed over
                   a minute                                                → spiking
    noise_ratio    mean |Δy| between samples (outliers left out, each |Δy| clipped at
                   6·√2·σ) over its expected 2σ/√π, EW over noise_tau_s   → noisy
    step           a jump of the innovation from normal (NIS < 9) to beyond step_sigma in
                   one sample that persists and does not grow: the size, held
                   step_hold_s                                             → biased

A transmitter's calibration shift leaves its innovation where it jumped (the estimate
follows it a little: 0.93-1.0 of the jump a second on, pressure biases of 0.5 and 1 bar,
seed 13); the process itself stepping goes on moving, and its innovation grows: a sudden
steam draw no meter sees steps the pressure at once (the seed model's a3·dμP/dt) and
then keeps it falling (a 20 % leak: 1.07-1.49 of the jump, 24 boilers of seed 13). A
run whose innovation's mean over its last 5 samples before confirmation exceeds
step_growth times its mean over the first 3 (in the jump's direction) is not a step.

The same ratio of a valve (its mean |Δu|, EW over motion_tau_s, not clipped) is its
motion, which the governor checks read. Spikes and noise are one family: the outliers of
a noisy signal are its noise, not spikes, and the noise leaves out the outlier runs.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from twin_core.model.terms import FloatArray
from twin_core.twin.diagnostics.common import IS_VALVE, BoolArray
from twin_core.twin.diagnostics.params import DiagnosticParams


@dataclass(frozen=True)
class OutlierState:
    """(b, s) arrays; times are sensor time."""

    prev_nis: FloatArray
    run: FloatArray  # length of the current outlier run
    run_nu: FloatArray  # innovation at its start, if it began abruptly
    run_jump: BoolArray  # the run began with a jump of the raw signal
    run_early: FloatArray  # sum of the innovation over the run's first 3 samples …
    run_late: FloatArray  # … and over its 5 samples up to step_confirm
    spikes: FloatArray  # spike count, decayed over a minute
    step: FloatArray  # latched step size
    step_at_s: FloatArray
    abs_diff: FloatArray  # EW mean |Δy|, for noise and motion


@dataclass(frozen=True)
class OutlierInputs:
    """dt_s (b,): each boiler's time since its last samples; nu, nis (b, s): this tick's
    innovations (NaN where none); good, diff, at_limit (b, s): from the sensor checks."""

    t_s: float
    dt_s: FloatArray
    nu: FloatArray
    nis: FloatArray
    good: BoolArray
    diff: FloatArray
    at_limit: BoolArray


@dataclass(frozen=True)
class OutlierFindings:
    """(b, s): spikes per minute, the latched step size, the noise (motion) ratio, and
    whether the signal is noisy."""

    spikes: FloatArray
    step: FloatArray
    ratio: FloatArray
    noisy: BoolArray


def initial_outlier_state(p: DiagnosticParams, b: int) -> OutlierState:
    """No outliers yet; every signal's |Δy| at its expected 2σ/√π."""
    s = p.noise_std.shape[0]
    nan = np.full((b, s), np.nan)
    z = np.zeros((b, s))
    return OutlierState(
        prev_nis=nan,
        run=z,
        run_nu=nan.copy(),
        run_jump=np.zeros((b, s), dtype=bool),
        run_early=z.copy(),
        run_late=z.copy(),
        spikes=z.copy(),
        step=z.copy(),
        step_at_s=nan.copy(),
        abs_diff=np.tile(2.0 * p.noise_std / math.sqrt(math.pi), (b, 1)),
    )


def outlier_step(
    state: OutlierState, x: OutlierInputs, p: DiagnosticParams
) -> tuple[OutlierState, OutlierFindings]:
    t = x.t_s
    dt2 = x.dt_s[:, None]
    sigma = p.noise_std
    # A run of outliers (NIS > spike_nis) lasts until a normal sample (NIS ≤ 9); between
    # the two it goes on.
    nis = x.nis
    has = ~np.isnan(nis)
    outlier = has & (nis > p.spike_nis)
    normal = has & (nis <= 9.0)
    # a spike jumps in the raw signal, not only against the model, and is over in ≤ 2 samples
    jump = np.nan_to_num(x.diff) > p.spike_jump_sigma * math.sqrt(2.0) * sigma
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
    # and has not grown (the process moving on, not a transmitter shifted)
    nu0 = np.nan_to_num(x.nu)
    fresh = np.where(starts, 0.0, 1.0)
    early = state.run_early * fresh + np.where(going & (run <= 3), nu0, 0.0)
    late_from = p.step_confirm - 4
    late = state.run_late * fresh + np.where(going & (run >= late_from), nu0, 0.0)
    sign = np.sign(np.nan_to_num(run_nu))
    grown = sign * late / 5.0 > p.step_growth * sign * early / 3.0
    near_jump = np.abs(x.nu - run_nu) < 0.5 * np.abs(run_nu)
    confirm = outlier & (run == p.step_confirm) & ~np.isnan(run_nu) & near_jump & ~grown
    step_at = np.where(confirm, t, state.step_at_s)
    step_val = np.where(confirm, np.abs(run_nu), state.step)
    held = ~np.isnan(step_at) & (t - step_at <= p.step_hold_s)
    step_val = np.where(held, step_val, 0.0)
    step_at = np.where(held, step_at, np.nan)
    prev_nis = np.where(has, nis, state.prev_nis)

    # noise (fast signals) and motion (valves): EW mean |Δy| per sample
    clip = 6.0 * math.sqrt(2.0) * sigma
    use = x.good & ~np.isnan(x.diff) & ~x.at_limit & (run == 0)
    wk = np.where(
        IS_VALVE,
        1.0 - math.exp(-0.5 / p.motion_tau_s),
        1.0 - math.exp(-0.1 / p.noise_tau_s),
    )
    step_diff = np.minimum(x.diff, np.where(IS_VALVE, np.inf, clip))
    abs_diff = np.where(use, state.abs_diff + wk * (step_diff - state.abs_diff), state.abs_diff)
    ratio = abs_diff / (2.0 * sigma / math.sqrt(math.pi))
    # outliers of a noisy signal are its noise, not spikes
    spikes = np.where(ratio >= p.spike_noise_ratio, 0.0, spikes)
    new = OutlierState(
        prev_nis, run, run_nu, run_jump, early, late, spikes, step_val, step_at, abs_diff
    )
    return new, OutlierFindings(spikes, step_val, ratio, ratio >= p.noisy_ratio)
