"""Process balances: a steam leak, a feed deficit, a fuel deficit (a flame failure is the
whole of it).

The two balances the estimate closes (pressure and level rows of ``rates.balances``) stay
observable when the filter trades its disturbances against each other. Their residual r
is split into a steam draw no meter sees (the largest α ≥ 0 that both rows support), then
a feed deficit (level row), then a fuel deficit (pressure row): leak_pct = 100·α (of the
steam input's range), feed_loss_pct and fuel_loss_pct in % of what the valve passes. Each
is smoothed, less the boiler's own healthy offset (model mismatch: taken
``baseline_init_s`` after the boiler's first samples, once the estimate has settled, then
learned while the value stays within ``baseline_band`` of it); until it is taken the
balances are not judged.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from twin_core.model.terms import FloatArray
from twin_core.twin.diagnostics.common import BoolArray, ew
from twin_core.twin.diagnostics.params import DiagnosticParams
from twin_core.twin.diagnostics.rates import explain


@dataclass(frozen=True)
class BalanceState:
    """(b, 2) arrays, leak-equivalent units."""

    residual: FloatArray  # smoothed balances
    baseline: FloatArray  # their learned healthy offsets


@dataclass(frozen=True)
class BalanceInputs:
    """raw (b, 2), dirs (b, 3, 2): the balances and each single fault's signature
    (``rates.balances``); valves (b, 2): the feed and fuel valves' held positions
    [fraction open]; sensors_ok (b,): the pressure and both level transmitters healthy,
    neither blamed; reanchored_s (b,): when the believed transmitters last changed;
    first_heard_s (b,): each boiler's first samples; dt_s, heard (b,): its clock."""

    t_s: float
    dt_s: FloatArray
    heard: BoolArray
    raw: FloatArray
    dirs: FloatArray
    valves: FloatArray
    sensors_ok: BoolArray
    reanchored_s: FloatArray
    first_heard_s: FloatArray


@dataclass(frozen=True)
class BalanceFindings:
    """amounts (b, 3): leak, feed, fuel as fractions (the one fault that explains the
    balances, the others 0); trusted (b,): the balances were judged; valve_open (b, 2):
    feed, fuel open enough to judge their deficit; leak_pct, feed_pct, fuel_pct (b,): the
    condition values (NaN where not judged)."""

    amounts: FloatArray
    trusted: BoolArray
    valve_open: BoolArray
    leak_pct: FloatArray
    feed_pct: FloatArray
    fuel_pct: FloatArray


def initial_balance_state(b: int) -> BalanceState:
    """No balances yet, no healthy offset taken."""
    return BalanceState(np.full((b, 2), np.nan), np.full((b, 2), np.nan))


def balance_step(
    state: BalanceState, x: BalanceInputs, p: DiagnosticParams
) -> tuple[BalanceState, BalanceFindings]:
    t, heard = x.t_s, x.heard
    dt2 = x.dt_s[:, None]
    ok: BoolArray = np.asarray(np.isfinite(x.raw).all(axis=1))
    # (an EW with no history starts at its first value: only on a boiler heard from)
    residual = ew(state.residual, x.raw, dt2, p.residual_tau_s, (ok & heard)[:, None])
    settled = np.isnan(x.reanchored_s) | (t - x.reanchored_s >= p.settle_s)
    # the healthy offset is taken once the estimate has settled (at the boiler's first
    # samples the disturbances are at their priors and the balances read 0, whatever the
    # boiler's own offset), from healthy sensors, then learnt slowly while the balances
    # stay near it
    ready = heard & ok & x.sensors_ok & settled & (t - x.first_heard_s >= p.baseline_init_s)
    base0 = np.where(np.isnan(state.baseline) & ready[:, None], residual, state.baseline)
    dev = residual - base0
    near = np.linalg.norm(dev, axis=1) < p.baseline_band
    baseline = ew(base0, residual, dt2, p.baseline_tau_s, (near & ok & heard)[:, None])
    amounts = explain(dev, x.dirs)  # (b, 3): leak, feed, fuel as fractions
    trusted = x.sensors_ok & settled & ok & np.isfinite(base0).all(axis=1)
    valve_open = x.valves >= p.min_valve
    return BalanceState(residual, baseline), BalanceFindings(
        amounts=amounts,
        trusted=trusted,
        valve_open=valve_open,
        leak_pct=np.where(trusted, 100.0 * amounts[:, 0], np.nan),
        feed_pct=np.where(trusted & valve_open[:, 0], 100.0 * amounts[:, 1], np.nan),
        fuel_pct=np.where(trusted & valve_open[:, 1], 100.0 * amounts[:, 2], np.nan),
    )
