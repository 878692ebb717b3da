"""One boiler's history out of the voyage store: a time range, raw or per interval, a page
at a time (keyset pagination), through DuckDB.

``History(root).page(query)`` reads only the boiler's own partition directories
(``{kind}/vessel=V/boiler=B/date=D/``, listed here rather than globbed, so that a name
with glob characters is taken literally), and of those only the days the wall-clock
range touches; within the files DuckDB skips the row groups whose sensor times lie
outside the range (Parquet statistics). Rows come ordered by their sensor time, then
their run and a tie-breaker per kind (``KINDS[kind].order``); a page's last row's key is
where the next page starts (``Page.next_key``), so that a page asked again gives the
same rows while the twin writes newer ones.

Aggregated (``interval_s``): per run and interval of sensor time (``t_s`` is the
interval's start; samples per signal too), each numeric column's mean, min, max or last
value, with ``rows``, the rows it summarises; a state's ``model`` and ``status`` are the
interval's last, ``wall_s`` its latest. Forecasts are thinned rather than averaged: the
last forecast issued in each interval per signal (``agg`` = ``last`` only); alarm
transitions are events, served raw only.

Per-minute rollups: a query of states or samples per a whole number of minutes, with its
sensor-time bounds on whole minutes and its wall-clock bounds on whole UTC days (or
none), is answered from each file's rollup per run, minute (and signal): every numeric
column's sum, count, min, max and last, computed once per version of the file (its path,
mtime and size; a closed day's compacted file never changes) and kept in memory
(``MAX_ROLLUPS``). The answer is the same as from the rows (a mean is the sums over the
counts); the first ask of a day pays the rollup, the next ones a few milliseconds.
"""

from __future__ import annotations

import threading
from collections import OrderedDict
from collections.abc import Sequence
from dataclasses import dataclass
from datetime import UTC, date, datetime
from pathlib import Path
from typing import Any, Final, Literal

import duckdb
import pyarrow as pa

from services.store.schemas import KINDS

HistoryKind = Literal["states", "samples", "forecasts", "alarms"]
Agg = Literal["mean", "min", "max", "last"]
HISTORY_KINDS: Final[tuple[HistoryKind, ...]] = ("states", "samples", "forecasts", "alarms")
assert set(HISTORY_KINDS) <= set(KINDS)


@dataclass(frozen=True)
class KindSpec:
    """How a kind is ordered and aggregated."""

    time: str  # its sensor-time column
    order: tuple[str, ...]  # the page order (the time first), unique per row
    per: tuple[str, ...] = ()  # kept apart when aggregated (samples and forecasts: signal)
    aggs: tuple[Agg, ...] = ("mean", "min", "max", "last")  # the aggregations it takes


SPECS: Final[dict[str, KindSpec]] = {
    "states": KindSpec("t_s", ("t_s", "run", "wall_s")),
    "samples": KindSpec("t_s", ("t_s", "run", "arrival"), per=("signal",)),
    "forecasts": KindSpec("issued_t_s", ("issued_t_s", "run", "signal"), ("signal",), ("last",)),
    "alarms": KindSpec("t_s", ("t_s", "run", "wall_s", "alarm"), aggs=()),
}
NOT_AGGREGATED: Final = {"run", "t_s", "wall_s", "arrival", "batch", "round", "seq", "epoch"}
"""Numeric columns of states and samples that are keys or counters, not measurements."""


class HistoryError(ValueError):
    """A query the store cannot answer as asked: ``field`` names the query parameter."""

    def __init__(self, field: str, message: str) -> None:
        super().__init__(message)
        self.field = field


@dataclass(frozen=True)
class HistoryQuery:
    """What one page asks: whose history, which range, at which resolution."""

    kind: HistoryKind
    vessel: str
    boiler: str
    since_s: float | None = None  # sensor time, from (inclusive)
    until_s: float | None = None  # sensor time, before (exclusive)
    since_wall_s: float | None = None  # wall clock [Unix s], from (inclusive)
    until_wall_s: float | None = None  # wall clock, before (exclusive)
    interval_s: float | None = None  # None: raw rows
    agg: Agg = "mean"
    signals: tuple[str, ...] = ()  # samples, forecasts: these signals only
    columns: tuple[str, ...] = ()  # states: these columns only (and the keys)
    run: str | None = None  # this run only
    after: tuple[Any, ...] | None = None  # the key the page starts after
    limit: int = 1000


