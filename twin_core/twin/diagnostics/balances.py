"""Process balances: a steam leak, a feed deficit, a fuel deficit (a flame failure is the
whole of it).

The two balances the estimate closes (pressure and level rows of ``rates.balances``) stay
observable when the filter trades its disturbances against each other. Their residual r
is split into a steam draw no meter sees (the largest α ≥ 0 that both rows support), then
a feed deficit (level row), then a fuel deficit (pressure row): leak_pct = 100·α (of the
steam input's range), feed_loss_pct and fuel_loss_pct in % of what the valve passes. Each
is smoothed, less the boiler's own healthy offset (model mismatch: taken
``baseline_init_s`` after the boiler's first samples, once the estimate has settled, then
learned while the value stays within ``baseline_band`` of it; 0 for a boiler whose model
was calibrated to it, ``DiagnosticParams.calibrated``); until it is taken the balances
are not judged. A nominal twin's offset is a line in the (lagged) steam demand, since a
boiler off the model departs from it in proportion to its load; until the load has moved
enough for the slope to be learnt, up to ``load_slope_max`` times the load's distance
from the loads seen is the boiler's own slack, and the departure is shrunk by it before
the hypotheses are weighed. The fouling trend reads the departure from a constant
offset (``baseline``), as it regresses the load out itself.

A leak or a feed loss is *isolated* before it is named: each single-fault hypothesis is
scored by the share of the balances it leaves unexplained (``rates.hypotheses``), and the
leak's and the feed loss's condition values are reported only for a hypothesis that has
been the best, explaining all but ``isolation_share`` of them, for ``isolation_hold_s``
(then kept while it explains all but ``isolation_release`` and the departure has not
grown beyond ``isolation_growth`` times its size when it was isolated: a new event is
weighed afresh); otherwise they read 0. The
fuel deficit is reported at once (a flame failure must not wait). A fault whose
signature changes as the boiler responds (a fuel loss's first half-minute looks like a
leak) is not named a leak until it has shown which it is. ``isolated`` and ``share``
(the best's and the runner-up's unexplained shares) say what was decided and how clearly.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from twin_core.model.terms import FloatArray
from twin_core.twin.diagnostics.common import BoolArray, ew, since
from twin_core.twin.diagnostics.params import DiagnosticParams
from twin_core.twin.diagnostics.rates import hypotheses


@dataclass(frozen=True)
class BalanceState:
    """(b, 2) arrays, leak-equivalent units."""

    residual: FloatArray  # smoothed balances
    baseline: FloatArray  # their learnt healthy offsets, a constant (for the fouling trend)
    candidate: FloatArray  # (b,) the hypothesis best explaining them (0-2; NaN: none)
    candidate_since_s: FloatArray  # (b,) since when it has (NaN: none)
    candidate_min: FloatArray  # (b,) the least share it has left unexplained since
    isolated_size: FloatArray  # (b,) |departure| when the one isolated was (NaN: none)
    load_lag: FloatArray  # (b,) the steam demand through fouling_load_lag_s
    ew_xx: FloatArray  # (b, 2, 2) EW sums x·xᵀ of x = [1, load_lag] of the healthy offset …
    ew_xy: FloatArray  # (b, 2, 2) … and x·rᵀ: the offset as a line in the load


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
    steam: FloatArray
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
    trend_amounts: FloatArray  # (b, 3) the same from the constant offset (fouling's)
    trusted: BoolArray
    valve_open: BoolArray
    isolated: FloatArray  # (b,) the hypothesis named (0 leak, 1 feed, 2 fuel; NaN: none)
    share: FloatArray  # (b, 2) the unexplained share of the best and the runner-up
    fit_pct: FloatArray  # (b, 3) leak, feed, fuel: % of the departure each explains (NaN: none)
    unexplained_pct: FloatArray  # (b,) a departure none explains by half, % (0: none; NaN)
    departure_pct: FloatArray  # (b,) the same of a calibrated boiler only (NaN elsewhere)
    leak_pct: FloatArray
    feed_pct: FloatArray
    fuel_pct: FloatArray


def initial_balance_state(b: int) -> BalanceState:
    """No balances yet, no healthy offset taken."""
    nan = np.full((b, 2), np.nan)
    none = np.full(b, np.nan)
    sums = np.full((b, 2, 2), np.nan)
    return BalanceState(
        nan, nan.copy(), none, none.copy(), none.copy(), none.copy(), none.copy(), sums,
        sums.copy(),
    )  # fmt: skip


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
    # a calibrated boiler's healthy offset is its fitted model's, 0: what it reads once
    # settled is already a departure (a leak present at the twin's start among them)
    taken = np.where(p.calibrated[:, None], 0.0, residual)
    # the fouling trend's offset: a constant, learnt while the balances stay near it (the
    # trend regresses the load out itself, diagnostics.fouling)
    const0 = np.where(np.isnan(state.baseline) & ready[:, None], taken, state.baseline)
    trend_dev = residual - const0
    near_const = np.linalg.norm(trend_dev, axis=1) < p.baseline_band
    baseline = ew(const0, residual, dt2, p.baseline_tau_s, (near_const & ok & heard)[:, None])
    # the leak's and the feed loss's offset: a nominal twin's is a line in the load (the
    # boiler's coefficients off the model's); a calibrated boiler's is 0 at every load
    # (its load column is 0)
    load_lag = ew(state.load_lag, x.steam, x.dt_s, p.fouling_load_lag_s, heard)
    xr = np.stack([np.ones_like(load_lag), np.where(p.calibrated, 0.0, load_lag)], axis=1)
    first = np.isnan(state.ew_xx[:, 0, 0]) & ready
    outer = xr[:, :, None] * xr[:, None, :]
    xx0 = np.where(first[:, None, None], outer, state.ew_xx)
    xy0 = np.where(first[:, None, None], xr[:, :, None] * taken[:, None, :], state.ew_xy)
    base0, slack = _offset(xx0, xy0, xr, p)
    dev = residual - base0
    # the part of the departure a load far from those the offset was learnt at may be
    # (the slope not yet learnt) is the boiler's, not a fault's
    size0 = np.linalg.norm(dev, axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):
        shrink = np.where(size0 > 0, np.maximum(1.0 - slack / size0, 0.0), 0.0)
    near = size0 < p.baseline_band + slack
    learn = (near & ok & heard & np.isfinite(xx0[:, 0, 0]))[:, None, None]
    wl = (1.0 - np.exp(-x.dt_s / p.baseline_tau_s))[:, None, None]
    ew_xx = np.where(learn, xx0 + wl * (outer - xx0), xx0)
    ew_xy = np.where(learn, xy0 + wl * (xr[:, :, None] * residual[:, None, :] - xy0), xy0)
    dev = dev * shrink[:, None]
    amounts, share = hypotheses(dev, x.dirs)  # (b, 3): leak, feed, fuel as fractions
    trend_amounts = hypotheses(trend_dev, x.dirs)[0]
    trusted = x.sensors_ok & settled & ok & np.isfinite(base0).all(axis=1)
    valve_open = x.valves >= p.min_valve
    scored = trusted & (np.linalg.norm(dev, axis=1) >= p.isolation_min) & np.isfinite(share).all(1)
    size = np.linalg.norm(dev, axis=1)
    cand, cand_since, cand_min, isolated, ranked, iso_size = _isolate(
        state, share, scored, size, heard, t, p
    )
    named = np.arange(3)[None, :] == isolated[:, None]  # NaN matches no column
    with np.errstate(invalid="ignore"):  # NaN: not scored
        unexplained = scored & (ranked[:, 0] > p.isolation_share)
    size_pct = 100.0 * size / np.sqrt(2.0)  # a leak α reads (α, α)
    unexplained_size = np.where(unexplained, size_pct, 0.0)
    shown = np.where(named, amounts, 0.0)
    new_state = BalanceState(
        residual, baseline, cand, cand_since, cand_min, iso_size, load_lag, ew_xx, ew_xy
    )
    return new_state, BalanceFindings(
        amounts=amounts,
        trend_amounts=trend_amounts,
        trusted=trusted,
        valve_open=valve_open,
        isolated=isolated,
        share=ranked,
        fit_pct=np.where(scored[:, None], 100.0 * (1.0 - share), np.nan),
        unexplained_pct=np.where(trusted, unexplained_size, np.nan),
        # from a model fitted to this boiler, such a departure is evidence (a drifting
        # pressure transmitter, or the boiler no longer as calibrated); from the nominal
        # model it is as often the boiler's own load-dependent mismatch, so not judged
        departure_pct=np.where(trusted & p.calibrated, unexplained_size, np.nan),
        leak_pct=np.where(trusted, 100.0 * shown[:, 0], np.nan),
        feed_pct=np.where(trusted & valve_open[:, 0], 100.0 * shown[:, 1], np.nan),
        # a fuel deficit at once, isolated or not: FLAME_FAILURE (critical) reads it, and the
        # fouling trend; it is never the best explanation of a leak's or a feed loss's balances
        fuel_pct=np.where(trusted & valve_open[:, 1], 100.0 * amounts[:, 2], np.nan),
    )


def _offset(
    xx: FloatArray, xy: FloatArray, xr: FloatArray, p: DiagnosticParams
) -> tuple[FloatArray, FloatArray]:
    """The healthy offset (b, 2) at the load of ``xr`` (b, 2: [1, load]) from the EW sums
    of the line in the load, and its slack (b,): how far the offset may be from that line
    there because its slope is not yet known, load_slope_max times the load's distance
    from the mean load seen, by the share the ridge (load_ridge_offset: a prior of no
    slope) still holds of the slope."""
    n0 = np.maximum(xx[:, 0, 0], 1e-12)
    m = xx / n0[:, None, None]
    coef = np.linalg.solve(m + np.diag([1e-9, p.load_ridge_offset]), xy / n0[:, None, None])
    base: FloatArray = np.einsum("bi,bir->br", xr, coef)
    mean = m[:, 0, 1]
    var = np.maximum(m[:, 1, 1] - mean**2, 0.0)
    held = p.load_ridge_offset / (var + p.load_ridge_offset)
    slack: FloatArray = p.load_slope_max * np.abs(xr[:, 1] - mean) * held
    return base, np.nan_to_num(slack, nan=0.0)


def _isolate(
    state: BalanceState,
    share: FloatArray,
    scored: BoolArray,
    size: FloatArray,
    heard: BoolArray,
    t: float,
    p: DiagnosticParams,
) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray, FloatArray, FloatArray]:
    """The candidate hypothesis, since when and its least unexplained share since, the one
    isolated, the best's and runner-up's unexplained shares (b, 2), and the departure's
    size (b,) when the one isolated was.

    A candidate is isolated once it has been the best for isolation_hold_s, leaving at most
    isolation_share unexplained and its fit not worsening by more than isolation_drift
    from its best (a signature turning away from it, as a fuel loss's does from a leak's,
    starts its clock again); an isolated one holds while it leaves at most
    isolation_release unexplained, and while the departure has not grown beyond
    isolation_growth times its size when it was isolated: a departure that grows so is a
    new event (a leak on top of a small feed deficit), weighed afresh over its own hold.
    ``scored``: the boilers whose balances are judged and depart enough from their
    healthy offset to be scored; ``size`` (b,): |departure|; ``heard`` (b,): the boilers
    whose own tick this is."""
    s = np.where(scored[:, None], share, np.inf)
    best = np.argmin(s, axis=1)
    sb = np.take_along_axis(s, best[:, None], axis=1)[:, 0]
    ranked = np.sort(np.where(scored[:, None], share, np.nan), axis=1)[:, :2]
    same = best == state.candidate  # False where there was none
    held = same & (t - state.candidate_since_s >= p.isolation_hold_s)
    with np.errstate(invalid="ignore"):  # NaN: none isolated
        grown = size > p.isolation_growth * state.isolated_size
    was_isolated = held & ~grown
    least = np.where(same, np.fmin(state.candidate_min, sb), sb)
    with np.errstate(invalid="ignore"):  # inf − inf where a boiler is not scored
        steady = was_isolated | (sb - least <= p.isolation_drift)
    good = scored & (sb <= np.where(was_isolated, p.isolation_release, p.isolation_share))
    keep = same & steady & ~grown
    cand = np.where(good, best.astype(np.float64), np.nan)
    cand_since = since(np.where(keep, state.candidate_since_s, np.nan), good, t)
    cand_min = np.where(good, np.where(keep, least, sb), np.nan)
    isolated = np.where(good & (t - cand_since >= p.isolation_hold_s), cand, np.nan)
    # the size at isolation is taken from a boiler's own tick (heard): isolated in another
    # boiler's tick at the same time, before its own samples are applied, it waits for them
    iso_size = np.where(
        np.isfinite(isolated),
        np.where(
            was_isolated & np.isfinite(state.isolated_size),
            state.isolated_size,
            np.where(heard, size, np.nan),
        ),
        np.nan,
    )
    return cand, cand_since, cand_min, isolated, ranked, iso_size
