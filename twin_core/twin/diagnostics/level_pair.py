"""Transmitter agreement: which of the two drum-level transmitters to believe.

δ = EW mean of (A − B) over disagree_tau_s. When |δ| passes ``disagree_mm`` the
transmitter not believed is the one with a sensor fault of its own (stuck, noisy, bad,
out of range), else the one the model's own level says is wrong (below). A fault of its
own found later takes the blame over, but for a reading at its range end: the level may
truly be past it (the feed governor on a drifting transmitter drains the drum until the
healthy one reads at its range end), and that is no evidence for the transmitter first
blamed. It is *biased* if |δ| rose from a third of the threshold to the threshold within
``step_onset_s``, else *drifting*. Where neither can be blamed, ``disagree_mm``.

Which one is wrong is a choice between two hypotheses, "A is at fault" and "B is at
fault", weighed against a witness that neither may sway: the model's level, integrated
from the feed and steam flows with the disturbances the estimate had *before* the
transmitters parted (``held``, taken while |δ| is under a third of the threshold). From
the moment they part (|δ| passes a third of the threshold), each hypothesis predicts the
model's level to move as the transmitter it believes does, times a gain within
1 ± ``witness_gain_spread`` (the model's own error: on the bench its level moved 0.3-1.2
times the true level in the first minute of a drift); ``hypothesis_residuals`` is how far
the model's level is outside each range. A hypothesis *leads* when its residual is less
than the other's by ``pair_margin`` of how far the two transmitters parted plus half a
reading's noise σ, and it is believed once it has led for ``pair_hold_s`` (the balances'
isolation holds likewise, diagnostics.balances), or at once where it leads by
``pair_margin_strong`` of the parting more (a jump of one transmitter: a 40 mm bias of A is
left out within half a second, as before; held 3 s, the filter took it in meanwhile and
PRED_LALL and PRED_PAL followed). The feed governor acts on A, so when A
drifts the true level (B) moves and A does not; only the flows tell this from a drift of B.

Why the disturbances are held: the estimate's own are learned from both transmitters, so
once they disagree they take sides; the filter re-acquires one transmitter and then the
other, and its feed-gain estimate runs away (seed 11, a drift of A at 0.5 mm/s: g_feed
0.99 → 2.75 within 5 s, 55 s after the onset; the model's level then rose 90 mm while the
true level fell, and healthy B was blamed, LT_B_DRIFT). With the disturbances held, the
model's level fell 28 mm by then, as B did. Why since the parting, not against a 120 s
history as before: in a load ramp the model's level departs from the truth before the
fault shows, and that departure is no evidence about the fault. Before: the healthy B was
named for a drift of A in 11 of 144 runs of seeds 11-13 and 10 of 80 of seeds 14-15
(held out); figures of the present rule in docs/alarms.md. Its limit: in a load ramp the
model's level can move 0.6 mm/s off the truth for a minute (seed 13, the ramp into the
first sea leg), more than a 0.5 mm/s drift, and then the witness is wrong.

A stuck transmitter and a biased one both part from the other; they are told apart by
the noise a live transmitter shows. While the blamed transmitter's reading has not
changed since the disagreement began (a live one with the specified noise changes within
a few samples) and its frozen test (``frozen_s``) has not yet decided, neither its bias
nor its drift is named: the stuck hypothesis explains a reading that does not move, and
a bias does not. Before, a stuck A was named LT_A_BIAS 2 s before LT_A_STUCK (2 of 9
runs of bench/fault_table.py).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from twin_core.model.terms import FloatArray
from twin_core.twin.diagnostics.common import SIG, BoolArray, ew
from twin_core.twin.diagnostics.params import DiagnosticParams

_LEVELS = [SIG["level_a"], SIG["level_b"]]


@dataclass(frozen=True)
class LevelPairState:
    """(b,) arrays unless noted; times are sensor time."""

    delta: FloatArray  # EW mean of A − B
    model_mm: FloatArray  # the model's level, integrated from its predicted rate
    fast: FloatArray  # (b, 3) EW means of A, B and the model's level
    ref: FloatArray  # (b, 3) the same when the transmitters parted (NaN: they agree)
    onset_s: FloatArray  # when |δ| passed a third of the threshold
    apart_s: FloatArray  # when |δ| then passed the threshold
    lead: NDArray[np.int8]  # the hypothesis leading: −1 none, 0 A at fault, 1 B at fault
    lead_since_s: FloatArray
    blame: NDArray[np.int8]  # −1 none, 0 A, 1 B
    biased: BoolArray  # the blamed transmitter jumped (else it drifts)
    reanchored_s: FloatArray  # when the believed transmitters last changed
    held: FloatArray  # (b, k) the estimate's disturbances while the pair last agreed


@dataclass(frozen=True)
class LevelPairInputs:
    """level_mm, good, own_fault, at_range, frozen_s (b, 2): A's and B's samples, whether
    each is a finite one that arrived, whether each has a sensor fault of its own, whether
    that fault is its reading at a range end, and how long each reading has not changed;
    dt_s (b,), heard (b,): each boiler's time since its last samples and whether it has
    samples now; model_rate_mm_s (b,): the drum level's rate the model predicts at the
    estimate with the disturbances ``witness_disturbances`` gives; disturbances (b, k):
    the estimate's own."""

    t_s: float
    dt_s: FloatArray
    heard: BoolArray
    level_mm: FloatArray
    good: BoolArray
    own_fault: BoolArray
    at_range: BoolArray
    frozen_s: FloatArray
    model_rate_mm_s: FloatArray
    disturbances: FloatArray