@dataclass(frozen=True)
class Page:
    table: pa.Table
    next_key: tuple[Any, ...] | None  # None: the last page
    key_names: tuple[str, ...]


def _literal(text: str) -> str:
    return "'" + text.replace("'", "''") + "'"


def _quote(name: str) -> str:
    return '"' + name.replace('"', '""') + '"'


def _day(d: Path) -> date | None:
    try:
        return date.fromisoformat(d.name.removeprefix("date="))
    except ValueError:
        return None


def _day_start(d: date) -> float:
    return datetime(d.year, d.month, d.day, tzinfo=UTC).timestamp()


class History:
    """The store at ``root``, read for histories; one DuckDB database (its Parquet
    metadata cached) and a cursor of it per query, so that threads query at once."""

    def __init__(self, root: Path) -> None:
        self.root = Path(root)
        self._db = duckdb.connect()
        self._db.execute("SET enable_progress_bar = false")
        self._db.execute("SET parquet_metadata_cache = true")
        self._lock = threading.Lock()
        self._rollups: OrderedDict[tuple[str, int, int], pa.Table] = OrderedDict()
        # the rollups of a set of file versions as a table of the database (a query of a
        # native table is cheaper than of a registered Arrow table, bound at every ask)
        self._tables: OrderedDict[tuple[tuple[str, int, int], ...], str] = OrderedDict()
        self._made = 0

    def boiler_dir(self, kind: str, vessel: str, boiler: str) -> Path:
        return self.root / kind / f"vessel={vessel}" / f"boiler={boiler}"

    def files(self, q: HistoryQuery) -> list[Path] | None:
        """The boiler's files of the days the wall range touches; None where the store
        holds no file of the boiler's kind at all."""
        where = self.boiler_dir(q.kind, q.vessel, q.boiler)
        if not where.is_dir():
            return None
        days = [d for d in where.iterdir() if d.is_dir() and _day(d) is not None]
        every = [f for d in days for f in d.iterdir() if _is_data(f)]
        if not every:
            return None
        picked = []
        for d in sorted(days):
            start = _day_start(_day(d))  # type: ignore[arg-type]  # filtered above
            if q.since_wall_s is not None and start + 86_400 <= q.since_wall_s:
                continue
            if q.until_wall_s is not None and start >= q.until_wall_s:
                continue
            picked += sorted(f for f in d.iterdir() if _is_data(f))
        return picked

    def _cursor(self) -> duckdb.DuckDBPyConnection:
        with self._lock:
            return self._db.cursor()

    def columns(self, db: duckdb.DuckDBPyConnection, source: str) -> dict[str, str]:
        """The source's columns and their DuckDB types."""
        rows = db.sql(f"DESCRIBE SELECT * FROM {source}").fetchall()
        return {str(r[0]): str(r[1]) for r in rows}

    def page(self, q: HistoryQuery) -> Page | None:
        """One page of ``q``; None where the store holds nothing of this boiler's kind.
        HistoryError naming the parameter for a query the kind cannot take."""
        files = self.files(q)
        if files is None:
            return None
        spec = SPECS[q.kind]
        key_names = _keys(q, spec)
        if q.after is not None and len(q.after) != len(key_names):
            raise HistoryError("cursor", "the cursor is not one of this query's")
        if not files:
            return Page(pa.table({}), None, key_names)
        source = (
            "read_parquet(["
            + ", ".join(_literal(str(f)) for f in files)
            + "], union_by_name = true)"
        )
        db = self._cursor()
        try:
            if _rolls_up(q):
                name, names = self._minutes_table(db, q.kind, files)
                sql, params = _rollup_sql(q, spec, names, key_names, name)
            else:
                cols = self.columns(db, source)
                sql, params = _sql(q, spec, source, cols, key_names)
            table = db.sql(sql, params=params).to_arrow_table()
        finally:
            db.close()
        if table.num_rows > q.limit:
            table = table.slice(0, q.limit)
            last = {n: table.column(n)[q.limit - 1].as_py() for n in key_names}
            return Page(table, tuple(last[n] for n in key_names), key_names)
        return Page(table, None, key_names)

    def _minutes_table(
        self, db: duckdb.DuckDBPyConnection, kind: str, files: list[Path]
    ) -> tuple[str, list[str]]:
        """The name of a table of the files' per-minute rollups, and its columns: made
        once per set of file versions (the last MAX_TABLES kept)."""
        key = tuple(_version(f) for f in files)
        with self._lock:
            name = self._tables.get(key)
            if name is not None:
                self._tables.move_to_end(key)
        if name is None:
            minutes = self._minutes(db, kind, files)
            with self._lock:
                name = self._tables.get(key)
                if name is None:
                    self._made += 1
                    name = f"minutes_{self._made}"
                    db.register("_minutes_new", minutes)
                    db.execute(f"CREATE TABLE {name} AS SELECT * FROM _minutes_new")
                    db.unregister("_minutes_new")
                    self._tables[key] = name
                    while len(self._tables) > MAX_TABLES:
                        _, old = self._tables.popitem(last=False)
                        db.execute(f"DROP TABLE IF EXISTS {old}")
        cols = db.execute(f"DESCRIBE {name}").fetchall()
        return name, [str(r[0]) for r in cols]

    def _minutes(self, db: duckdb.DuckDBPyConnection, kind: str, files: list[Path]) -> pa.Table:
        """The files' per-minute rollups, each computed once per version of its file."""
        parts = []
        for f in files:
            key = _version(f)
            with self._lock:
                table = self._rollups.get(key)
                if table is not None:
                    self._rollups.move_to_end(key)
            if table is None:
                source = f"read_parquet([{_literal(str(f))}], hive_partitioning = false)"
                table = db.sql(_minute_sql(kind, source, self.columns(db, source))).to_arrow_table()
                with self._lock:
                    self._rollups[key] = table
                    while len(self._rollups) > MAX_ROLLUPS:
                        self._rollups.popitem(last=False)
            parts.append(table)
        return pa.concat_tables(parts, promote_options="permissive")

    def latest_run(self, kind: str, vessel: str, boiler: str) -> str | None:
        """The latest run (run ids start with their UTC start) with rows of the boiler."""
        q = HistoryQuery(kind, vessel, boiler)  # type: ignore[arg-type]  # one of KINDS
        files = self.files(q)
        if not files:
            return None
        source = "read_parquet([" + ", ".join(_literal(str(f)) for f in files) + "])"
        db = self._cursor()
        try:
            row = db.execute(f"SELECT max(run::VARCHAR) FROM {source}").fetchone()
        finally:
            db.close()
        return None if row is None else row[0]

    def close(self) -> None:
        self._db.close()


