"""The alarm journal: every alarm transition in SQLite (WAL), committed before it is published.

``Journal.record(boiler, transitions)`` writes a tick's transitions of one boiler in one
transaction and returns the AlarmEvent messages to publish: the caller publishes only
what ``record`` returned, so nothing reaches the bus that the journal lacks. At restart
``Journal.restored(boilers)`` gives each alarm's last state for
``twin_core.twin.alarms.restore``, and ``snapshot()`` the latest snapshot of what the
twin had learned (``save_snapshot``: one row, replaced every few seconds;
twin_core.twin.resume). The REST layer reads ``history``, ``active``, ``performance``
and ``runs``.

Runs: each writer is a run (``run_id``, the caller's, or a new one from its UTC start),
kept in the ``runs`` table with its wall-clock start and end and the run it resumed, and
every transition carries the run that journaled it. A writer opened with ``resume``
(the default: a twin restarted is the same twin resuming) continues the previous run's
alarm states and snapshot; one opened with ``resume=False`` starts a new twin: the
previous run's alarms stay in the history, its current states and snapshot are dropped,
so nothing of them is restored (the demo's default, docs/twin.md). A journal of schema
``boiler-twin/journal/1`` (no runs) is migrated at its writer's next open: its rows
become one run, ``{first commit's UTC time}-journal1``; a reader reads it unmigrated,
with no run ids.

Durability: WAL with ``synchronous=FULL``: each commit syncs the WAL to disk, so a
committed transition survives a killed process *and* a power loss. NORMAL would survive
a killed process (the WAL is written before COMMIT returns) but could lose the last
commits to a power failure, which aboard is the kind of upset that raises alarms. The
price is one fsync per commit, paid once per tick that has transitions (the twin
records a tick's transitions together), not per transition.

Faults: a failed write (disk full, read-only, damaged) is not fatal. The transitions not
written wait in memory, in order, in a bounded buffer (``buffer_rows``; beyond it the
oldest are dropped and counted), ``record`` still returns their events (the twin keeps
publishing its alarms), and the next write, or ``flush()`` on the caller's timer, writes
them when it can. ``health()`` gives the write path as data (JournalHealth) for the
twin's JOURNAL_FAULT alarm (docs/alarms.md). A file that is not a journal (empty, not
SQLite, SQLite without the journal's schema, damaged) is refused at open: JournalError
with one line naming the file and what is wrong.

Threads: one writer (a lock serializes ``record``) and any number of readers, each
thread with its own read-only connection; WAL lets them read while it writes.
"""

from __future__ import annotations

import contextlib
import math
import secrets
import sqlite3
import stat
import threading
import time
from collections import deque
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Final

from pydantic import ValidationError

from services.bus.schemas import (
    ALARM_PRIORITIES,
    ALARM_STATES,
    AlarmChatter,
    AlarmCount,
    AlarmEvent,
    AlarmFlood,
    AlarmPerformance,
    AlarmStale,
)
from twin_core.twin.alarms import MODES, STALE_AFTER_S, Restored, Transition, performance

SCHEMA_ID: Final = "boiler-twin/journal/2"
SCHEMA_V1: Final = "boiler-twin/journal/1"
"""The schema before runs: migrated by a writer, read as it is by a reader."""
DEFAULT_LIMIT: Final = 100
MAX_LIMIT: Final = 10_000
BUFFER_ROWS: Final = 10_000
"""Transitions held in memory while writes fail; beyond it the oldest are dropped."""
RETRY_EVERY_S: Final = 1.0
"""While writes fail, ``record`` tries again at most this often [s]; ``flush`` always."""
_SQLITE_HEADER: Final = b"SQLite format 3\x00"

