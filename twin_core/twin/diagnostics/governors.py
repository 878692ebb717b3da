"""Governor checks: a saturated governor, a stuck valve.

A governed valve is *saturated* while it sits at a limit and its variable is off set
point, beyond its band, the way the valve cannot help: the question asked of the true
boiler, answered from the estimate (not the latest reading, whose noise at the band's
edge would raise it while the truth is inside), once the estimate is beyond the band by
``saturation_confidence`` of its σ; it then holds until the estimate is back inside the
band by ``saturation_hysteresis_sigma`` of the sensor's σ, so it does not chatter. The
distance from set point (``error``) is the alarm's evidence. A valve is *stuck* when it
moves no more than its sensor's noise (motion = mean |Δu| over 2σ/√π) although its
governor acts on a noisy measurement.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from twin_core.model.terms import FloatArray
from twin_core.twin.diagnostics.common import GOVERNED, SIG, BoolArray, ew, since
from twin_core.twin.diagnostics.params import DiagnosticParams


@dataclass(frozen=True)
class GovernorState:
    """(b, 2) arrays, one column per valve of GOVERNED."""

    saturated_since_s: FloatArray
    motion_base: FloatArray  # each governed valve's usual motion ratio


@dataclass(frozen=True)
class GovernorInputs:
    """Per boiler (b,) or per governed valve (b, 2), in GOVERNED order: position [% open,
    its last sample], ratio (its motion ratio), blind (the measurement its governor holds
    has a sensor fault); pressure_bar, level_mm (b,): the estimated drum pressure (NaN:
    its transmitter stale) and level, pressure_std_bar, level_std_mm (b,) their σ; dt_s,
    heard (b,): each boiler's clock."""

    t_s: float
    dt_s: FloatArray
    heard: BoolArray
    position: FloatArray
    ratio: FloatArray
    blind: BoolArray
    pressure_bar: FloatArray
    level_mm: FloatArray
    pressure_std_bar: FloatArray
    level_std_mm: FloatArray


@dataclass(frozen=True)
class GovernorFindings:
    """(b, 2): how long each governed valve has been saturated [s] (0: not), its motion
    ratio where it is judged (NaN: at a limit, blind, or a quiet loop), and the estimated
    distance of the variable it governs from its set point (bar, mm)."""

    saturated_s: FloatArray
    motion: FloatArray
    error: FloatArray


def initial_governor_state(b: int) -> GovernorState:
    """No saturation, no usual motion learnt."""
    return GovernorState(np.full((b, 2), np.nan), np.full((b, 2), np.nan))


def governor_step(
    state: GovernorState, x: GovernorInputs, p: DiagnosticParams
) -> tuple[GovernorState, GovernorFindings]:
    t, dt = x.t_s, x.dt_s
    b = dt.shape[0]
    sat_since = state.saturated_since_s.copy()
    motion = np.empty((b, 2))
    error = np.empty((b, 2))
    motion_base = state.motion_base.copy()
    for k, (valve, held_var) in enumerate(GOVERNED.items()):
        j = SIG[valve]
        pos = x.position[:, k]
        lo_hit = pos <= p.lo[j] + p.saturation_margin_pct
        hi_hit = pos >= p.hi[j] - p.saturation_margin_pct
        if held_var == "drum_pressure":
            off, band = x.pressure_bar - p.pressure_setpoint, p.pressure_band
            std = x.pressure_std_bar
        else:
            off, band = x.level_mm - p.level_setpoint, np.full(b, p.level_band_mm)
            std = x.level_std_mm
        error[:, k] = off
        was = ~np.isnan(state.saturated_since_s[:, k])
        sigma = p.noise_std[SIG["drum_pressure" if held_var == "drum_pressure" else "level_a"]]
        keep = np.where(
            was,
            band - p.saturation_hysteresis_sigma * sigma,
            band + p.saturation_confidence * std,
        )
        sat = (hi_hit & (off < -keep)) | (lo_hit & (off > keep))
        sat_since[:, k] = since(state.saturated_since_s[:, k], sat, t)
        # judged only on a loop that normally moves clearly more than its sensor's noise
        r = x.ratio[:, k]
        blind = x.blind[:, k]
        learn = (r >= p.motion_learn_min) & ~(lo_hit | hi_hit | blind)
        motion_base[:, k] = ew(state.motion_base[:, k], r, dt, p.motion_base_tau_s, learn & x.heard)
        judged = ~np.isnan(motion_base[:, k]) & (motion_base[:, k] >= p.motion_base_min)
        motion[:, k] = np.where(lo_hit | hi_hit | blind | ~judged, np.nan, r)
    saturated_s = np.where(np.isnan(sat_since), 0.0, t - sat_since)
    return GovernorState(sat_since, motion_base), GovernorFindings(saturated_s, motion, error)