@dataclass(frozen=True)
class LevelPairFindings:
    """bias_mm, drift_mm (b, 2): the disagreement, on the transmitter blamed for it (as a
    jump or a drift); disagree_mm (b,): where neither is blamed; exclude (b, 2): which to
    leave out of the estimate; believed (b,): 0 A, 1 B, −1 both; blamed (b,): one is;
    reanchored_s (b,): when the blame last changed."""

    bias_mm: FloatArray
    drift_mm: FloatArray
    disagree_mm: FloatArray
    exclude: BoolArray
    believed: NDArray[np.int8]
    blamed: BoolArray
    reanchored_s: FloatArray


def initial_level_pair_state(b: int, k: int) -> LevelPairState:
    """Transmitters in agreement, neither blamed; ``k`` disturbances, none held yet."""
    return LevelPairState(
        delta=np.zeros(b),
        model_mm=np.zeros(b),
        fast=np.full((b, 3), np.nan),
        ref=np.full((b, 3), np.nan),
        onset_s=np.full(b, np.nan),
        apart_s=np.full(b, np.nan),
        lead=np.full(b, -1, dtype=np.int8),
        lead_since_s=np.full(b, np.nan),
        blame=np.full(b, -1, dtype=np.int8),
        biased=np.zeros(b, dtype=bool),
        reanchored_s=np.full(b, np.nan),
        held=np.full((b, k), np.nan),
    )


def witness_disturbances(state: LevelPairState, disturbances: FloatArray) -> FloatArray:
    """The disturbances (b, k) the model's level is predicted with: those held from
    before the transmitters parted, or the estimate's own where none are held."""
    out: FloatArray = np.where(np.isnan(state.held), disturbances, state.held)
    return out


def hypothesis_residuals(change: FloatArray, spread: float) -> FloatArray:
    """How badly each hypothesis explains the model's level: ``change`` (b, 3) is how far
    A, B and the model's level moved since the transmitters parted; under "A is at fault"
    the true level is B's, and the model's change should be B's times a gain within
    1 ± ``spread`` (the model's own error over the contest); under "B is at fault", A's.
    The residuals (b, 2) are the model's distance from those ranges (mm): [A at fault, B
    at fault]."""
    lo, hi = 1.0 - spread, 1.0 + spread
    model = change[:, 2:3]
    truth = change[:, [1, 0]]  # the transmitter each hypothesis believes
    a, b = np.minimum(lo * truth, hi * truth), np.maximum(lo * truth, hi * truth)
    out: FloatArray = np.maximum(a - model, 0.0) + np.maximum(model - b, 0.0)
    return out


