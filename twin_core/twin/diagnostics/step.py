"""The diagnostics step: every detector family in turn, over one tick.

    state, out = step(state, inputs, params)

Each family is a pure ``new_state, findings = family_step(state, inputs, params)`` over
its own small state; this step gives each boiler its clock, passes each family what the
families before it found, and lays the findings out as the condition values.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Final

import numpy as np
from numpy.typing import NDArray

from twin_core.model.rating import SIGNALS
from twin_core.model.terms import FloatArray
from twin_core.twin.diagnostics.balances import (
    BalanceFindings,
    BalanceInputs,
    BalanceState,
    balance_step,
    initial_balance_state,
)
from twin_core.twin.diagnostics.common import (
    COLUMN,
    CONDITIONS,
    FAST,
    FORECAST_LIMITS,
    GOVERNED,
    HYPOTHESES,
    LEVEL_PAIR,
    PER_FAST,
    PER_SIGNAL,
    SIG,
    BoolArray,
)
from twin_core.twin.diagnostics.fouling import (
    FoulingInputs,
    FoulingState,
    fouling_step,
    initial_fouling_state,
)
from twin_core.twin.diagnostics.governors import (
    GovernorFindings,
    GovernorInputs,
    GovernorState,
    governor_step,
    initial_governor_state,
)
from twin_core.twin.diagnostics.inputs import TickInputs
from twin_core.twin.diagnostics.level_pair import (
    LevelPairFindings,
    LevelPairInputs,
    LevelPairState,
    initial_level_pair_state,
    level_pair_step,
    witness_disturbances,
)
from twin_core.twin.diagnostics.outliers import (
    OutlierFindings,
    OutlierInputs,
    OutlierState,
    initial_outlier_state,
    outlier_step,
)
from twin_core.twin.diagnostics.params import DiagnosticParams
from twin_core.twin.diagnostics.rates import balances, level_rate_mm
from twin_core.twin.diagnostics.secured import (
    SecuredInputs,
    SecuredState,
    initial_secured_state,
    secured_step,
)
from twin_core.twin.diagnostics.sensors import (
    SensorFindings,
    SensorInputs,
    SensorState,
    initial_sensor_state,
    sensor_step,
)

_PAIR: Final = [SIG[s] for s in LEVEL_PAIR]
_VALVES: Final = [SIG[v] for v in GOVERNED]
MEASURED_BY: Final = {"drum_pressure": ("drum_pressure",), "level_est": LEVEL_PAIR}
"""The transmitters each governed variable is read from."""


@dataclass(frozen=True)
class DiagnosticState:
    """Each detector family's memory, and each boiler's clock; times are sensor time."""

    t_s: float
    started_s: float  # when the detectors started
    heard_s: FloatArray  # (b,) each boiler's latest tick with samples: its detectors' clock
    first_heard_s: FloatArray  # (b,) its first tick with samples (NaN: none yet)
    sensors: SensorState
    outliers: OutlierState
    level: LevelPairState
    balances: BalanceState
    fouling: FoulingState
    governors: GovernorState
    secured: SecuredState


def state_arrays(state: DiagnosticState) -> dict[str, FloatArray | float]:
    """Every field of the detectors' memory by name ("t_s", "sensors.last", …): the
    families' states flattened, for comparing two states field by field."""
    out: dict[str, FloatArray | float] = {}
    for f in dataclasses.fields(state):
        v = getattr(state, f.name)
        if dataclasses.is_dataclass(v):
            out.update({f"{f.name}.{g.name}": getattr(v, g.name) for g in dataclasses.fields(v)})
        else:
            out[f.name] = v
    return out