_DDL: Final = """
CREATE TABLE IF NOT EXISTS meta (key TEXT PRIMARY KEY, value TEXT NOT NULL);
CREATE TABLE IF NOT EXISTS transitions (
    seq INTEGER PRIMARY KEY AUTOINCREMENT,
    boiler TEXT NOT NULL,
    alarm TEXT NOT NULL,
    t_s REAL NOT NULL,
    state TEXT NOT NULL,
    previous TEXT,
    priority TEXT NOT NULL,
    kind TEXT NOT NULL,
    cause TEXT NOT NULL,
    message TEXT NOT NULL,
    value REAL,
    limit_value REAL,
    user TEXT,
    comment TEXT,
    first_out INTEGER NOT NULL DEFAULT 0,
    shelved_until_s REAL,
    recorded_at REAL NOT NULL,
    run_id TEXT
);
CREATE INDEX IF NOT EXISTS transitions_by_alarm ON transitions (boiler, alarm, seq);
CREATE INDEX IF NOT EXISTS transitions_by_time ON transitions (t_s);
CREATE INDEX IF NOT EXISTS transitions_by_run ON transitions (run_id, seq);
CREATE TABLE IF NOT EXISTS runs (
    run_id TEXT PRIMARY KEY,
    started_at REAL NOT NULL,
    ended_at REAL,
    resumed_from TEXT
);
CREATE TABLE IF NOT EXISTS current (
    boiler TEXT NOT NULL,
    alarm TEXT NOT NULL,
    seq INTEGER NOT NULL REFERENCES transitions (seq),
    PRIMARY KEY (boiler, alarm)
);
CREATE TABLE IF NOT EXISTS snapshot (
    id INTEGER PRIMARY KEY CHECK (id = 1),
    fingerprint TEXT NOT NULL,
    t_s REAL NOT NULL,
    wall_s REAL NOT NULL,
    body BLOB NOT NULL
);
"""
_COLUMNS: Final = (
    "seq, boiler, alarm, t_s, state, previous, priority, kind, cause, message, value, "
    "limit_value, user, comment, first_out, shelved_until_s, recorded_at, run_id"
)
_V1_COLUMNS: Final = _COLUMNS.replace("run_id", "NULL AS run_id")
_MIGRATE_V1: Final = f"""
ALTER TABLE transitions ADD COLUMN run_id TEXT;
CREATE TABLE runs (
    run_id TEXT PRIMARY KEY, started_at REAL NOT NULL, ended_at REAL, resumed_from TEXT
);
INSERT INTO runs (run_id, started_at, ended_at)
    SELECT strftime('%Y%m%dT%H%M%SZ', MIN(recorded_at), 'unixepoch') || '-journal1',
           MIN(recorded_at), MAX(recorded_at)
    FROM transitions HAVING COUNT(*) > 0;
UPDATE transitions SET run_id = (SELECT run_id FROM runs);
UPDATE meta SET value = '{SCHEMA_ID}' WHERE key = 'schema';
"""
_ACTIVATION: Final = (
    "state = 'unack' AND previous IN ('normal', 'rtn_unack', "
    + ", ".join(f"'{m}'" for m in MODES)
    + ")"
)


def new_run_id(now_unix_s: float | None = None) -> str:
    """A run's id as the voyage store makes them (services.store.new_run_id, which the
    journal does not import): its UTC start to the second, then 24 random bits."""
    at = time.gmtime(time.time() if now_unix_s is None else now_unix_s)
    return f"{time.strftime('%Y%m%dT%H%M%SZ', at)}-{secrets.token_hex(3)}"


class JournalError(RuntimeError):
    """The journal cannot be opened, read or written; the message says which file and why."""


@dataclass(frozen=True)
class JournalHealth:
    """The journal's write path, as data (``Journal.health()``).

    ok: nothing is waiting to be written (every transition recorded so far is committed,
    or was dropped). pending: transitions held in memory, not yet written. dropped:
    transitions lost since open, the oldest pushed out of a full buffer. written:
    transitions committed since open. last_error: the last failed write's message (kept
    after recovery). since: wall-clock time [s since the epoch] of the first failure of
    the present fault; None while ok.
    """

    ok: bool
    pending: int
    dropped: int
    written: int
    last_error: str | None
    since: float | None


@dataclass(frozen=True)
class Snapshot:
    """The latest snapshot of what the twin had learned (one row): the fingerprint of
    the fleet's configuration it belongs to, the fleet's sensor time and the wall-clock
    time [s since the epoch] it was taken at, and its body (the twin's arrays, an npz)."""

    fingerprint: str
    t_s: float
    wall_s: float
    body: bytes


@dataclass(frozen=True)
class Run:
    """One writer of the journal: its id, its wall-clock start and end [s since the
    epoch; ``ended_at`` None while it runs, or if it was killed], and the run whose alarm
    states and snapshot it continued (None: it started afresh)."""

    run_id: str
    started_at: float
    ended_at: float | None
    resumed_from: str | None

    def as_dict(self) -> dict[str, Any]:
        return {
            "run_id": self.run_id,
            "started_at": self.started_at,
            "ended_at": self.ended_at,
            "resumed_from": self.resumed_from,
        }


