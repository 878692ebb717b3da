"""The REST API's alarm schemas: alarms gathered over the fleet, the journal's rows,
operator actions as a client writes them. The twin's own messages (AlarmEvent,
AlarmPerformance) go out in the bus's schemas."""

from __future__ import annotations

from pydantic import BaseModel, ConfigDict, Field

from api import examples
from services.bus.schemas import AlarmPriority, AlarmState, AlarmStatus


class _Out(BaseModel):
    model_config = ConfigDict(frozen=True)


class ActiveAlarm(AlarmStatus):
    """An alarm not in normal, as its twin reports it, with the boiler it belongs to."""

    boiler: str = Field(description="vessel/boiler")


class ActiveAlarms(_Out):
    """The alarms the twins report now; boilers whose twin did not answer are listed."""

    model_config = ConfigDict(
        frozen=True,
        json_schema_extra={
            "example": {
                "alarms": [
                    {
                        "boiler": "aurora/b1",
                        "alarm": "LAH-drum",
                        "state": "unack",
                        "priority": "high",
                        "kind": "process",
                        "message": "Drum level high",
                        "since_s": 640.0,
                        "active": True,
                        "first_out": True,
                        "value": 84.0,
                        "limit": 80.0,
                    }
                ],
                "count": 1,
                "unanswered": [],
            }
        },
    )

    alarms: list[ActiveAlarm]
    count: int
    unanswered: list[str] = Field(description="boilers alive whose twin did not answer")


class JournalEntry(_Out):
    """One journaled alarm transition: the AlarmEvent published for it, and more."""

    seq: int = Field(description="journal sequence number, increasing")
    boiler: str = Field(description="vessel/boiler")
    alarm: str
    state: AlarmState
    previous: AlarmState | None
    priority: AlarmPriority
    message: str
    t_s: float = Field(description="sensor time of the change")
    value: float | None
    limit: float | None
    user: str | None
    comment: str | None
    kind: str
    cause: str = Field(description="condition, ack, shelve, unshelve, shelve_expired, …")
    first_out: bool
    shelved_until_s: float | None
    recorded_at: float = Field(description="wall-clock time of the journal commit (Unix s)")
    run_id: str | None = Field(
        default=None,
        description="the twin's run that journaled it (docs/alarms.md, runs); null for rows "
        "of a journal written before runs were kept",
    )


class AlarmHistory(_Out):
    model_config = ConfigDict(
        frozen=True,
        json_schema_extra={
            "example": {
                "entries": [
                    {
                        "seq": 812,
                        "boiler": "aurora/b1",
                        **{k: v for k, v in examples.ALARM_EVENT.items() if k != "schema"},
                        "kind": "process",
                        "cause": "ack",
                        "first_out": False,
                        "shelved_until_s": None,
                        "recorded_at": 1797353000.1,
                    }
                ],
                "count": 1,
                "limit": 100,
                "offset": 0,
            }
        },
    )

    entries: list[JournalEntry] = Field(description="newest first")
    count: int
    limit: int
    offset: int


class OperatorNote(BaseModel):
    """Who acts, and why."""

    model_config = ConfigDict(
        extra="forbid",
        json_schema_extra={"example": {"user": "c.engineer", "comment": "feed valve checked"}},
    )

    user: str | None = Field(
        default=None,
        min_length=1,
        max_length=200,
        description="the operator; recorded as `USER via OWNER` where the API key has an "
        "owner (a named key's, with `(key ID)` after it, or key_owner), as the owner "
        "alone if left out; required where it has none",
    )
    comment: str | None = Field(default=None, max_length=2000)


REASON = r"\S"
"""A reason must say something: at least one character that is not white space (the
twin refuses a blank one)."""


class ReasonedNote(OperatorNote):
    """Who acts, and why, where the reason is required (taking an alarm out of service)."""

    model_config = ConfigDict(
        extra="forbid",
        json_schema_extra={
            "example": {"user": "c.engineer", "comment": "transmitter A replaced today"}
        },
    )

    comment: str = Field(
        min_length=1, max_length=2000, pattern=REASON, description="why (not blank)"
    )


class ShelveRequest(OperatorNote):
    """Shelve an alarm for ``shelve_s`` seconds of sensor time; the reason is required."""

    model_config = ConfigDict(
        extra="forbid",
        json_schema_extra={
            "example": {
                "user": "c.engineer",
                "comment": "level transmitter B serviced",
                "shelve_s": 1800,
            }
        },
    )

    comment: str = Field(
        min_length=1, max_length=2000, pattern=REASON, description="why it is shelved (not blank)"
    )
    shelve_s: float = Field(gt=0, le=7 * 86400, description="how long [s], at most 7 days")