def _version(f: Path) -> tuple[str, int, int]:
    """A file's version: its path, modification time and size."""
    st = f.stat()
    return (str(f), st.st_mtime_ns, st.st_size)


def _is_data(f: Path) -> bool:
    return f.suffix == ".parquet" and not f.name.startswith(".")


def _keys(q: HistoryQuery, spec: KindSpec) -> tuple[str, ...]:
    if q.interval_s is None:
        return spec.order
    return (spec.time, "run", *spec.per)


def _check(q: HistoryQuery, spec: KindSpec, cols: dict[str, str]) -> list[str]:
    """The query's parameters against the kind; the state columns asked for."""
    if q.interval_s is not None and q.agg not in spec.aggs:
        if not spec.aggs:
            raise HistoryError("interval_s", f"{q.kind} are served raw only (no interval_s)")
        raise HistoryError("agg", f"{q.kind} per interval take agg = last only")
    if q.signals and "signal" not in cols:
        raise HistoryError("signal", f"{q.kind} have no signal column")
    if not q.columns:
        return []
    if q.kind != "states":
        raise HistoryError("columns", "columns selects the columns of states only")
    unknown = [c for c in q.columns if c not in cols]
    if unknown:
        known = ", ".join(c for c in cols if c not in NOT_AGGREGATED)
        raise HistoryError("columns", f"states have no column {unknown[0]!r} (they have {known})")
    return list(q.columns)