def initial_state(params: DiagnosticParams, t_s: float = 0.0) -> DiagnosticState:
    """Detectors with no history: every signal as if its last value changed at t_s."""
    b = params.pressure_setpoint.shape[0]
    return DiagnosticState(
        t_s=float(t_s),
        started_s=float(t_s),
        heard_s=np.full(b, float(t_s)),
        first_heard_s=np.full(b, np.nan),
        sensors=initial_sensor_state(b, t_s),
        outliers=initial_outlier_state(params, b),
        level=initial_level_pair_state(b, params.am.ns - params.am.n),
        balances=initial_balance_state(b),
        fouling=initial_fouling_state(b),
        governors=initial_governor_state(b),
        secured=initial_secured_state(b),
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
        return self.values[:, COLUMN[name]]


def _governor_inputs(
    x: TickInputs,
    dt: FloatArray,
    heard: BoolArray,
    sf: SensorFindings,
    of: OutlierFindings,
    own_fault: BoolArray,
) -> GovernorInputs:
    """What the governor detectors read: each valve, and whether its governor is blind
    (a sensor of what it regulates at fault)."""
    ip = SIG["drum_pressure"]
    blind = np.stack(
        [own_fault[:, [SIG[s] for s in MEASURED_BY[v]]].any(axis=1) for v in GOVERNED.values()],
        axis=1,
    )
    return GovernorInputs(
        t_s=x.t_s,
        dt_s=dt,
        heard=heard,
        position=sf.last[:, _VALVES],
        ratio=of.ratio[:, _VALVES],
        blind=blind,
        pressure_bar=np.where(sf.stale[:, ip], np.nan, x.pressure_est_bar),
        level_mm=x.level_est_mm,
        pressure_std_bar=x.pressure_std_bar,
        level_std_mm=x.level_std_mm,
    )


def step(
    state: DiagnosticState, x: TickInputs, p: DiagnosticParams
) -> tuple[DiagnosticState, Output]:
    """Advance every detector to ``x.t_s``; see the package docstring."""
    t = x.t_s
    # each boiler's detectors run on its own clock: a tick that brings a boiler nothing
    # (others' samples, maybe at the same fleet time) leaves them where they are, and
    # its next samples weigh for all the time since its last
    heard: BoolArray = np.asarray(x.present.any(axis=1))
    dt = np.where(heard, np.maximum(t - state.heard_s, 0.0), 0.0)  # (b,)
    first = heard & np.isnan(state.first_heard_s)
    first_heard = np.where(first, t, state.first_heard_s)
    # a boiler's sensors start at its first samples: a signal not in them has not been
    # unchanged since the detectors' start (a twin started in mid-voyage: STUCK at once)
    start = np.where(first[:, None], t, state.sensors.changed_at_s)
    sensors, sf = sensor_step(
        dataclasses.replace(state.sensors, changed_at_s=start),
        SensorInputs(t, x.value, x.present, x.age_s, x.out_of_range),
        p,
    )
    outliers, of = outlier_step(
        state.outliers, OutlierInputs(t, dt, x.nu, x.nis, sf.good, sf.diff, sf.at_limit), p
    )
    own_fault = (
        (sf.frozen_s >= p.frozen_s) | of.noisy | (sf.bad_s >= 1.0) | (sf.range_s >= 1.0) | sf.stale
    )
    # the level pair's witness: the model's level rate with the disturbances it holds from
    # before the transmitters parted (the estimate's own take sides once they do)
    n = p.am.n
    witness = x.s.copy()
    witness[:, n:] = witness_disturbances(state.level, x.s[:, n:])
    level, lf = level_pair_step(
        state.level,
        LevelPairInputs(
            t_s=t,
            dt_s=dt,
            heard=heard,
            level_mm=x.value[:, _PAIR],
            good=sf.good[:, _PAIR],
            own_fault=own_fault[:, _PAIR],
            at_range=sf.range_s[:, _PAIR] >= 1.0,
            frozen_s=np.where(sf.stale[:, _PAIR], 0.0, sf.frozen_s[:, _PAIR]),
            model_rate_mm_s=level_rate_mm(p, witness, x.u),
            disturbances=x.s[:, n:],
        ),
        p,
    )
    # the balances rest on the pressure and on both level transmitters agreeing (neither
    # blamed, nor apart with neither to blame)
    fa, fb = own_fault[:, _PAIR[0]], own_fault[:, _PAIR[1]]
    apart = lf.blamed | (lf.disagree_mm > 0)
    sensors_ok = ~own_fault[:, SIG["drum_pressure"]] & ~fa & ~fb & ~apart
    raw, dirs = balances(p, x.s, x.u)
    ro = p.am.roles
    bal, bf = balance_step(
        state.balances,
        BalanceInputs(
            t, dt, heard, raw, dirs, x.u[:, ro.steam], x.u[:, [ro.feed, ro.fuel]], sensors_ok,
            lf.reanchored_s, first_heard,
        ),
        p,
    )  # fmt: skip
    fouling, fouling_pct_h = fouling_step(
        state.fouling,
        FoulingInputs(
            t, state.started_s, dt, heard, first_heard, bf.trend_amounts, bf.trusted,
            bf.valve_open[:, 1], bf.fuel_pct, x.u[:, ro.steam],
        ),
        p,
    )  # fmt: skip
    governors, gf = governor_step(
        state.governors, _governor_inputs(x, dt, heard, sf, of, own_fault), p
    )
    secured, is_secured = secured_step(
        state.secured,
        SecuredInputs(t, sf.last[:, SIG["fuel_valve"]], sf.last[:, SIG["steam_flow"]]),
        p,
    )

    exclude = np.zeros((x.value.shape[0], len(SIGNALS)), dtype=bool)
    exclude[:, _PAIR] = lf.exclude
    new = DiagnosticState(
        t_s=t,
        started_s=state.started_s,
        heard_s=np.where(heard, t, state.heard_s),
        first_heard_s=first_heard,
        sensors=sensors,
        outliers=outliers,
        level=level,
        balances=bal,
        fouling=fouling,
        governors=governors,
        secured=secured,
    )
    values = _values(x, sf, of, lf, bf, fouling_pct_h, gf)
    return new, Output(values, exclude, is_secured, lf.believed, bf.trusted)


_COLS: Final = {
    **{m: [COLUMN[f"{s}.{m}"] for s in SIGNALS] for m in PER_SIGNAL},
    **{m: [COLUMN[f"{s}.{m}"] for s in FAST] for m in PER_FAST},
    **{m: [COLUMN[f"{s}.{m}"] for s in LEVEL_PAIR] for m in ("bias_mm", "drift_mm")},
    **{m: [COLUMN[f"{v}.{m}"] for v in GOVERNED] for m in ("saturated_s", "motion", "error")},
    "fit": [COLUMN[f"process.{h}_fit_pct"] for h in HYPOTHESES],
    "forecast": [COLUMN[f"forecast.{n}_s"] for n in FORECAST_LIMITS],
}
"""The columns of each kind of condition value, in the order its family gives them."""
_MEASURED: Final = ("level_a", "level_b", "drum_pressure")
_FAST: Final = [SIG[s] for s in FAST]


def _values(
    x: TickInputs,
    sf: SensorFindings,
    of: OutlierFindings,
    lf: LevelPairFindings,
    bf: BalanceFindings,
    fouling_pct_h: FloatArray,
    gf: GovernorFindings,
) -> FloatArray:
    """The findings as condition values (b, len(CONDITIONS)), by CONDITIONS."""
    v = np.full((x.value.shape[0], len(CONDITIONS)), np.nan)
    for sig in _MEASURED:
        j = SIG[sig]
        v[:, COLUMN[sig]] = np.where(sf.stale[:, j], np.nan, sf.last[:, j])
    v[:, COLUMN["level_est"]] = x.level_est_mm
    v[:, _COLS["forecast"]] = x.crossing_s
    v[:, _COLS["age_s"]] = x.age_s
    v[:, _COLS["bad_s"]] = sf.bad_s
    v[:, _COLS["range_s"]] = sf.range_s
    v[:, _COLS["frozen_s"]] = np.where(sf.stale, 0.0, sf.frozen_s)
    v[:, _COLS["spikes_per_min"]] = of.spikes[:, _FAST]
    v[:, _COLS["noise_ratio"]] = of.ratio[:, _FAST]
    v[:, _COLS["step"]] = of.step[:, _FAST]
    v[:, _COLS["bias_mm"]] = lf.bias_mm
    v[:, _COLS["drift_mm"]] = lf.drift_mm
    v[:, COLUMN["level.disagree_mm"]] = lf.disagree_mm
    v[:, COLUMN["process.leak_pct"]] = bf.leak_pct
    v[:, COLUMN["process.feed_loss_pct"]] = bf.feed_pct
    v[:, COLUMN["process.fuel_loss_pct"]] = bf.fuel_pct
    v[:, COLUMN["process.fouling_pct_h"]] = fouling_pct_h
    v[:, _COLS["saturated_s"]] = gf.saturated_s
    v[:, _COLS["motion"]] = gf.motion
    v[:, _COLS["error"]] = gf.error
    v[:, _COLS["fit"]] = bf.fit_pct
    v[:, COLUMN["process.unexplained_pct"]] = bf.unexplained_pct
    v[:, COLUMN["process.departure_pct"]] = bf.departure_pct
    return v


def condition_names() -> tuple[str, ...]:
    return CONDITIONS


def select(out: Output, names: Sequence[str]) -> FloatArray:
    """The condition values (b, len(names)) in the order an alarm table reads them."""
    return out.values[:, [COLUMN[n] for n in names]]