@dataclass(frozen=True)
class Entry:
    """One journaled transition: its sequence number, boiler ("vessel/boiler"), the
    AlarmEvent published for it, and what the event does not carry."""

    seq: int
    boiler: str
    event: AlarmEvent
    kind: str
    cause: str
    first_out: bool
    shelved_until_s: float | None
    recorded_at: float  # wall-clock time of the commit, seconds since the epoch
    run_id: str | None = None  # the run that journaled it (None: a journal/1 file read)

    def as_dict(self) -> dict[str, Any]:
        """A flat JSON-ready dict (the REST layer's row)."""
        doc = self.event.model_dump(by_alias=False, exclude={"schema_id"})
        doc.update(
            seq=self.seq,
            boiler=self.boiler,
            kind=self.kind,
            cause=self.cause,
            first_out=self.first_out,
            shelved_until_s=self.shelved_until_s,
            recorded_at=self.recorded_at,
            run_id=self.run_id,
        )
        return doc


def _finite(x: float | None) -> float | None:
    return x if x is not None and math.isfinite(x) else None


def _line(text: str) -> str:
    """One line: SQLite's messages (an integrity check's) may span several."""
    return " ".join(text.split())


def _check_file(path: Path) -> bool:
    """Whether a journal exists at ``path`` (False: none, a new one); JournalError if
    what is there cannot be one: not a file, empty, or not SQLite."""
    try:
        st = path.stat()
    except FileNotFoundError:
        return False
    except OSError as exc:
        raise JournalError(f"journal {path}: {_line(str(exc))}") from None
    if not stat.S_ISREG(st.st_mode):
        raise JournalError(f"journal {path}: not a regular file")
    if st.st_size == 0:
        raise JournalError(
            f"journal {path}: an empty file, not a journal (remove it to start a new one)"
        )
    try:
        with path.open("rb") as f:
            head = f.read(len(_SQLITE_HEADER))
    except OSError as exc:
        raise JournalError(f"journal {path}: {_line(str(exc))}") from None
    if head != _SQLITE_HEADER:
        raise JournalError(f"journal {path}: not a usable SQLite database (no SQLite header)")
    return True