def level_pair_step(
    state: LevelPairState, x: LevelPairInputs, p: DiagnosticParams
) -> tuple[LevelPairState, LevelPairFindings]:
    t, dt = x.t_s, x.dt_s
    dt2 = dt[:, None]
    both = x.good[:, 0] & x.good[:, 1]
    delta = ew(state.delta, x.level_mm[:, 0] - x.level_mm[:, 1], dt, p.disagree_tau_s, both)
    model_mm = state.model_mm + x.model_rate_mm_s * dt
    lv = np.concatenate([x.level_mm, model_mm[:, None]], axis=1)
    g3 = np.concatenate([x.good, x.heard[:, None]], axis=1)
    fast = ew(state.fast, lv, dt2, p.disagree_tau_s, g3)
    mag = np.abs(delta)
    third = mag >= p.disagree_mm / 3.0
    starts = third & np.isnan(state.onset_s)
    onset = np.where(third, np.where(starts, t, state.onset_s), np.nan)
    # A's, B's and the model's levels when the transmitters parted
    ref = np.where(third[:, None], np.where(starts[:, None], fast, state.ref), np.nan)
    resid = hypothesis_residuals(fast - ref, p.witness_gain_spread)
    fa, fb = x.own_fault[:, 0], x.own_fault[:, 1]
    # a hypothesis leads when it explains the model's level better by a share of how far
    # the two parted and by a reading's noise; it is believed once it has led for a while
    parted = np.abs(fast[:, 0] - ref[:, 0] - fast[:, 1] + ref[:, 1])
    margin = p.pair_margin * parted + 0.5 * p.noise_std[_LEVELS].mean()
    lead = np.where(
        resid[:, 1] - resid[:, 0] > margin, 0, np.where(resid[:, 0] - resid[:, 1] > margin, 1, -1)
    ).astype(np.int8)
    kept = (lead >= 0) & (lead == state.lead)
    lead_since = np.where(kept, state.lead_since_s, np.where(lead >= 0, t, np.nan))
    # … or at once where it explains it by far better (a jump of one transmitter)
    strong = np.abs(resid[:, 1] - resid[:, 0]) > margin + p.pair_margin_strong * parted
    held_long = (lead >= 0) & ((t - lead_since >= p.pair_hold_s) | strong)
    by_dep = np.where(held_long, lead, -1)
    pick = np.where(fa & ~fb, 0, np.where(fb & ~fa, 1, by_dep)).astype(np.int8)
    apart = mag >= p.disagree_mm
    fresh = apart & (state.blame < 0)
    blame = np.where(fresh, pick, state.blame)
    # a fault of its own, found later, takes the blame over (not a reading at its range end)
    ta, tb = fa & ~x.at_range[:, 0], fb & ~x.at_range[:, 1]
    blame = np.where(apart & ta & ~fb, 0, np.where(apart & tb & ~fa, 1, blame))
    blame = np.where(mag < p.disagree_mm / 2.0, -1, blame).astype(np.int8)
    apart_s = np.where(third, np.where(np.isnan(state.apart_s) & apart, t, state.apart_s), np.nan)
    biased = np.where(fresh, (apart_s - onset) <= p.step_onset_s, state.biased)
    reanchored = np.where(blame != state.blame, t, state.reanchored_s)

    # the witness's disturbances are held from the last tick the pair agreed
    agreed = ~third & (blame < 0) & x.heard
    held = np.where(agreed[:, None], x.disturbances, state.held)

    # the disagreement, on the transmitter blamed for it unless its own fault explains it,
    # or may yet: a reading frozen since the disagreement began is the stuck test's to name
    disagree = np.where(mag >= p.disagree_mm / 2.0, mag, 0.0)
    undecided = (x.frozen_s > (t - onset)[:, None]) & (x.frozen_s < p.frozen_s)
    mine = (blame[:, None] == np.arange(2)) & ~x.own_fault & ~undecided
    bias_mm = np.where(mine & biased[:, None], disagree[:, None], 0.0)
    drift_mm = np.where(mine & ~biased[:, None], disagree[:, None], 0.0)
    # a transmitter is left out when blamed, or faulty on its own while the other is not
    ex_a = (blame == 0) | (fa & ~fb)
    ex_b = ((blame == 1) | (fb & ~fa)) & ~ex_a
    believed = np.where(ex_a, 1, np.where(ex_b, 0, -1)).astype(np.int8)
    new = LevelPairState(
        delta,
        model_mm,
        fast,
        ref,
        onset,
        apart_s,
        lead,
        lead_since,
        blame,
        biased,
        reanchored,
        held,
    )
    return new, LevelPairFindings(
        bias_mm=bias_mm,
        drift_mm=drift_mm,
        disagree_mm=np.where(blame < 0, disagree, 0.0),
        exclude=np.stack([ex_a, ex_b], axis=1),
        believed=believed,
        blamed=blame >= 0,
        reanchored_s=reanchored,
    )
