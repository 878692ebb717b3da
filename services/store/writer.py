"""The voyage store's writer: rows taken in from the twin's (or a recorder's) threads at the
cost of a list append, written as Parquet by a thread of its own.

``append`` only checks a chunk's shape and queues it; a writer thread wakes every
``flush_every_s`` (or when ``flush_rows`` wait), turns the chunks into Arrow tables,
splits them by vessel, boiler and day and writes one file per partition, each through a
temporary name and a rename, so a reader never sees half a file. The twin's loop never
waits for the disk.

Faults, as the journal (services/journal) and the recorder (services/recorder) treat
them: a write the disk refuses (full, read-only, gone) is counted, its rows and all
after them wait in memory, in order, and are written when the disk takes them again;
past ``max_rows`` the oldest are dropped, counted. A chunk that does not fit its schema
(a column unknown to the kind, lengths that disagree, a value of the wrong type) is
counted as malformed and left out; nothing here raises into the caller.

Files are compacted as they accumulate, so that a day of a boiler is a few files, not
one per flush: ``FANOUT[0]`` flush files of a partition are merged into one, that many
of those into one again, and a day that is over (and every partition at ``close``) into
a single file. A compacted day's samples are sorted by signal (their ``arrival`` keeps
the order they came in), so that a query of one signal skips the others' row groups.
A crash between a compacted file's rename and the removal of its parts leaves those
rows twice, never none.
"""

from __future__ import annotations

import contextlib
import json
import os
import secrets
import socket
import sys
import threading
import time
from collections import deque
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from datetime import UTC, datetime
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path
from typing import Any, TextIO

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.parquet as pq

from services.store.schemas import FIXED, KINDS, RUNS, SCHEMA_KEY, schema_id, schema_of

FLUSH_EVERY_S = 60.0
"""Wall s between the writer's flushes: each writes a file per partition, and a small
Parquet file costs some 3 ms of CPU however few its rows (bench/store.py), so a fleet's
store wants them rare; a thousand boilers' minute is some 400 MB of arrays (an
estimate: 2.3 M samples, 0.6 M states, 6,000 forecasts kept every 10 s)."""
FLUSH_ROWS = 1_000_000
FANOUT = (20, 12)
"""Files of one level in a partition merged into one of the next: 20 flushes (20 min at
the default 60 s), then 12 of those (4 h); a day has at most some 6 + 11 + 19 files."""
MAX_ROWS = 5_000_000
"""Rows held in memory while the disk refuses them; beyond it the oldest are dropped."""
COMPRESSION = "zstd"
_DAY_S = 86_400


def log(message: str, out: TextIO = sys.stderr) -> None:
    print(f"store: {message}", file=out, flush=True)


def software_version() -> str:
    """The installed distribution's version (its metadata), as ``boiler-twin --version``."""
    try:
        return version("boiler-twin")
    except PackageNotFoundError:
        return "unknown (not installed)"


def new_run_id(now_unix_s: float | None = None) -> str:
    """A run's id: its UTC start to the second, then 24 random bits (sortable by start)."""
    at = datetime.fromtimestamp(time.time() if now_unix_s is None else now_unix_s, UTC)
    return f"{at:%Y%m%dT%H%M%SZ}-{secrets.token_hex(3)}"


@dataclass(frozen=True)
class RunInfo:
    """What the ``runs`` table says of one writer of a run."""

    run: str
    role: str  # twin, sensors, recorder
    model: str = ""
    settings: Mapping[str, Any] = field(default_factory=dict)
    manifest: Mapping[str, Any] | None = None
    params: Mapping[str, Any] = field(default_factory=dict)
    started_unix_s: float = field(default_factory=time.time)
    software_version: str = field(default_factory=software_version)
    host: str = field(default_factory=socket.gethostname)


@dataclass(frozen=True)
class StoreHealth:
    """The write path as data. ok: nothing waits to be written. pending: rows held in
    memory. written / dropped / malformed: rows since open (malformed: in chunks that
    did not fit their schema). write_errors: writes the disk refused. last_error: the
    last refusal's message (kept after recovery)."""

    ok: bool
    pending: int
    written: int
    dropped: int
    malformed: int
    write_errors: int
    files: int
    last_error: str | None

    def problems(self) -> list[str]:
        """What went wrong, in lines for a run's summary (none: nothing)."""
        lines = []
        if self.write_errors or self.dropped or self.pending:
            lines.append(
                f"store: {self.write_errors} writes refused, {self.pending} rows not written, "
                f"{self.dropped} dropped ({self.last_error})"
            )
        if self.malformed:
            lines.append(f"store: {self.malformed} malformed rows left out ({self.last_error})")
        return lines