class Journal:
    """An alarm journal in one SQLite file (created if missing)."""

    def __init__(
        self,
        path: str | Path,
        *,
        synchronous: str = "FULL",
        readonly: bool = False,
        to_event: Callable[[Transition], AlarmEvent] | None = None,
        buffer_rows: int = BUFFER_ROWS,
        retry_every_s: float = RETRY_EVERY_S,
        run_id: str | None = None,
        resume: bool = True,
    ) -> None:
        """Open (the writer: create) the journal at ``path``. ``readonly``: a reader
        only (the REST layer), which never writes and needs the file to exist.
        ``run_id``: the writer's run (default: a new one); ``resume``: whether it
        continues the previous run's alarm states and snapshot (module docstring).
        ``to_event``: the AlarmEvent of a transition, which a writer needs
        (``services.twin.publishing.to_event``: the conversion lives with the twin's
        others, and the journal does not import the twin). ``buffer_rows``,
        ``retry_every_s``: the fault buffer and retry (module docstring)."""
        self.path = Path(path)
        self._to_event = to_event
        if synchronous not in ("FULL", "NORMAL", "EXTRA"):
            raise JournalError(f"journal {self.path}: synchronous must be FULL, NORMAL or EXTRA")
        if buffer_rows < 1 or not retry_every_s >= 0:
            raise JournalError(
                f"journal {self.path}: buffer_rows must be >= 1 and retry_every_s >= 0"
            )
        self._lock = threading.Lock()
        self._local = threading.local()
        self.readonly = readonly
        self._synchronous = synchronous
        self._writer: sqlite3.Connection | None = None
        self._snap_lock = threading.Lock()
        self._snap_con: sqlite3.Connection | None = None  # save_snapshot's own
        self._closed = False
        self._pending: deque[tuple[str, Transition]] = deque()
        self._buffer_rows = buffer_rows
        self._retry_every_s = retry_every_s
        self._next_try = 0.0  # time.monotonic() of the next retry record() may make
        self._dropped = 0
        self._written = 0
        self._last_error: str | None = None
        self._since: float | None = None
        self.run_id = run_id if run_id is not None else new_run_id()
        self._resume = resume
        self._run_begun = False  # its row in ``runs`` written (``_begin_run``)
        self._opened_at = time.time()
        self._columns = _COLUMNS
        exists = _check_file(self.path)
        if readonly:
            if not exists:
                raise JournalError(f"journal {self.path}: no such file")
            try:
                if self._check_schema(self._reader()) == SCHEMA_V1:
                    self._columns = _V1_COLUMNS
            except sqlite3.DatabaseError as exc:
                self.close()
                raise JournalError(
                    f"journal {self.path}: not a usable SQLite database ({_line(str(exc))})"
                ) from None
            except JournalError:
                self.close()
                raise
            return
        self._writer = self._open_writer(exists, check=True)
        self._begin_run(self._writer)

    def _open_writer(self, exists: bool, *, check: bool) -> sqlite3.Connection:
        """The writer's connection: a new journal at a path that did not exist, else the
        existing one checked (schema, and with ``check`` SQLite's quick_check)."""
        con: sqlite3.Connection | None = None
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            con = sqlite3.connect(self.path, isolation_level=None, check_same_thread=False)
            schema = None
            if exists:  # checked before anything is written to it
                schema = self._check_schema(con)
                if check:
                    rows = [str(r[0]) for r in con.execute("PRAGMA quick_check(3)")]
                    if rows != ["ok"]:
                        damage = _line("; ".join(rows))
                        raise JournalError(f"journal {self.path}: damaged ({damage})")
            mode = con.execute("PRAGMA journal_mode=WAL").fetchone()[0]
            if str(mode).lower() != "wal":
                raise JournalError(f"journal {self.path}: cannot use WAL (journal_mode={mode})")
            con.execute(f"PRAGMA synchronous={self._synchronous}")
            con.execute("PRAGMA foreign_keys=ON")
            if schema == SCHEMA_V1:  # runs: the old rows one run, in one transaction
                con.executescript(f"BEGIN IMMEDIATE; {_MIGRATE_V1} COMMIT;")
            if exists:
                con.executescript(_DDL)  # what a later version of the schema adds
            else:  # the tables and the schema row together: no half-made journal
                con.executescript(
                    f"BEGIN IMMEDIATE; {_DDL} INSERT INTO meta (key, value)"
                    f" VALUES ('schema', '{SCHEMA_ID}'); COMMIT;"
                )
        except JournalError:
            if con is not None:
                con.close()
            raise
        except sqlite3.DatabaseError as exc:
            if con is not None:
                con.close()
            raise JournalError(
                f"journal {self.path}: not a usable SQLite database ({_line(str(exc))})"
            ) from None
        except OSError as exc:
            if con is not None:
                con.close()
            raise JournalError(f"journal {self.path}: {_line(str(exc))}") from None
        return con

    def _begin_run(self, con: sqlite3.Connection) -> None:
        """This writer's row in ``runs``, after the previous run's; without ``resume``
        that run's current alarm states and snapshot dropped in the same transaction
        (its transitions stay). The same run id opened again continues its row. A
        journal that cannot be written now (read-only, a full disk) is not refused: the
        run begins in the transaction of the first write that succeeds (``_insert``),
        and until then a new twin restores nothing all the same (``restored``)."""
        try:
            con.execute("BEGIN IMMEDIATE")
            self._run_statements(con)
            con.execute("COMMIT")
            self._run_begun = True
        except sqlite3.Error as exc:
            if con.in_transaction:
                with contextlib.suppress(sqlite3.Error):
                    con.execute("ROLLBACK")
            self._last_error = (
                f"journal {self.path}: run {self.run_id} not begun yet ({_line(str(exc))})"
            )

    def _run_statements(self, con: sqlite3.Connection) -> None:
        last = con.execute(
            "SELECT run_id FROM runs WHERE run_id != ? ORDER BY started_at DESC, rowid DESC"
            " LIMIT 1",
            (self.run_id,),
        ).fetchone()
        if not self._resume:
            con.execute("DELETE FROM current")
            con.execute("DELETE FROM snapshot")
        con.execute(
            "INSERT INTO runs (run_id, started_at, resumed_from) VALUES (?, ?, ?)"
            " ON CONFLICT (run_id) DO UPDATE SET ended_at = NULL",
            (self.run_id, self._opened_at, last[0] if self._resume and last else None),
        )

    def _check_schema(self, con: sqlite3.Connection) -> str:
        """The file's schema id (this code's, or SCHEMA_V1 to migrate); JournalError
        unless the file holds one of them."""
        tables = [r[0] for r in con.execute("SELECT name FROM sqlite_master WHERE type = 'table'")]
        rows = (
            con.execute("SELECT value FROM meta WHERE key = 'schema'").fetchall()
            if "meta" in tables
            else []
        )
        if not rows:
            have = ", ".join(sorted(tables)[:5]) or "none"
            raise JournalError(
                f"journal {self.path}: an SQLite database but not a journal "
                f"(no schema row in a meta table; its tables: {have})"
            )
        if rows[0][0] not in (SCHEMA_ID, SCHEMA_V1):
            raise JournalError(
                f"journal {self.path}: schema {rows[0][0]!r}, this code reads {SCHEMA_ID!r}"
                f" (and migrates {SCHEMA_V1!r})"
            )
        return str(rows[0][0])

    # -- writing ---------------------------------------------------------------------

    def record(
        self, boiler: str, transitions: Transition | Iterable[Transition]
    ) -> list[AlarmEvent]:
        """Write the transitions of one boiler ("vessel/boiler") in one transaction and
        return their AlarmEvents, in order, once committed: publish only those. If the
        write fails they are returned all the same and wait in the buffer (``health``)."""
        trs = [transitions] if isinstance(transitions, Transition) else list(transitions)
        return [ev for _, ev in self._write([(boiler, tr) for tr in trs])]

    def record_all(
        self, boilers: Sequence[str], transitions: Iterable[Transition]
    ) -> list[tuple[str, AlarmEvent]]:
        """A whole fleet's tick in one transaction (one sync): ``Transition.boiler``
        indexes ``boilers``. Returns the (boiler, event) pairs to publish, once committed
        (or, if the write fails, once held in the buffer)."""
        return self._write([(boilers[tr.boiler], tr) for tr in transitions])

    def flush(self) -> JournalHealth:
        """Try now to write what waits in the buffer (the caller's timer while
        ``health().ok`` is false); the health after the attempt."""
        with self._lock:
            if self._pending and not self._closed:
                self._write_pending()
            return self._health()

    def health(self) -> JournalHealth:
        """The write path as data: JOURNAL_FAULT while not ``ok`` (docs/alarms.md)."""
        with self._lock:
            return self._health()

    def _health(self) -> JournalHealth:
        return JournalHealth(
            ok=not self._pending,
            pending=len(self._pending),
            dropped=self._dropped,
            written=self._written,
            last_error=self._last_error,
            since=self._since,
        )

    def _write(self, items: list[tuple[str, Transition]]) -> list[tuple[str, AlarmEvent]]:
        if self.readonly:
            raise JournalError(f"journal {self.path}: opened read-only")
        if self._closed:
            raise JournalError(f"journal {self.path}: closed")
        to_event = self._to_event
        if to_event is None:
            raise JournalError(f"journal {self.path}: opened without to_event, cannot write")
        if not items:
            return []
        try:  # validate everything before anything is written
            out = [(boiler, to_event(tr)) for boiler, tr in items]
        except ValidationError as exc:
            raise JournalError(f"journal {self.path}: refused a transition ({exc})") from None
        with self._lock:
            # behind what waits already: the journal keeps the order of the transitions
            self._pending.extend(items)
            if self._since is None or time.monotonic() >= self._next_try:
                self._write_pending()
            # what a failed write leaves beyond the buffer: the oldest go, counted
            while len(self._pending) > self._buffer_rows:
                self._pending.popleft()
                self._dropped += 1
        return out

    def _write_pending(self) -> None:
        """Write the buffer in one transaction; on failure keep it and note why."""
        items = list(self._pending)
        try:
            if self._writer is None:  # dropped after a failure: open it again
                self._writer = self._open_writer(_check_file(self.path), check=False)
            self._insert(self._writer, items)
        except (sqlite3.Error, OSError, JournalError) as exc:
            if self._since is None:
                self._since = time.time()
            text = str(exc).removeprefix(f"journal {self.path}: ")
            self._last_error = f"journal {self.path}: write failed ({_line(text)})"
            self._next_try = time.monotonic() + self._retry_every_s
            # a connection that failed a write starts afresh at the next try
            if self._writer is not None:
                with contextlib.suppress(sqlite3.Error):
                    self._writer.close()
                self._writer = None
            return
        self._pending.clear()
        self._written += len(items)
        self._since = None

    def _insert(self, con: sqlite3.Connection, items: list[tuple[str, Transition]]) -> None:
        now = time.time()
        try:
            con.execute("BEGIN IMMEDIATE")
            if not self._run_begun:  # the open could not write it: now, with these rows
                self._run_statements(con)
            for boiler, tr in items:
                cur = con.execute(
                    "INSERT INTO transitions (boiler, alarm, t_s, state, previous, priority,"
                    " kind, cause, message, value, limit_value, user, comment, first_out,"
                    " shelved_until_s, recorded_at, run_id) VALUES"
                    " (?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?)",
                    (
                        boiler,
                        tr.alarm,
                        tr.t_s,
                        tr.state,
                        tr.previous,
                        tr.priority,
                        tr.kind,
                        tr.cause,
                        tr.message,
                        _finite(tr.value),
                        _finite(tr.limit),
                        tr.user,
                        tr.comment,
                        int(tr.first_out),
                        _finite(tr.shelved_until_s),
                        now,
                        self.run_id,
                    ),
                )
                con.execute(
                    "INSERT OR REPLACE INTO current (boiler, alarm, seq) VALUES (?, ?, ?)",
                    (boiler, tr.alarm, cur.lastrowid),
                )
            con.execute("COMMIT")
            self._run_begun = True
        except sqlite3.Error:
            if con.in_transaction:
                with contextlib.suppress(sqlite3.Error):  # dropped and opened again
                    con.execute("ROLLBACK")
            raise

    def save_snapshot(self, fingerprint: str, t_s: float, body: bytes) -> str | None:
        """Replace the snapshot (``Snapshot``) with this one, taken now; never raises:
        a write that fails (disk full, read-only, damaged) gives its one-line reason, and
        the next save tries again (the transitions' buffer and alarm are not involved: a
        snapshot not written is only an older one kept). Any thread: it has a connection
        of its own, with ``synchronous=NORMAL`` (no sync per snapshot: a power loss may
        cost the last one, which an older one replaces), so that the transitions'
        commits wait for it only as long as SQLite's write lock is held."""
        if self.readonly or self._closed:
            return f"journal {self.path}: {'opened read-only' if self.readonly else 'closed'}"
        with self._snap_lock:
            try:
                con = self._snap_con
                if con is None:
                    con = sqlite3.connect(self.path, isolation_level=None, check_same_thread=False)
                    con.execute("PRAGMA synchronous=NORMAL")
                    self._snap_con = con
                con.execute(
                    "INSERT OR REPLACE INTO snapshot (id, fingerprint, t_s, wall_s, body)"
                    " VALUES (1, ?, ?, ?, ?)",
                    (fingerprint, float(t_s), time.time(), sqlite3.Binary(body)),
                )
            except (sqlite3.Error, OSError) as exc:
                if self._snap_con is not None:
                    with contextlib.suppress(sqlite3.Error):
                        self._snap_con.close()
                    self._snap_con = None
                return f"journal {self.path}: snapshot not written ({_line(str(exc))})"
        return None

    def snapshot(self) -> Snapshot | None:
        """The latest snapshot, or None if none was written."""
        if not self.readonly and not self._resume and not self._run_begun:
            return None  # a new twin, its predecessor's not yet dropped (``_begin_run``)
        rows = self._query("SELECT fingerprint, t_s, wall_s, body FROM snapshot WHERE id = 1")
        if not rows:
            return None
        fp, t_s, wall_s, body = rows[0]
        return Snapshot(str(fp), float(t_s), float(wall_s), bytes(body))

    def close(self) -> None:
        """A last try at what waits in the buffer (``flush``), then a checkpoint of the
        WAL into the ``.sqlite`` file itself (so that the file copied alone holds every
        table and row), then close. SQLite checkpoints on its own only when the last
        connection to the file closes, which a reader still open (here in another
        thread, or the API in another process) prevents."""
        with self._lock:
            if self._pending and not self._closed:
                self._write_pending()
            self._closed = True
        with self._snap_lock:
            if self._snap_con is not None:
                self._snap_con.close()
                self._snap_con = None
        with self._lock:
            if self._writer is not None:
                with contextlib.suppress(sqlite3.Error):  # the run's end, if the disk lets
                    self._writer.execute(
                        "UPDATE runs SET ended_at = ? WHERE run_id = ?", (time.time(), self.run_id)
                    )
                self._checkpoint(self._writer)
                self._writer.close()
                self._writer = None
        con = getattr(self._local, "con", None)
        if con is not None:
            con.close()
            self._local.con = None

    def _checkpoint(self, con: sqlite3.Connection) -> None:
        """Every WAL frame into the database file, the WAL truncated; a reader holding an
        old snapshot may keep it busy (retried for up to a second), a failing disk fail
        it: either way the rows are safe in the WAL, which SQLite replays at the next open."""
        for _ in range(20):
            try:
                busy = con.execute("PRAGMA wal_checkpoint(TRUNCATE)").fetchone()[0]
            except sqlite3.Error:
                return
            if not busy:
                return
            time.sleep(0.05)

    def __enter__(self) -> Journal:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # -- reading ---------------------------------------------------------------------

    def _reader(self) -> sqlite3.Connection:
        con: sqlite3.Connection | None = getattr(self._local, "con", None)
        if con is None:
            try:
                con = sqlite3.connect(
                    f"file:{self.path}?mode=ro",
                    uri=True,
                    isolation_level=None,
                    check_same_thread=False,
                )
            except sqlite3.Error as exc:
                raise JournalError(
                    f"journal {self.path}: cannot open for reading ({exc})"
                ) from None
            self._local.con = con
        return con

    def _query(self, sql: str, args: Sequence[object] = ()) -> list[tuple[Any, ...]]:
        try:
            return list(self._reader().execute(sql, tuple(args)).fetchall())
        except sqlite3.DatabaseError as exc:
            raise JournalError(f"journal {self.path}: read failed ({exc})") from None

    def _entry(self, row: tuple[Any, ...]) -> Entry:
        (
            seq,
            boiler,
            alarm,
            t_s,
            state,
            previous,
            priority,
            kind,
            cause,
            message,
            value,
            limit,
            user,
            comment,
            first_out,
            until,
            recorded,
            run_id,
        ) = row
        try:
            event = AlarmEvent(
                alarm=alarm,
                state=state,
                previous=previous,
                priority=priority,
                message=message,
                t_s=t_s,
                value=value,
                limit=limit,
                user=user,
                comment=comment,
            )
        except ValidationError as exc:
            err = exc.errors()[0]
            where = ".".join(str(p) for p in err["loc"])
            raise JournalError(
                f"journal {self.path}: row {seq} is not a valid alarm transition "
                f"({where}: {err['msg']})"
            ) from None
        if not isinstance(boiler, str) or not isinstance(kind, str):
            raise JournalError(f"journal {self.path}: row {seq} has no boiler or kind")
        return Entry(
            int(seq),
            boiler,
            event,
            kind,
            str(cause),
            bool(first_out),
            until,
            float(recorded),
            None if run_id is None else str(run_id),
        )

    def history(
        self,
        boiler: str | None = None,
        alarm: str | None = None,
        priority: str | None = None,
        state: str | None = None,
        since_s: float | None = None,
        until_s: float | None = None,
        limit: int = DEFAULT_LIMIT,
        offset: int = 0,
        run_id: str | None = None,
    ) -> list[Entry]:
        """Transitions, newest first, filtered; ``since_s`` ≤ t_s ≤ ``until_s``;
        ``run_id``: one run's (``runs``)."""
        if priority is not None and priority not in ALARM_PRIORITIES:
            raise ValueError(f"priority: {priority!r} is not one of {list(ALARM_PRIORITIES)}")
        if state is not None and state not in ALARM_STATES:
            raise ValueError(f"state: {state!r} is not one of {list(ALARM_STATES)}")
        if not (isinstance(limit, int) and 1 <= limit <= MAX_LIMIT):
            raise ValueError(f"limit: must be an integer in 1 … {MAX_LIMIT}, got {limit!r}")
        if not (isinstance(offset, int) and offset >= 0):
            raise ValueError(f"offset: must be an integer >= 0, got {offset!r}")
        where: list[str] = []
        args: list[object] = []
        for column, value in (
            ("boiler", boiler),
            ("alarm", alarm),
            ("priority", priority),
            ("state", state),
            ("run_id", run_id),
        ):
            if value is not None:
                where.append(f"{column} = ?")
                args.append(value)
        if since_s is not None:
            where.append("t_s >= ?")
            args.append(float(since_s))
        if until_s is not None:
            where.append("t_s <= ?")
            args.append(float(until_s))
        clause = f" WHERE {' AND '.join(where)}" if where else ""
        rows = self._query(
            f"SELECT {self._columns} FROM transitions{clause} ORDER BY seq DESC LIMIT ? OFFSET ?",
            [*args, limit, offset],
        )
        return [self._entry(r) for r in rows]

    def current(self, boiler: str | None = None) -> list[Entry]:
        """The last transition of every alarm journaled (of one boiler, or all)."""
        clause, args = ("WHERE c.boiler = ?", [boiler]) if boiler is not None else ("", [])
        cols = ", ".join(
            c if c.startswith("NULL") else f"t.{c}"
            for c in (c.strip() for c in self._columns.split(","))
        )
        rows = self._query(
            f"SELECT {cols} FROM current c JOIN transitions t ON t.seq = c.seq {clause}"
            " ORDER BY t.seq",
            args,
        )
        return [self._entry(r) for r in rows]

    def active(self, boiler: str | None = None) -> list[Entry]:
        """Alarms whose last state is not normal (active, unacknowledged, shelved, …)."""
        return [e for e in self.current(boiler) if e.event.state != "normal"]

    def restored(self, boilers: Sequence[str]) -> list[Restored]:
        """Each alarm's last state for ``twin_core.twin.alarms.restore``; ``Restored.boiler``
        indexes ``boilers`` (alarms of other boilers are left out)."""
        if not self.readonly and not self._resume and not self._run_begun:
            return []  # a new twin, its predecessor's not yet dropped (``_begin_run``)
        index = {b: i for i, b in enumerate(boilers)}
        out = []
        for e in self.current():
            if e.boiler not in index:
                continue
            ev = e.event
            out.append(
                Restored(
                    boiler=index[e.boiler],
                    alarm=ev.alarm,
                    state=ev.state,
                    since_s=ev.t_s,
                    first_out=e.first_out,
                    shelved_until_s=e.shelved_until_s,
                    user=ev.user,
                    comment=ev.comment,
                    action=e.cause if ev.user is not None else None,
                )
            )
        return out

    def runs(self) -> list[Run]:
        """Every run that wrote the journal, the latest first (none from a journal/1
        file read unmigrated)."""
        if self._columns is _V1_COLUMNS:
            return []
        rows = self._query(
            "SELECT run_id, started_at, ended_at, resumed_from FROM runs"
            " ORDER BY started_at DESC, rowid DESC"
        )
        return [Run(str(r), float(s), e, f) for r, s, e, f in rows]

    def count(self) -> int:
        return int(self._query("SELECT COUNT(*) FROM transitions")[0][0])

    def check(self) -> None:
        """SQLite's integrity check; JournalError if the file is damaged."""
        rows = self._query("PRAGMA integrity_check")
        if [r[0] for r in rows] != ["ok"]:
            raise JournalError(
                f"journal {self.path}: damaged ({'; '.join(str(r[0]) for r in rows[:3])})"
            )

    def performance(
        self,
        boiler: str | None = None,
        since_s: float | None = None,
        until_s: float | None = None,
        *,
        stale_after_s: float | None = None,
    ) -> AlarmPerformance:
        """Alarm-system figures over [since_s, until_s] (default: all the journal holds)
        of one boiler (sources are tags) or of all (sources "vessel/boiler/tag")."""
        where: list[str] = [_ACTIVATION]
        args: list[object] = []
        if boiler is not None:
            where.append("boiler = ?")
            args.append(boiler)
        rows = self._query(
            f"SELECT t_s, boiler, alarm FROM transitions WHERE {' AND '.join(where)} ORDER BY t_s",
            args,
        )
        span = self._query(
            "SELECT MIN(t_s), MAX(t_s) FROM transitions" + (" WHERE boiler = ?" if boiler else ""),
            [boiler] if boiler else [],
        )[0]
        start = since_s if since_s is not None else (span[0] if span[0] is not None else 0.0)
        end = until_s if until_s is not None else (span[1] if span[1] is not None else start)
        end = max(end, start)

        def source(b: str, a: str) -> str:
            return a if boiler is not None else f"{b}/{a}"

        times = [r[0] for r in rows]
        sources = [source(r[1], r[2]) for r in rows]
        active_since = []
        for e in self.current(boiler):
            if e.event.state in ("unack", "acked"):
                last = self._query(
                    "SELECT MAX(t_s) FROM transitions WHERE boiler = ? AND alarm = ?"
                    f" AND {_ACTIVATION}",
                    [e.boiler, e.event.alarm],
                )[0][0]
                active_since.append(
                    (
                        source(e.boiler, e.event.alarm),
                        float(last if last is not None else e.event.t_s),
                    )
                )
        perf = performance(
            times,
            sources,
            float(start),
            float(end),
            active_since,
            stale_after_s=STALE_AFTER_S if stale_after_s is None else stale_after_s,
        )
        return AlarmPerformance(
            start_s=perf.start_s,
            end_s=perf.end_s,
            boiler=boiler,
            activations=perf.activations,
            rate_per_10min=perf.rate_per_10min,
            peak_per_10min=perf.peak_per_10min,
            floods=[
                AlarmFlood(start_s=f.start_s, end_s=f.end_s, activations=f.activations)
                for f in perf.floods
            ],
            time_in_flood_s=perf.time_in_flood_s,
            chattering=[AlarmChatter(alarm=s, per_minute=c) for s, c in perf.chattering],
            stale=[AlarmStale(alarm=s, since_s=t) for s, t in perf.stale],
            most_frequent=[
                AlarmCount(alarm=s, count=c, share=sh) for s, c, sh in perf.most_frequent
            ],
        )
