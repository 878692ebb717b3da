"""The ISA-18.2 / IEC 62682 lifecycle of every alarm of every boiler: the bank of their
states (``AlarmBank``), the per-tick evaluation of the condition values with hysteresis,
delays, shelving expiry, suppression by design (while the boiler is secured, and while
an alarm named in ``suppressed_by`` is active: PRED_PAL while PAL is) and first-out, and
the ``Transition``s a change publishes. The per-tick path has no Python loop over
boilers or alarms."""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field, replace
from types import MappingProxyType
from typing import Final

import numpy as np
from numpy.typing import NDArray

from twin_core.twin.alarms.definitions import (
    AlarmError,
    AlarmTable,
    BoolArray,
    FloatArray,
    IntArray,
)

# annunciation states (the bank's ``state`` codes)
NORMAL, UNACK, ACKED, RTN_UNACK = 0, 1, 2, 3
ANNUNCIATION: Final[tuple[str, ...]] = ("normal", "unack", "acked", "rtn_unack")
MODES: Final[tuple[str, ...]] = ("shelved", "suppressed", "out_of_service")
STATES: Final[tuple[str, ...]] = ANNUNCIATION + MODES
"""Every published state: the schema's AlarmState literal, in the same order."""


# -- the bank (state) -------------------------------------------------------------------


@dataclass(frozen=True)
class Operator:
    """Who did what to one alarm last: acknowledged, shelved or removed it from service."""

    user: str
    comment: str | None
    t_s: float
    action: str


@dataclass(frozen=True)
class AlarmBank:
    """The state of every alarm of every boiler, (b, a) arrays.

    state: annunciation code (NORMAL, UNACK, ACKED, RTN_UNACK); active: the debounced
    condition; pending_since_s: when the raw condition started to differ from ``active``
    (NaN: it does not); shelved_until_s (NaN: not shelved); out_of_service; suppressed
    (by design, at the last evaluation); since_s: time of the last published change;
    first_out; value: the condition value at the last evaluation; last_active_s: when the
    boiler's latest activation happened (b,), for first-out; evidence (b, e): the condition
    values the messages show (``AlarmTable.evidence_column``) at the last evaluation.
    ``operators`` holds the last operator action per (boiler, alarm).
    """

    state: IntArray
    active: BoolArray
    pending_since_s: FloatArray
    shelved_until_s: FloatArray
    out_of_service: BoolArray
    suppressed: BoolArray
    since_s: FloatArray
    first_out: BoolArray
    value: FloatArray
    last_activation_s: FloatArray
    evidence: FloatArray
    operators: Mapping[tuple[int, int], Operator] = field(
        default_factory=lambda: MappingProxyType({})
    )

    @property
    def shelved(self) -> BoolArray:
        return ~np.isnan(self.shelved_until_s)

    def published(self) -> NDArray[np.int8]:
        """The published state code (b, a): index into STATES."""
        code = self.state.astype(np.int8)
        code = np.where(self.suppressed, np.int8(STATES.index("suppressed")), code)
        code = np.where(self.shelved, np.int8(STATES.index("shelved")), code)
        return np.where(self.out_of_service, np.int8(STATES.index("out_of_service")), code)


def initial_bank(table: AlarmTable, t_s: float = 0.0) -> AlarmBank:
    """Every alarm normal, in service, nothing pending."""
    shape = (table.batch, len(table.defs))
    f = np.zeros(shape, dtype=bool)
    nan = np.full(shape, np.nan)
    return AlarmBank(
        state=np.zeros(shape, dtype=np.int8),
        active=f,
        pending_since_s=nan,
        shelved_until_s=nan.copy(),
        out_of_service=f.copy(),
        suppressed=f.copy(),
        since_s=np.full(shape, float(t_s)),
        first_out=f.copy(),
        value=nan.copy(),
        last_activation_s=np.full(table.batch, -np.inf),
        evidence=np.full((table.batch, len(table.evidence_column)), np.nan),
    )


@dataclass(frozen=True)
class Transition:
    """One published change of one alarm of one boiler; the shell turns it into an
    AlarmEvent (same field names) after journaling it.

    cause: "condition" (the process), "ack", "shelve", "unshelve", "shelve_expired",
    "remove_from_service", "return_to_service", "suppress", "unsuppress".
    """

    boiler: int
    alarm: str
    state: str
    previous: str
    priority: str
    kind: str
    message: str
    t_s: float
    cause: str
    value: float | None = None
    limit: float | None = None
    user: str | None = None
    comment: str | None = None
    first_out: bool = False
    shelved_until_s: float | None = None

    @property
    def is_activation(self) -> bool:
        """A new alarm for the operator: into unack from normal or rtn_unack."""
        return self.state == "unack" and self.previous in ("normal", "rtn_unack", *MODES)


def finite_or_none(x: float) -> float | None:
    return float(x) if math.isfinite(x) else None


def evidence_of(table: AlarmTable, bank: AlarmBank, boiler: int, alarm: int) -> dict[str, float]:
    """The evidence one alarm's message shows, by placeholder, at the last evaluation."""
    row = bank.evidence[boiler]
    return {name: float(row[k]) for name, k in table.evidence[alarm]}