@dataclass
class _Chunk:
    kind: str
    parts: np.ndarray | int
    columns: Mapping[str, Any]
    n: int
    wall_s: float


@dataclass
class _Group:
    kind: str
    part: int
    day: int
    table: pa.Table
    name: str


def _length(col: Any) -> int:
    return len(col) if hasattr(col, "__len__") else -1


class StoreWriter:
    """Batched Parquet writes of a run's rows into the store at ``root`` (see the module)."""

    def __init__(
        self,
        root: Path,
        run: RunInfo,
        *,
        flush_every_s: float = FLUSH_EVERY_S,
        flush_rows: int = FLUSH_ROWS,
        max_rows: int = MAX_ROWS,
        background: bool = True,
        compact: bool = True,
        out: TextIO = sys.stderr,
    ) -> None:
        self.root, self.run, self.out = Path(root), run, out
        self.writer_id = f"{run.role}{secrets.token_hex(2)}"
        self.flush_rows, self.max_rows, self.compacts = flush_rows, max_rows, compact
        self._parts: list[tuple[str, str]] = []
        self._part_index: dict[tuple[str, str], int] = {}
        self._chunks: list[_Chunk] = []
        self._buffered = 0
        self._pending: deque[_Group] = deque()
        self._lock = threading.Lock()  # the chunks, appended from any thread
        self._write_lock = threading.Lock()  # one flush at a time
        self._counts = {"written": 0, "dropped": 0, "malformed": 0, "write_errors": 0}
        self._rows: dict[str, int] = dict.fromkeys(KINDS, 0)
        # partition directory → this writer's files there, each with its level of compaction
        self._files: dict[Path, list[tuple[int, Path]]] = {}
        self._seq = 0
        self._last_error: str | None = None
        self._closed = False
        self._wake = threading.Event()
        self._write_run(ended=None)
        self._thread: threading.Thread | None = None
        if background:
            self._thread = threading.Thread(
                target=self._serve, args=(flush_every_s,), name="store-writer", daemon=True
            )
            self._thread.start()

    # -- taking rows in (any thread) ------------------------------------------------------

    def partition(self, vessel: str, boiler: str) -> int:
        """The code of a boiler's partition, for ``append``'s ``parts``."""
        key = (vessel, boiler)
        with self._lock:
            code = self._part_index.get(key)
            if code is None:
                code = self._part_index[key] = len(self._parts)
                self._parts.append(key)
            return code

    def append(
        self,
        kind: str,
        parts: np.ndarray | int,
        columns: Mapping[str, Any],
        wall_s: float | None = None,
    ) -> bool:
        """Queue rows of ``kind``: ``columns`` by name (numpy arrays, lists or Arrow
        arrays of one length), each row's partition code in ``parts`` (one for all or
        one per row). ``wall_s``: when they were taken in (default: now), unless a
        ``wall_s`` column gives it per row. False (counted) if the chunk is malformed."""
        lengths = {_length(c) for c in columns.values()}
        n = lengths.pop() if len(lengths) == 1 else -1
        if isinstance(parts, np.ndarray) and parts.shape != (n,):
            n = -1
        if kind not in KINDS or n < 0 or "run" in columns:
            with self._lock:
                self._counts["malformed"] += 1
            return False
        if n == 0:
            return True
        chunk = _Chunk(kind, parts, columns, n, time.time() if wall_s is None else wall_s)
        with self._lock:
            self._chunks.append(chunk)
            self._buffered += n
            full = self._buffered >= self.flush_rows
        if full:
            self._wake.set()
        return True

    # -- writing (the writer thread, or the caller of flush) -------------------------------

    def _serve(self, every_s: float) -> None:
        while not self._closed:
            self._wake.wait(every_s)
            self._wake.clear()
            if self._closed:
                break
            try:
                self.flush()
            except Exception as err:  # the writer thread must outlive any surprise
                self._last_error = f"{type(err).__name__}: {err}"
                log(f"unexpected failure, rows wait: {self._last_error}", self.out)

    def flush(self) -> StoreHealth:
        """Write everything queued; on a refusal keep it (and the rest) for the next."""
        with self._write_lock:
            with self._lock:
                chunks, self._chunks, self._buffered = self._chunks, [], 0
            self._pending.extend(self._groups(chunks))
            self._bound()
            while self._pending:
                group = self._pending[0]
                if not self._write_group(group):
                    break
                self._pending.popleft()
            if self.compacts and not self._pending:
                self._compact(before=datetime.now(UTC).date().isoformat())
        return self.health()

    def _groups(self, chunks: list[_Chunk]) -> list[_Group]:
        """The chunks as tables, one per kind, partition and day, in the order taken in."""
        by_kind: dict[str, list[pa.Table]] = {}
        for c in chunks:
            table = self._table(c)
            if table is not None:
                by_kind.setdefault(c.kind, []).append(table)
        out: list[_Group] = []
        for kind, tables in by_kind.items():
            table = pa.concat_tables(tables, promote_options="default")
            part = table.column("__part").to_numpy()
            day = np.floor(table.column("wall_s").to_numpy() / _DAY_S).astype(np.int64)
            order = np.lexsort((day, part))  # stable: arrival order within a partition
            part, day = part[order], day[order]
            cut = np.flatnonzero((np.diff(part) != 0) | (np.diff(day) != 0)) + 1
            starts = np.concatenate([[0], cut]).tolist()
            ends = [*starts[1:], len(order)]
            table = table.drop_columns(["__part"]).take(pa.array(order))
            for a, b in zip(starts, ends, strict=True):
                self._seq += 1
                name = f"part-{self.run.run}-{self.writer_id}-{self._seq:06d}.parquet"
                out.append(_Group(kind, int(part[a]), int(day[a]), table.slice(a, b - a), name))
        return out

    def _table(self, c: _Chunk) -> pa.Table | None:
        """A chunk as an Arrow table of its kind's schema, or None (counted) if it does
        not fit."""
        try:
            names = [n for n in c.columns if n != "wall_s"]
            schema = schema_of(c.kind, names)
            arrays = [_array(c.columns[n], schema.field(n).type) for n in names]
            wall = c.columns.get("wall_s")
            wall_col = pa.array(np.full(c.n, c.wall_s) if wall is None else wall, pa.float64())
            run = pa.DictionaryArray.from_arrays(
                pa.array(np.zeros(c.n, dtype=np.int32)), pa.array([self.run.run])
            )
            parts = np.broadcast_to(np.asarray(c.parts, dtype=np.int32), (c.n,))
            fixed = FIXED[c.kind]
            head = [("run", run), ("wall_s", wall_col)]
            cols = dict(head + list(zip(names, arrays, strict=True)))
            order = [f.name for f in fixed if f.name in cols] + [
                n for n in names if n not in fixed.names
            ]
            table = pa.table({n: cols[n] for n in order})
            return table.append_column("__part", pa.array(parts))
        except (KeyError, TypeError, ValueError, pa.ArrowException) as err:
            with self._lock:
                self._counts["malformed"] += c.n
            self._last_error = f"malformed {c.kind} rows: {err}"
            return None

    def _bound(self) -> None:
        """Drop the oldest waiting rows beyond ``max_rows``."""
        held = sum(g.table.num_rows for g in self._pending)
        while self._pending and held > self.max_rows:
            gone = self._pending.popleft()
            held -= gone.table.num_rows
            self._counts["dropped"] += gone.table.num_rows

    def _directory(self, group: _Group) -> Path:
        vessel, boiler = self._parts[group.part]
        date = datetime.fromtimestamp(group.day * _DAY_S, UTC).date().isoformat()
        return self.root / group.kind / f"vessel={vessel}" / f"boiler={boiler}" / f"date={date}"

    def _write_group(self, group: _Group) -> bool:
        directory = self._directory(group)
        path = directory / group.name
        if self._write_file(group.table, path, group.kind):
            self._files.setdefault(directory, []).append((0, path))
            if self.compacts:
                self._tier(directory)
            self._counts["written"] += group.table.num_rows
            self._rows[group.kind] += group.table.num_rows
            return True
        return False

    def _write_file(self, table: pa.Table, path: Path, kind: str) -> bool:
        """Write ``table`` to ``path`` through a temporary name; False (counted, the
        temporary removed) if the disk refuses."""
        tmp = path.with_name(f".{path.name}.tmp")
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
            meta = {SCHEMA_KEY: schema_id(kind).encode()}
            write_parquet(table.replace_schema_metadata(meta), tmp, split=kind != "samples")
            os.replace(tmp, path)
            return True
        except OSError as err:
            with contextlib.suppress(OSError):
                tmp.unlink()
            self._counts["write_errors"] += 1
            self._last_error = str(err)
            n = self._counts["write_errors"]
            if n == 1 or n % 100 == 0:
                log(f"cannot write {path.parent} ({err}); rows wait in memory", self.out)
            return False

    def _write_run(self, ended: float | None) -> bool:
        r = self.run
        row = {
            "run": r.run,
            "role": r.role,
            "started_unix_s": r.started_unix_s,
            "started_utc": datetime.fromtimestamp(r.started_unix_s, UTC),
            "ended_unix_s": ended,
            "software_version": r.software_version,
            "model": r.model,
            "host": r.host,
            "settings": json.dumps(r.settings, default=str),
            "manifest": None if r.manifest is None else json.dumps(r.manifest, default=str),
            "params": json.dumps(r.params, default=str),
            "rows": json.dumps(self._rows) if ended is not None else None,
        }
        table = pa.Table.from_pylist([row], schema=RUNS)
        return self._write_file(
            table, self.root / "runs" / f"{r.run}-{self.writer_id}.parquet", "runs"
        )

    # -- the end --------------------------------------------------------------------------

    def health(self) -> StoreHealth:
        with self._lock:
            buffered = self._buffered
            counts = dict(self._counts)
        pending = buffered + sum(g.table.num_rows for g in list(self._pending))
        return StoreHealth(
            ok=pending == 0,
            pending=pending,
            files=sum(len(v) for v in list(self._files.values())),
            last_error=self._last_error,
            **counts,
        )

    def close(self) -> StoreHealth:
        """Stop the writer thread, write what waits (once more), compact this writer's
        files per partition and finish its ``runs`` row; the health at the end."""
        self._closed = True
        self._wake.set()
        if self._thread is not None:
            self._thread.join(60.0)
        health = self.flush()
        if self.compacts and health.ok:
            self._compact()
        self._write_run(ended=time.time())
        return self.health()

    def _tier(self, directory: Path) -> None:
        """Merge a partition's files of one level once ``FANOUT`` of them are there."""
        for level, fanout in enumerate(FANOUT):
            files = self._files[directory]
            same = [f for lv, f in files if lv == level]
            if len(same) < fanout:
                return
            merged = compact(same, directory)
            if merged is None:
                return
            self._files[directory] = [(lv, f) for lv, f in files if f not in same] + [
                (level + 1, merged)
            ]

    def _compact(self, before: str | None = None) -> None:
        """Merge each partition's files into one (``before``: of the days before it)."""
        for directory, files in list(self._files.items()):
            if before is not None and directory.name >= f"date={before}":
                continue
            if len(files) > 1:
                merged = compact([f for _, f in files], directory)
                if merged is not None:
                    self._files[directory] = [(len(FANOUT), merged)]


