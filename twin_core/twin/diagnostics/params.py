"""The detectors' parameters: one frozen set per fleet, thresholds in engineering units."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from twin_core.model.instruments import SensorSpec
from twin_core.model.models import Model
from twin_core.model.rating import SIGNALS, Rating
from twin_core.model.terms import FloatArray
from twin_core.twin import augmented as aug
from twin_core.twin.diagnostics.common import SIG, BoolArray
from twin_core.twin.estimation import FilterParams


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
    # (b,) the model's coefficients were fitted to this boiler (twin_core.model.calibrate):
    # its healthy balances are the model's own, 0, from its first judged tick (a fault
    # present when the twin starts is a departure, not the boiler's offset), and its fuel
    # deficit does not follow the load (the fouling trend has no load regressor)
    calibrated: BoolArray = field(default_factory=lambda: np.zeros(1, dtype=bool))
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
    # a step whose innovation grows beyond this share of its jump is the process moving on
    # (diagnostics.outliers), not a transmitter shifted
    step_growth: float = 1.05
    settle_s: float = 60.0
    fouling_max_loss_pct: float = 10.0
    noise_tau_s: float = 20.0
    disagree_tau_s: float = 1.0
    disagree_mm: float = 15.0
    # the level pair's witness, the model's level from the flows (diagnostics.level_pair):
    # its change since the transmitters parted is the believed one's times 1 ± this …
    witness_gain_spread: float = 0.5
    pair_margin: float = 0.15  # … and the blamed one explains it worse by this share of A − B
    pair_hold_s: float = 3.0  # (and a reading's noise) for this long, or at once by this more:
    pair_margin_strong: float = 0.2
    step_onset_s: float = 5.0
    residual_tau_s: float = 5.0
    baseline_tau_s: float = 1800.0
    baseline_band: float = 0.03  # leak-equivalent
    baseline_init_s: float = 15.0  # from a boiler's first samples until its offset is taken
    # fault isolation (twin_core.twin.diagnostics.balances): a leak or a feed loss is named
    # once its hypothesis has explained the balances best, leaving at most isolation_share
    # unexplained, for isolation_hold_s, without its fit worsening by isolation_drift (a
    # 15 % fuel loss's first half-minute reads as a leak, 0.04 unexplained by one and rising
    # 0.01/s, then 0.5-0.9 as the fuel deficit shows; a 10 % leak leaves 0.10-0.14
    # throughout); it stays named until it leaves isolation_release. The hold is
    # STEAM_LEAK's and FEED_LOSS's persistence: their on-delays are 0 (twin_core/data/alarms)
    isolation_share: float = 0.25
    isolation_release: float = 0.5
    isolation_hold_s: float = 20.0
    isolation_drift: float = 0.08
    isolation_min: float = 0.01  # leak-equivalent: balances smaller than this are not scored
    # an isolated hypothesis whose departure grows beyond this times its size when it was
    # isolated is weighed afresh (a leak on a small feed deficit held as a feed loss)
    isolation_growth: float = 2.0
    # a nominal twin's healthy offset is a line in the (lagged) steam demand, learnt while
    # the balances stay near it; until the load has moved enough (variance ≫ the ridge,
    # load²) the slope is unknown, and up to load_slope_max (leak-equivalent per unit of
    # load: the largest of 100 nominal boilers ±5 % off the model, seed 211, was 0.16)
    # times the load's distance from the loads seen is the boiler's, not a fault's
    load_ridge_offset: float = 0.01
    load_slope_max: float = 0.15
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
    # a saturation is seen once the estimate is beyond the band by saturation_confidence of
    # its own σ (the truth is then out of band, not only the reading), and holds until
    # the estimate is back inside by saturation_hysteresis_sigma of the sensor's σ
    saturation_confidence: float = 1.645  # one-sided 95 %
    saturation_hysteresis_sigma: float = 3.0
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
    calibrated: bool | Sequence[bool] | BoolArray = False,
    **overrides: float,
) -> DiagnosticParams:
    """Detectors for the fleet the filter ``fp`` estimates, with sensors ``specs``.

    The pressure set point defaults to each boiler's nominal working pressure;
    ``calibrated``: the filter's coefficients were fitted to each boiler (one for all, or
    one per boiler).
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
        calibrated=np.broadcast_to(np.asarray(calibrated, dtype=bool), (b,)).copy(),
        rated_steam_t_h=np.array([r.rated_steam_t_h for r in per]),
        level_gain=fp.gain[:, SIG["level_a"]].copy(),
        **overrides,  # type: ignore[arg-type]
    )