def _where(
    q: HistoryQuery, t: str, extra: Sequence[tuple[str, float | None]]
) -> tuple[str, list[Any]]:
    """The query's WHERE clause over time column ``t`` (with the ``extra`` conditions
    that apply), and its parameters: the sensor-time range, the run, the signals, and
    the cursor's start (which prunes row groups; an interval's start is below its rows)."""
    where: list[str] = []
    params: list[Any] = []
    for text, value in (
        (f"{t} >= ?", q.since_s),
        (f"{t} < ?", q.until_s),
        *extra,
        ("run = ?", q.run),
    ):
        if value is not None:
            where.append(text)
            params.append(value)
    if q.signals:
        where.append(f"signal IN ({', '.join('?' for _ in q.signals)})")
        params += list(q.signals)
    if q.after is not None:
        where.append(f"{t} >= ?")
        params.append(q.after[0])
    return ("WHERE " + " AND ".join(where)) if where else "", params


def _sql(
    q: HistoryQuery,
    spec: KindSpec,
    source: str,
    cols: dict[str, str],
    key_names: Sequence[str],
) -> tuple[str, list[Any]]:
    """The page's SQL and its parameters."""
    chosen = _check(q, spec, cols)
    t = _quote(spec.time)
    walls = (("wall_s >= ?", q.since_wall_s), ("wall_s < ?", q.until_wall_s))
    cond, params = _where(q, t, walls)
    fixed = [c for c in cols if c in spec.order or c in spec.per or c == spec.time]
    if q.interval_s is None:
        picked = [c for c in cols if c not in ("vessel", "boiler", "date")]
        if chosen:
            picked = [c for c in picked if c in fixed or c in chosen or c in ("model", "status")]
        body = f"SELECT {', '.join(_quote(c) for c in picked)} FROM {source} {cond}"
    else:
        body = _aggregated(q, spec, source, cols, chosen, cond)
    return _page_sql(body, params, q, key_names)


def _page_sql(
    body: str, params: list[Any], q: HistoryQuery, key_names: Sequence[str]
) -> tuple[str, list[Any]]:
    """``body`` ordered by the page's keys, after the cursor's, one row past the limit."""
    keys = ", ".join(_quote(k) for k in key_names)
    after = ""
    if q.after is not None:
        after = f"WHERE ({keys}) > ({', '.join('?' for _ in key_names)})"
    limit = f"ORDER BY {keys} LIMIT {int(q.limit) + 1}"
    return f"SELECT * FROM ({body}) {after} {limit}", params + list(q.after or ())


def _aggregated(
    q: HistoryQuery,
    spec: KindSpec,
    source: str,
    cols: dict[str, str],
    chosen: list[str],
    cond: str,
) -> str:
    iv = repr(float(q.interval_s))  # type: ignore[arg-type]  # aggregated: set
    t = _quote(spec.time)
    bucket = f"floor({t} / {iv}) * {iv}"
    per = ", ".join(["run", *spec.per])
    if q.kind == "forecasts":  # thinned: the last issued per interval and signal
        rest = [c for c in cols if c not in ("vessel", "boiler", "date")]
        return (
            f"SELECT {', '.join(_quote(c) for c in rest)} FROM {source} {cond} "
            f"QUALIFY row_number() OVER (PARTITION BY {per}, {bucket} ORDER BY {t} DESC) = 1"
        )
    numeric = _numeric(cols)
    if chosen:
        numeric = [c for c in numeric if c in chosen]
    fn = {"mean": "avg({c})", "min": "min({c})", "max": "max({c})", "last": "arg_max({c}, {t})"}
    values = [f"{fn[q.agg].format(c=_quote(c), t=t)} AS {_quote(c)}" for c in numeric]
    labels = [f"arg_max({c}, {t}) AS {c}" for c in ("model", "status") if c in cols]
    wall = ["max(wall_s) AS wall_s"] if "wall_s" in cols else []
    select = [f"{bucket} AS {t}", per, *wall, *labels, *values, "count(*) AS rows"]
    return f"SELECT {', '.join(select)} FROM {source} {cond} GROUP BY ALL"


MINUTE: Final = 60.0
MAX_ROLLUPS: Final = 512
"""Per-minute rollups kept (one per file version: a closed day's file is one)."""
MAX_TABLES: Final = 64
"""Tables of rollups kept in the database (one per set of file versions asked)."""