def transitions(
    table: AlarmTable,
    old: AlarmBank,
    new: AlarmBank,
    t_s: float,
    causes: NDArray[np.int8],
    user: str | None = None,
    comment: str | None = None,
) -> list[Transition]:
    before, after = old.published(), new.published()
    changed = np.argwhere((before != after) | (causes == CAUSES.index("shelve")))
    out: list[Transition] = []
    for i, j in changed:
        d = table.defs[j]
        value, limit = finite_or_none(float(new.value[i, j])), float(table.setpoint[i, j])
        shown = evidence_of(table, new, int(i), int(j))
        cause = CAUSES[int(causes[i, j])]
        until = new.shelved_until_s[i, j]
        out.append(
            Transition(
                boiler=int(i),
                alarm=d.tag,
                state=STATES[int(after[i, j])],
                previous=STATES[int(before[i, j])],
                priority=d.priority,
                kind=d.kind,
                message=d.text(value, limit, shown),
                t_s=float(t_s),
                cause=cause,
                value=value,
                limit=limit,
                user=user,
                comment=comment,
                first_out=bool(new.first_out[i, j]),
                shelved_until_s=finite_or_none(float(until)),
            )
        )
    return out


CAUSES: Final[tuple[str, ...]] = (
    "condition",
    "ack",
    "shelve",
    "unshelve",
    "shelve_expired",
    "remove_from_service",
    "return_to_service",
    "suppress",
    "unsuppress",
)


# -- the per-tick evaluation ------------------------------------------------------------


def raw_condition(table: AlarmTable, values: FloatArray, active: BoolArray) -> BoolArray:
    """The condition with hysteresis (b, a): past the set point, or, for an alarm already
    active, not yet back past set point ∓ deadband. NaN values keep ``active``."""
    v = values[:, table.column]
    # d > 0 means "beyond the set point" in the alarm's direction
    d = table.sign * (v - table.setpoint) + np.where(active, table.deadband, 0.0)
    beyond = np.where(table.strict, d > 0.0, d >= 0.0)
    out: BoolArray = np.where(np.isnan(v), active, beyond)
    return out


def evaluate(
    table: AlarmTable,
    bank: AlarmBank,
    values: FloatArray,
    t_s: float,
    secured: BoolArray | None = None,
) -> tuple[AlarmBank, list[Transition]]:
    """Advance every alarm to sensor time ``t_s`` given the condition values (b, k) in the
    order of ``table.signals`` and whether each boiler is secured (b,)."""
    b, a = bank.state.shape
    if values.shape != (b, len(table.signals)):
        raise AlarmError("values", f"shape {values.shape}, expected {(b, len(table.signals))}")
    t = float(t_s)
    raw = raw_condition(table, values, bank.active)
    # on/off delays: the raw condition must differ from the debounced one for the delay
    differs = raw != bank.active
    pending = np.where(
        differs, np.where(np.isnan(bank.pending_since_s), t, bank.pending_since_s), np.nan
    )
    delay = np.where(raw, table.on_delay_s, table.off_delay_s)
    flip = differs & (t - pending >= delay - 1e-9)
    active = np.where(flip, raw, bank.active)
    pending = np.where(flip, np.nan, pending)
    rose, fell = flip & active, flip & ~active

    # shelving expires
    expired = bank.shelved & (bank.shelved_until_s <= t + 1e-9)
    shelved_until = np.where(expired, np.nan, bank.shelved_until_s)
    sec = np.zeros(b, dtype=bool) if secured is None else np.asarray(secured, dtype=bool)
    suppressed = sec[:, None] & table.suppressible[None, :]
    # designed suppression by another alarm's condition (after its delays, this tick)
    np.logical_or.at(suppressed.T, table.suppressed_of, active.T[table.suppressor])
    hidden_before = bank.shelved | bank.out_of_service | bank.suppressed
    hidden = ~np.isnan(shelved_until) | bank.out_of_service | suppressed
    revealed = hidden_before & ~hidden

    # the annunciation state: hidden alarms are held at normal; a revealed one is
    # re-annunciated if its condition is active
    s = bank.state
    s = np.where(rose & (s != ACKED), UNACK, s)
    s = np.where(fell & (s == UNACK), RTN_UNACK, s)
    s = np.where(fell & (s == ACKED), NORMAL, s)
    s = np.where(revealed, np.where(active, UNACK, NORMAL), s)
    s = np.where(hidden, NORMAL, s).astype(np.int8)
    activated = (s == UNACK) & (bank.state != UNACK) & ~hidden

    first_out, last_act = _first_out(table, bank, activated, s, t)
    causes = np.zeros((b, a), dtype=np.int8)
    causes = np.where(expired, CAUSES.index("shelve_expired"), causes)
    causes = np.where(suppressed & ~bank.suppressed, CAUSES.index("suppress"), causes)
    causes = np.where(~suppressed & bank.suppressed, CAUSES.index("unsuppress"), causes)
    new = replace(
        bank,
        state=s,
        active=active,
        pending_since_s=pending,
        shelved_until_s=shelved_until,
        suppressed=suppressed,
        first_out=first_out,
        value=values[:, table.column].astype(np.float64),
        last_activation_s=last_act,
        evidence=values[:, table.evidence_column].astype(np.float64),
    )
    changed = new.published() != bank.published()
    new = replace(new, since_s=np.where(changed, t, bank.since_s))
    return new, transitions(table, bank, new, t, causes.astype(np.int8))


def _first_out(
    table: AlarmTable, bank: AlarmBank, activated: BoolArray, state: NDArray[np.int8], t: float
) -> tuple[BoolArray, FloatArray]:
    """First-out flags after this tick's activations, and each boiler's last activation."""
    window = table.alarms.first_out_window_s
    any_act = activated.any(axis=1)
    opens = any_act & (t - bank.last_activation_s > window)
    # on a tie, the highest priority, then the first defined
    score = np.where(
        activated,
        table.priority[None, :].astype(np.int64) * 10_000 - np.arange(activated.shape[1]),
        -(10**9),
    )
    first = np.zeros_like(activated)
    rows = np.nonzero(opens)[0]
    first[rows, np.argmax(score[rows], axis=1)] = True
    keep = bank.first_out & (state != NORMAL)
    last = np.where(any_act, t, bank.last_activation_s)
    return keep | first, last
