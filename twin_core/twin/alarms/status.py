"""An alarm's state for lists (``statuses``) and from a journal (``restore``)."""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass, replace
from types import MappingProxyType

from twin_core.twin.alarms.definitions import PRIORITIES, AlarmError, AlarmTable
from twin_core.twin.alarms.lifecycle import (
    ANNUNCIATION,
    NORMAL,
    STATES,
    AlarmBank,
    Operator,
    evidence_of,
    finite_or_none,
    initial_bank,
)


@dataclass(frozen=True)
class Status:
    """One alarm's current lifecycle state, for lists (AlarmStatus on the bus)."""

    boiler: int
    alarm: str
    state: str
    priority: str
    kind: str
    message: str
    since_s: float
    active: bool
    first_out: bool
    value: float | None
    limit: float
    shelved_until_s: float | None
    acked_by: str | None
    comment: str | None


def statuses(
    table: AlarmTable, bank: AlarmBank, boiler: int, include_normal: bool = False
) -> list[Status]:
    """Every alarm of one boiler not in normal (or all of them), highest priority first."""
    pub = bank.published()[boiler]
    out: list[Status] = []
    for j, d in enumerate(table.defs):
        if pub[j] == NORMAL and not include_normal:
            continue
        op = bank.operators.get((boiler, j))
        value = finite_or_none(float(bank.value[boiler, j]))
        limit = float(table.setpoint[boiler, j])
        out.append(
            Status(
                boiler=boiler,
                alarm=d.tag,
                state=STATES[int(pub[j])],
                priority=d.priority,
                kind=d.kind,
                message=d.text(value, limit, evidence_of(table, bank, boiler, j)),
                since_s=float(bank.since_s[boiler, j]),
                active=bool(bank.active[boiler, j]),
                first_out=bool(bank.first_out[boiler, j]),
                value=value,
                limit=limit,
                shelved_until_s=finite_or_none(float(bank.shelved_until_s[boiler, j])),
                acked_by=op.user if op is not None and op.action == "ack" else None,
                comment=op.comment if op is not None else None,
            )
        )
    out.sort(key=lambda s: (-PRIORITIES.index(s.priority), s.since_s))
    return out


@dataclass(frozen=True)
class Restored:
    """One alarm's last known state, as a journal holds it, for ``restore``."""

    boiler: int
    alarm: str
    state: str
    since_s: float
    first_out: bool = False
    shelved_until_s: float | None = None
    user: str | None = None
    comment: str | None = None
    action: str | None = None


def restore(table: AlarmTable, rows: Iterable[Restored], t_s: float = 0.0) -> AlarmBank:
    """A bank with the states of ``rows`` (the last transition of each alarm), the others
    normal. An alarm restored active (unack, acked) keeps its condition active, so it
    clears through its deadband and off-delay like any other; a shelved one keeps its
    expiry; a suppressed one is re-derived at the next evaluation."""
    bank = initial_bank(table, t_s)
    state, active = bank.state.copy(), bank.active.copy()
    until, oos = bank.shelved_until_s.copy(), bank.out_of_service.copy()
    since, first = bank.since_s.copy(), bank.first_out.copy()
    suppressed = bank.suppressed.copy()
    ops: dict[tuple[int, int], Operator] = {}
    tags = {tag: j for j, tag in enumerate(table.alarms.tags)}
    for r in rows:
        if r.alarm not in tags or not 0 <= r.boiler < table.batch:
            continue  # an alarm no longer defined, or a boiler no longer served
        if r.state not in STATES:
            raise AlarmError("state", f"unknown state {r.state!r} of {r.alarm}")
        i, j = r.boiler, tags[r.alarm]
        since[i, j] = r.since_s
        first[i, j] = r.first_out
        if r.state in ANNUNCIATION:
            state[i, j] = ANNUNCIATION.index(r.state)
            active[i, j] = r.state in ("unack", "acked")
        elif r.state == "shelved":
            until[i, j] = r.shelved_until_s if r.shelved_until_s is not None else t_s
        elif r.state == "out_of_service":
            oos[i, j] = True
        else:
            suppressed[i, j] = True
        if r.user is not None:
            ops[(i, j)] = Operator(r.user, r.comment, r.since_s, r.action or "")
    return replace(
        bank,
        state=state,
        active=active,
        shelved_until_s=until,
        out_of_service=oos,
        since_s=since,
        first_out=first,
        suppressed=suppressed,
        operators=MappingProxyType(ops),
    )