def _whole(x: float | None, unit: float) -> bool:
    return x is None or float(x) % unit == 0


def _rolls_up(q: HistoryQuery) -> bool:
    """Whether a query can be answered from per-minute rollups: states or samples per a
    whole number of minutes, its sensor-time bounds on whole minutes, its wall-clock
    bounds on whole UTC days (which select files, not rows)."""
    return (
        q.kind in ("states", "samples")
        and q.interval_s is not None
        and _whole(q.interval_s, MINUTE)
        and _whole(q.since_s, MINUTE)
        and _whole(q.until_s, MINUTE)
        and _whole(q.since_wall_s, 86_400.0)
        and _whole(q.until_wall_s, 86_400.0)
    )


def _numeric(cols: dict[str, str]) -> list[str]:
    return [
        c
        for c, kind in cols.items()
        if kind in ("DOUBLE", "FLOAT", "BIGINT", "INTEGER") and c not in NOT_AGGREGATED
    ]


def _minute_sql(kind: str, source: str, cols: dict[str, str]) -> str:
    """One file's rollup: per run, minute of sensor time (and signal), each numeric
    column's sum, count, min, max and last, the rows, the latest wall_s and t_s."""
    spec = SPECS[kind]
    per = ", ".join(["run", *spec.per])
    stats = []
    for c in _numeric(cols):
        qc = _quote(c)
        stats += [
            f"sum({qc}) AS {_quote(c + '__sum')}",
            f"count({qc}) AS {_quote(c + '__n')}",
            f"min({qc}) AS {_quote(c + '__min')}",
            f"max({qc}) AS {_quote(c + '__max')}",
            f"arg_max({qc}, t_s) AS {_quote(c + '__last')}",
        ]
    labels = [f"arg_max({c}, t_s) AS {c}" for c in ("model", "status") if c in cols]
    select = [
        "floor(t_s / 60) * 60 AS minute",
        per,
        "max(wall_s) AS wall_s",
        "max(t_s) AS t_max",
        *labels,
        *stats,
        "count(*) AS rows",
    ]
    return f"SELECT {', '.join(select)} FROM {source} GROUP BY ALL"


def _rollup_sql(
    q: HistoryQuery,
    spec: KindSpec,
    names: Sequence[str],
    key_names: Sequence[str],
    table: str = "minutes",
) -> tuple[str, list[Any]]:
    """The page's SQL over the rollups' ``table`` (the same rows as ``_aggregated``
    over the files gives, in the same columns)."""
    numeric = [n.removesuffix("__sum") for n in names if n.endswith("__sum")]
    raw = {c: "DOUBLE" for c in numeric} | {
        n: "VARCHAR" for n in names if n in ("signal", "model", "status")
    }
    chosen = _check(q, spec, raw)
    if chosen:
        numeric = [c for c in numeric if c in chosen]

    def stat(c: str, suffix: str) -> str:
        return _quote(c + suffix)

    fn = {
        "mean": lambda c: f"sum({stat(c, '__sum')}) / sum({stat(c, '__n')})",
        "min": lambda c: f"min({stat(c, '__min')})",
        "max": lambda c: f"max({stat(c, '__max')})",
        "last": lambda c: f"arg_max({stat(c, '__last')}, t_max)",
    }
    values = [f"{fn[q.agg](c)} AS {_quote(c)}" for c in numeric]
    iv = repr(float(q.interval_s))  # type: ignore[arg-type]  # rolled up: set
    t = _quote(spec.time)
    per = ", ".join(["run", *spec.per])
    labels = [f"arg_max({c}, t_max) AS {c}" for c in ("model", "status") if c in names]
    select = [f"floor(minute / {iv}) * {iv} AS {t}", per, "max(wall_s) AS wall_s"]
    select += [*labels, *values, "sum(rows)::BIGINT AS rows"]
    cond, params = _where(q, "minute", ())
    body = f"SELECT {', '.join(select)} FROM {table} {cond} GROUP BY ALL"
    return _page_sql(body, params, q, key_names)


def wall_of(moment: datetime) -> float:
    """A wall-clock moment as Unix seconds (a naive one taken as UTC)."""
    if moment.tzinfo is None:
        moment = moment.replace(tzinfo=UTC)
    return moment.timestamp()
