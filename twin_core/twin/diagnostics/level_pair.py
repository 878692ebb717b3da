"""Transmitter agreement: which of the two drum-level transmitters to believe.

δ = EW mean of (A − B) over disagree_tau_s. When |δ| passes ``disagree_mm`` the
transmitter not believed is the one with a sensor fault of its own (stuck, noisy, bad,
out of range), else the one that moved away from its own recent history (|fast − slow
mean|, the slow mean over ref_tau_s) in a way the model's own level did not: a real level
change moves both. A fault of its own found later takes the blame over, but for a reading
at its range end: the level may truly be past it (the feed governor on a drifting
transmitter drains the drum until the healthy one reads at its range end), and that is no
evidence for the transmitter first blamed. It is *biased* if |δ| rose from a third of the
threshold within ``step_onset_s``, else *drifting*. Where neither can be blamed,
``disagree_mm``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from twin_core.model.terms import FloatArray
from twin_core.twin.diagnostics.common import BoolArray, ew
from twin_core.twin.diagnostics.params import DiagnosticParams


@dataclass(frozen=True)
class LevelPairState:
    """(b,) arrays unless noted; times are sensor time."""

    delta: FloatArray  # EW mean of A − B
    model_mm: FloatArray  # the model's level, integrated from its predicted rate
    fast: FloatArray  # (b, 3) EW means of A, B and the model's level (fast)
    slow: FloatArray  # (b, 3) the same, slow (their recent history)
    onset_s: FloatArray  # when |δ| passed a third of the threshold
    blame: NDArray[np.int8]  # −1 none, 0 A, 1 B
    biased: BoolArray  # the blamed transmitter jumped (else it drifts)
    reanchored_s: FloatArray  # when the believed transmitters last changed


@dataclass(frozen=True)
class LevelPairInputs:
    """level_mm, good, own_fault, at_range (b, 2): A's and B's samples, whether each is a
    finite one that arrived, whether each has a sensor fault of its own, and whether that
    fault is its reading at a range end; dt_s (b,), heard (b,):
    each boiler's time since its last samples and whether it has samples now;
    model_rate_mm_s (b,): the drum level's rate the model predicts at the estimate."""

    t_s: float
    dt_s: FloatArray
    heard: BoolArray
    level_mm: FloatArray
    good: BoolArray
    own_fault: BoolArray
    at_range: BoolArray
    model_rate_mm_s: FloatArray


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


def initial_level_pair_state(b: int) -> LevelPairState:
    """Transmitters in agreement, neither blamed."""
    return LevelPairState(
        delta=np.zeros(b),
        model_mm=np.zeros(b),
        fast=np.full((b, 3), np.nan),
        slow=np.full((b, 3), np.nan),
        onset_s=np.full(b, np.nan),
        blame=np.full(b, -1, dtype=np.int8),
        biased=np.zeros(b, dtype=bool),
        reanchored_s=np.full(b, np.nan),
    )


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
    slow = ew(state.slow, lv, dt2, p.ref_tau_s, g3)
    mag = np.abs(delta)
    third = mag >= p.disagree_mm / 3.0
    onset = np.where(third, np.where(np.isnan(state.onset_s), t, state.onset_s), np.nan)
    moved_own = fast - slow
    dep = np.abs(moved_own[:, :2] - moved_own[:, 2:3])  # each transmitter against the model
    fa, fb = x.own_fault[:, 0], x.own_fault[:, 1]
    by_dep = np.where(
        dep[:, 0] - dep[:, 1] > 0.5 * mag, 0, np.where(dep[:, 1] - dep[:, 0] > 0.5 * mag, 1, -1)
    )
    pick = np.where(fa & ~fb, 0, np.where(fb & ~fa, 1, by_dep)).astype(np.int8)
    apart = mag >= p.disagree_mm
    fresh = apart & (state.blame < 0)
    blame = np.where(fresh, pick, state.blame)
    # a fault of its own, found later, takes the blame over (not a reading at its range end)
    ta, tb = fa & ~x.at_range[:, 0], fb & ~x.at_range[:, 1]
    blame = np.where(apart & ta & ~fb, 0, np.where(apart & tb & ~fa, 1, blame))
    blame = np.where(mag < p.disagree_mm / 2.0, -1, blame).astype(np.int8)
    biased = np.where(fresh, (t - onset) <= p.step_onset_s, state.biased)
    reanchored = np.where(blame != state.blame, t, state.reanchored_s)

    # the disagreement, on the transmitter blamed for it unless its own fault explains it
    disagree = np.where(mag >= p.disagree_mm / 2.0, mag, 0.0)
    mine = (blame[:, None] == np.arange(2)) & ~x.own_fault
    bias_mm = np.where(mine & biased[:, None], disagree[:, None], 0.0)
    drift_mm = np.where(mine & ~biased[:, None], disagree[:, None], 0.0)
    # a transmitter is left out when blamed, or faulty on its own while the other is not
    ex_a = (blame == 0) | (fa & ~fb)
    ex_b = ((blame == 1) | (fb & ~fa)) & ~ex_a
    believed = np.where(ex_a, 1, np.where(ex_b, 0, -1)).astype(np.int8)
    new = LevelPairState(delta, model_mm, fast, slow, onset, blame, biased, reanchored)
    return new, LevelPairFindings(
        bias_mm=bias_mm,
        drift_mm=drift_mm,
        disagree_mm=np.where(blame < 0, disagree, 0.0),
        exclude=np.stack([ex_a, ex_b], axis=1),
        believed=believed,
        blamed=blame >= 0,
        reanchored_s=reanchored,
    )
