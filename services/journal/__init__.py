"""The alarm journal (SQLite, WAL): written before publishing, restored at restart,
read by the REST layer. See docs/alarms.md. The conversions of the core's alarm
transitions and statuses to bus messages are services.twin.publishing's ``to_event``
and ``to_status``."""

from services.journal.store import (
    DEFAULT_LIMIT,
    MAX_LIMIT,
    Entry,
    Journal,
    JournalError,
    Run,
    new_run_id,
)

__all__ = [
    "DEFAULT_LIMIT",
    "MAX_LIMIT",
    "Entry",
    "Journal",
    "JournalError",
    "Run",
    "new_run_id",
]