def compact(files: Sequence[Path], directory: Path) -> Path | None:
    """Files of one partition merged into one under the first's name (None, the files
    left as they are, if the disk refuses); samples sorted by signal, then arrival."""
    first = files[0]
    tmp = directory / f".{first.name}.tmp"
    try:
        tables = [pq.read_table(f) for f in files]
        table = pa.concat_tables(tables, promote_options="default")
        kind = directory.parent.parent.parent.name
        if kind == "samples":
            keys = pa.table(
                {"s": table.column("signal").cast(pa.string()), "a": table.column("arrival")}
            )
            order = pc.sort_indices(keys, sort_keys=[("s", "ascending"), ("a", "ascending")])
            table = table.take(order)
        meta = tables[0].schema.metadata
        write_parquet(table.replace_schema_metadata(meta), tmp, split=kind != "samples")
        os.replace(tmp, first)
    except (OSError, pa.ArrowException):
        with contextlib.suppress(OSError):
            tmp.unlink()
        return None
    for f in files[1:]:
        with contextlib.suppress(OSError):
            f.unlink()
    return first


def write_parquet(table: pa.Table, path: Path, split: bool = True) -> None:
    """One Parquet file, zstd. ``split``: floats split by byte stream (their exponents
    and leading mantissa bytes compress apart: states and forecasts some 30 % smaller
    than plain zstd), everything else dictionary-encoded, as is ``wall_s`` (one value per
    drain) and a forecast's ``lead_s`` (the same at every issue). Samples are not split:
    their quantized values take a dictionary better, and DuckDB reads them faster so."""
    floats: list[str] = []
    if split:
        floats = [f.name for f in table.schema if pa.types.is_floating(f.type)]
        floats += [
            f.name
            for f in table.schema
            if pa.types.is_list(f.type) and pa.types.is_floating(f.type.value_type)
        ]
        floats = [n for n in floats if n not in ("wall_s", "lead_s")]
    pq.write_table(
        table,
        path,
        compression=COMPRESSION,
        use_dictionary=[f.name for f in table.schema if f.name not in floats],
        use_byte_stream_split=floats or False,
    )


def _array(values: Any, type_: pa.DataType) -> pa.Array:
    """``values`` as an Arrow array of ``type_`` (dictionary strings from strings)."""
    if isinstance(values, pa.Array | pa.ChunkedArray):
        return values if values.type == type_ else values.cast(type_)
    if pa.types.is_dictionary(type_):
        return pa.array(values, pa.string()).dictionary_encode().cast(type_)
    return pa.array(values, type_)
