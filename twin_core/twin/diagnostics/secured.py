"""Secured: no fire and no steam for a while (level alarms are suppressed by design)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from twin_core.model.terms import FloatArray
from twin_core.twin.diagnostics.common import BoolArray, since
from twin_core.twin.diagnostics.params import DiagnosticParams


@dataclass(frozen=True)
class SecuredState:
    secured_since_s: FloatArray  # (b,) since when fuel and steam are off (NaN: they are not)


@dataclass(frozen=True)
class SecuredInputs:
    """The latest samples (b,): fuel valve [% open] and steam flow [t/h]."""

    t_s: float
    fuel_valve_pct: FloatArray
    steam_t_h: FloatArray


def initial_secured_state(b: int) -> SecuredState:
    return SecuredState(np.full(b, np.nan))


def secured_step(
    state: SecuredState, x: SecuredInputs, p: DiagnosticParams
) -> tuple[SecuredState, BoolArray]:
    """The new state and whether each boiler is secured (b,)."""
    steam_pct = 100.0 * x.steam_t_h / p.rated_steam_t_h
    quiet = (x.fuel_valve_pct <= p.secured_fuel_pct) & (steam_pct <= p.secured_steam_pct)
    secured_since = since(state.secured_since_s, quiet, x.t_s)
    secured = ~np.isnan(secured_since) & (x.t_s - secured_since >= p.secured_after_s)
    return SecuredState(secured_since), secured
