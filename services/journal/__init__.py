"""The alarm journal (SQLite, WAL): written before publishing, restored at restart,
read by the REST layer. See docs/alarms.md."""

from services.journal.store import (
    DEFAULT_LIMIT,
    MAX_LIMIT,
    Entry,
    Journal,
    JournalError,
    to_event,
    to_status,
)

__all__ = [
    "DEFAULT_LIMIT",
    "MAX_LIMIT",
    "Entry",
    "Journal",
    "JournalError",
    "to_event",
    "to_status",
]
