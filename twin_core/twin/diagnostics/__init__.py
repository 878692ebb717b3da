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

``step`` composes one pure step per detector family, each
``new_state, findings = family_step(state, inputs, params)`` over its own small state:

    sensors     stale, bad value, out of range, frozen (per signal)
    outliers    spikes, steps and noise (per signal; a valve's noise ratio is its motion)
    level_pair  the two level transmitters' agreement: which is biased or drifting
    balances    the pressure and level balances: steam leak, feed deficit, fuel deficit
    fouling     the fuel deficit's slow trend
    governors   a saturated governor, a stuck valve
    secured     no fire and no steam for a while

The predictive conditions (``forecast.*_s``) are the forecast's crossing times as given.
``rates`` holds the model's side (its rates and balances at the estimate), ``params`` the
thresholds, ``inputs`` the tick's inputs, ``common`` the condition names. Every public
name is importable from here.
"""

from twin_core.twin.diagnostics.common import (
    CONDITIONS,
    FAST,
    FORECAST_LIMITS,
    GOVERNED,
    IS_VALVE,
    LEVEL_PAIR,
    LEVEL_STATE,
    LIMIT_ALARM,
    PER_FAST,
    PER_SIGNAL,
    BoolArray,
)
from twin_core.twin.diagnostics.inputs import (
    TickInputs,
    crossing_times,
    forecast_limits,
    tick_inputs,
)
from twin_core.twin.diagnostics.params import DiagnosticParams, diagnostic_params
from twin_core.twin.diagnostics.sensors import measurable
from twin_core.twin.diagnostics.step import (
    DiagnosticState,
    Output,
    condition_names,
    initial_state,
    select,
    state_arrays,
    step,
)

__all__ = [
    "CONDITIONS",
    "FAST",
    "FORECAST_LIMITS",
    "GOVERNED",
    "IS_VALVE",
    "LEVEL_PAIR",
    "LEVEL_STATE",
    "LIMIT_ALARM",
    "PER_FAST",
    "PER_SIGNAL",
    "BoolArray",
    "DiagnosticParams",
    "DiagnosticState",
    "Output",
    "TickInputs",
    "condition_names",
    "crossing_times",
    "diagnostic_params",
    "forecast_limits",
    "initial_state",
    "measurable",
    "select",
    "state_arrays",
    "step",
    "tick_inputs",
]
