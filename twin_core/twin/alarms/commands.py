"""Operator commands on one alarm of one boiler: acknowledge, shelve and unshelve,
remove from and return to service."""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, replace
from types import MappingProxyType
from typing import Final, Literal, get_args

import numpy as np

from twin_core.twin.alarms.definitions import AlarmError, AlarmTable
from twin_core.twin.alarms.lifecycle import (
    ACKED,
    CAUSES,
    NORMAL,
    RTN_UNACK,
    STATES,
    UNACK,
    AlarmBank,
    Operator,
    Transition,
    transitions,
)

Action = Literal["ack", "shelve", "unshelve", "remove_from_service", "return_to_service"]
ACTIONS: Final[tuple[str, ...]] = get_args(Action)


def command(
    table: AlarmTable,
    bank: AlarmBank,
    boiler: int,
    tag: str,
    action: str,
    user: str,
    t_s: float,
    comment: str | None = None,
    shelve_s: float | None = None,
) -> tuple[AlarmBank, Transition]:
    """Apply one operator action to one alarm; AlarmError naming the field otherwise.

    ack: unack → acked, rtn_unack → normal. shelve (comment and 0 < shelve_s ≤ the
    alarm's max_shelve_s required; re-shelving extends): any state in service → shelved.
    unshelve: shelved → its condition's state. remove_from_service (comment required):
    → out_of_service. return_to_service: out_of_service → its condition's state.
    """
    if action not in ACTIONS:
        raise AlarmError("action", f"unknown action {action!r}; actions: {list(ACTIONS)}")
    if not (isinstance(boiler, int) and 0 <= boiler < bank.state.shape[0]):
        raise AlarmError("boiler", f"no boiler {boiler!r} in a fleet of {bank.state.shape[0]}")
    if not isinstance(user, str) or not user.strip():
        raise AlarmError("user", "an operator action needs a named user")
    if not math.isfinite(t_s):
        raise AlarmError("t_s", f"must be finite, got {t_s}")
    j = table.alarms.index(tag)
    i = boiler
    now = STATES[int(bank.published()[i, j])]
    max_s = table.defs[j].max_shelve_s
    req = _Request(action, tag, boiler, now, float(t_s), comment, shelve_s, max_s)
    cell = _ACTIONS[action](_cell(bank, i, j), req)
    state = bank.state.copy()
    until = bank.shelved_until_s.copy()
    out_of_service = bank.out_of_service.copy()
    first_out = bank.first_out.copy()
    state[i, j] = cell.state
    until[i, j] = cell.until
    out_of_service[i, j] = cell.out_of_service
    # an alarm the action leaves normal is no upset's first-out any more
    first_out[i, j] = cell.first_out and cell.state != NORMAL
    ops = dict(bank.operators)
    ops[(i, j)] = Operator(user.strip(), comment, float(t_s), action)
    new = replace(
        bank,
        state=state,
        shelved_until_s=until,
        out_of_service=out_of_service,
        first_out=first_out,
        operators=MappingProxyType(ops),
    )
    changed = new.published()[i, j] != bank.published()[i, j]
    if changed:
        since = bank.since_s.copy()
        since[i, j] = float(t_s)
        new = replace(new, since_s=since)
    causes = np.zeros(bank.state.shape, dtype=np.int8)
    causes[i, j] = CAUSES.index(action)
    trs = transitions(table, bank, new, t_s, causes, user.strip(), comment)
    mine = [tr for tr in trs if tr.boiler == i and tr.alarm == tag]
    # every action changes the published state, but for re-shelving, which extends it
    # (and is reported: the shelve cause is always a transition)
    assert mine, "an operator action always yields a transition"
    return new, mine[0]


# -- the actions, each on the one alarm it acts on ----------------------------------------


@dataclass(frozen=True)
class _Cell:
    """One alarm of one boiler as an action finds it and leaves it."""

    state: int  # annunciation code
    until: float  # shelved until (NaN: not shelved)
    out_of_service: bool
    first_out: bool
    active: bool  # the debounced condition
    suppressed: bool

    @property
    def shelved(self) -> bool:
        return not math.isnan(self.until)

    def by_condition(self) -> int:
        """The annunciation state its condition gives an alarm that comes back on display."""
        return UNACK if self.active else NORMAL


def _cell(bank: AlarmBank, i: int, j: int) -> _Cell:
    return _Cell(
        state=int(bank.state[i, j]),
        until=float(bank.shelved_until_s[i, j]),
        out_of_service=bool(bank.out_of_service[i, j]),
        first_out=bool(bank.first_out[i, j]),
        active=bool(bank.active[i, j]),
        suppressed=bool(bank.suppressed[i, j]),
    )


@dataclass(frozen=True)
class _Request:
    """One operator action as asked, with the alarm's published state ``now``."""

    action: str
    tag: str
    boiler: int
    now: str
    t_s: float
    comment: str | None
    shelve_s: float | None
    max_shelve_s: float

    def refuse(self, why: str) -> AlarmError:
        return AlarmError(
            "action", f"{self.action} {self.tag} of boiler {self.boiler}: {why} (it is {self.now})"
        )

    def reason(self, what: str) -> None:
        """AlarmError unless the action comes with a comment."""
        if not self.comment or not self.comment.strip():
            raise AlarmError("comment", f"{what} needs a reason")


def _ack(c: _Cell, r: _Request) -> _Cell:
    # unack → acked, rtn_unack → normal
    if c.out_of_service or c.shelved or c.suppressed or c.state not in (UNACK, RTN_UNACK):
        raise r.refuse("nothing to acknowledge")
    if c.state == UNACK:
        return replace(c, state=ACKED)
    return replace(c, state=NORMAL, first_out=False)


def _shelve(c: _Cell, r: _Request) -> _Cell:
    if c.out_of_service:
        raise r.refuse("an alarm out of service cannot be shelved")
    r.reason("shelving")
    s = r.shelve_s
    if s is None or not (math.isfinite(s) and 0 < s <= r.max_shelve_s):
        raise AlarmError("shelve_s", f"must be in (0, {r.max_shelve_s:g}] s, got {s}")
    return replace(c, until=r.t_s + float(s), state=NORMAL)


def _unshelve(c: _Cell, r: _Request) -> _Cell:
    if not c.shelved:
        raise r.refuse("not shelved")
    hidden = c.out_of_service or c.suppressed
    return replace(c, until=math.nan, state=c.state if hidden else c.by_condition())


def _remove_from_service(c: _Cell, r: _Request) -> _Cell:
    if c.out_of_service:
        raise r.refuse("already out of service")
    r.reason("removing an alarm from service")
    return replace(c, out_of_service=True, until=math.nan, state=NORMAL)


def _return_to_service(c: _Cell, r: _Request) -> _Cell:
    if not c.out_of_service:
        raise r.refuse("not out of service")
    return replace(c, out_of_service=False, state=c.state if c.suppressed else c.by_condition())


_ACTIONS: Final[dict[str, Callable[[_Cell, _Request], _Cell]]] = {  # by ACTIONS
    "ack": _ack,
    "shelve": _shelve,
    "unshelve": _unshelve,
    "remove_from_service": _remove_from_service,
    "return_to_service": _return_to_service,
}
