"""``/vessels/{vessel}/boilers/{boiler}/history/{kind}``: a boiler's states, sensor
samples, forecasts as issued and alarm transitions out of the voyage store (the
``store`` setting), by sensor or wall-clock time, raw or per interval, a page at a time,
as JSON, CSV or Parquet (services/store/history.py does the DuckDB side)."""

from __future__ import annotations

import base64
import binascii
import io
import re
from datetime import datetime
from typing import Annotated, Any, Literal

import duckdb
import orjson
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.csv as pacsv
import pyarrow.parquet as pq
from fastapi import APIRouter, Path, Query, Request
from fastapi.responses import Response

from api.contract import rules
from api.deps import BoilerDep, SettingsDep
from api.errors import ApiError, limit_exceeded, responses
from api.schemas import HistoryPage
from services.bus import BoilerId
from services.store.history import (
    Agg,
    History,
    HistoryError,
    HistoryKind,
    HistoryQuery,
    Page,
    wall_of,
)

router = APIRouter(prefix="/vessels", tags=["history"])

PARQUET = "application/vnd.apache.parquet"
MEDIA = {"json": "application/json", "csv": "text/csv", "parquet": PARQUET}
Format = Literal["json", "csv", "parquet"]

HISTORY_RULES = (
    "since_s at most until_s, since at most until",
    "agg only with interval_s",
    "alarms raw only (no interval_s); forecasts per interval with agg = last only",
    "signal for samples and forecasts only; columns for states only, each one of theirs",
    "limit at most the server's max_history_rows",
    "cursor as a page of the same query gave it",
)


def history_of(request: Request) -> History:
    """The store's reader, opened at the first ask; 503 where no store is configured."""
    history: History | None = getattr(request.app.state, "history", None)
    if history is not None:
        return history
    root = request.app.state.settings.store
    if root is None:
        raise ApiError(503, "store_unavailable", "no voyage store is configured (--store)")
    if not root.is_dir():
        raise ApiError(503, "store_unavailable", f"the voyage store {root} does not exist yet")
    history = request.app.state.history = History(root)
    return history


def encode_cursor(key: tuple[Any, ...]) -> str:
    return base64.urlsafe_b64encode(orjson.dumps(list(key))).decode().rstrip("=")


def decode_cursor(text: str) -> tuple[Any, ...]:
    try:
        key = orjson.loads(base64.urlsafe_b64decode(text + "=" * (-len(text) % 4)))
    except (ValueError, binascii.Error):
        key = None
    if not isinstance(key, list) or not key or not all(_scalar(v) for v in key):
        raise ApiError(
            422,
            "validation_error",
            "query.cursor: not a cursor this API gave",
            field="query.cursor",
        )
    return tuple(key)


def _scalar(v: Any) -> bool:
    return isinstance(v, str | int | float) and not isinstance(v, bool)


def _format(request: Request, fmt: Format | None) -> Format:
    """``format`` where given, else the first of CSV or Parquet the Accept header names,
    else JSON."""
    if fmt is not None:
        return fmt
    accept = request.headers.get("accept", "")
    for part in accept.split(","):
        media = part.split(";", 1)[0].strip().lower()
        for name, known in MEDIA.items():
            if media == known:
                return name  # type: ignore[return-value]  # a key of MEDIA
    return "json"


def _window(lo: float | None, hi: float | None, name: str) -> None:
    if lo is not None and hi is not None and hi < lo:
        raise ApiError(
            422,
            "validation_error",
            f"query.{name}: must not be before since",
            field=f"query.{name}",
        )


def _flat(table: pa.Table) -> pa.Table:
    """List columns (a forecast's curves) as JSON text, for CSV."""
    for i, f in enumerate(table.schema):
        if pa.types.is_list(f.type):
            text = [
                None if v is None else orjson.dumps(v).decode() for v in table.column(i).to_pylist()
            ]
            table = table.set_column(i, f.name, pa.array(text, pa.string()))
        elif pa.types.is_dictionary(f.type):
            table = table.set_column(i, f.name, pc.cast(table.column(i), pa.string()))
    return table


def _body(page: Page, fmt: Format, meta: dict[str, Any]) -> bytes:
    table = page.table
    if fmt == "parquet":
        out = io.BytesIO()
        pq.write_table(table, out, compression="zstd")
        return out.getvalue()
    if fmt == "csv":
        out = io.BytesIO()
        if table.num_columns:
            pacsv.write_csv(_flat(table), out)
        return out.getvalue()
    data = {name: table.column(name).to_pylist() for name in table.column_names}
    doc = {**meta, "columns": table.column_names, "rows": table.num_rows, "data": data}
    return orjson.dumps(doc)


_EXAMPLE = {
    "kind": "states",
    "vessel": "aurora",
    "boiler": "b1",
    "resolution": "60s",
    "agg": "mean",
    "columns": ["t_s", "run", "wall_s", "model", "status", "drum_pressure", "rows"],
    "rows": 2,
    "data": {
        "t_s": [0.0, 60.0],
        "run": ["20261220T063142Z-cdcce6", "20261220T063142Z-cdcce6"],
        "wall_s": [1798761659.9, 1798761719.9],
        "model": ["seed", "seed"],
        "status": ["ok", "ok"],
        "drum_pressure": [15.94, 15.97],
        "rows": [600, 600],
    },
    "next_cursor": "WzYwLjAsIjIwMjYxMjIwVDA2MzE0MlotY2RjY2U2Il0",
    "next": "/v1/vessels/aurora/boilers/b1/history/states?interval_s=60&cursor=WzYwLjAs…",
}
_ANSWERS = {
    **responses(404, 503),
    200: {
        "description": "one page: JSON (columns of arrays), CSV (a header row) or Parquet; "
        "the next page's address in the `Link` header (rel=next) and, in JSON, `next`",
        "content": {
            "application/json": {"example": _EXAMPLE},
            "text/csv": {"schema": {"type": "string"}},
            PARQUET: {"schema": {"type": "string", "format": "binary"}},
        },
    },
}

Kind = Annotated[
    HistoryKind,
    Path(description="states, samples (raw sensor readings), forecasts (as issued), alarms"),
]
Seconds = Annotated[float | None, Query(allow_inf_nan=False)]


@router.get(
    "/{vessel}/boilers/{boiler}/history/{kind}",
    summary="A boiler's history out of the voyage store: raw or per interval, paginated",
    description="Rows of the voyage store (docs/store.md has the columns) in a time range "
    "of sensor time (`since_s` ≤ t < `until_s`) and of wall-clock time (`since` ≤ "
    "`wall_s` < `until`, RFC 3339), ordered by sensor time, run and a tie-breaker; raw, "
    "or per `interval_s` of sensor time with `agg` of every numeric column (and `rows`, "
    "the rows summarised). A page holds `limit` rows; `next` (JSON) and the `Link` header "
    "give the next page. `format` (or an `Accept` of text/csv or "
    "application/vnd.apache.parquet) downloads the page as CSV or Parquet.",
    response_model=HistoryPage,
    responses=_ANSWERS,
    openapi_extra=rules(*HISTORY_RULES),
)
def get_boiler_history(
    request: Request,
    settings: SettingsDep,
    boiler: BoilerDep,
    kind: Kind,
    since_s: Annotated[Seconds, Query(description="from this sensor time [s]")] = None,
    until_s: Annotated[Seconds, Query(description="before this sensor time [s]")] = None,
    since: Annotated[datetime | None, Query(description="from this wall-clock time")] = None,
    until: Annotated[datetime | None, Query(description="before this wall-clock time")] = None,
    interval_s: Annotated[
        float | None,
        Query(
            gt=0,
            le=86_400,
            allow_inf_nan=False,
            description="aggregate per this many seconds of sensor time; absent: raw rows",
            examples=[60],
        ),
    ] = None,
    agg: Annotated[
        Agg | None, Query(description="per interval: mean (default), min, max or last")
    ] = None,
    signal: Annotated[
        list[str] | None,
        Query(max_length=20, description="samples, forecasts: these signals only"),
    ] = None,
    columns: Annotated[
        list[str] | None,
        Query(max_length=100, description="states: these columns only (the keys always)"),
    ] = None,
    run: Annotated[str | None, Query(max_length=100, description="this run only")] = None,
    limit: Annotated[int, Query(ge=1, description="rows in a page")] = 1000,
    cursor: Annotated[
        str | None, Query(max_length=2000, description="where the page starts (`next_cursor`)")
    ] = None,
    format: Annotated[
        Format | None, Query(description="json, csv or parquet; absent: from Accept, else json")
    ] = None,
) -> Response:
    _window(since_s, until_s, "until_s")
    since_wall = None if since is None else wall_of(since)
    until_wall = None if until is None else wall_of(until)
    _window(since_wall, until_wall, "until")
    if agg is not None and interval_s is None:
        raise ApiError(422, "validation_error", "query.agg: needs interval_s", field="query.agg")
    if limit > settings.max_history_rows:
        raise limit_exceeded(
            "max_history_rows", settings.max_history_rows, f"limit = {limit}", field="query.limit"
        )
    fmt = _format(request, format)
    q = HistoryQuery(
        kind=kind,
        vessel=boiler.vessel,
        boiler=boiler.boiler,
        since_s=since_s,
        until_s=until_s,
        since_wall_s=since_wall,
        until_wall_s=until_wall,
        interval_s=interval_s,
        agg=agg or "mean",
        signals=tuple(signal or ()),
        columns=tuple(columns or ()),
        run=run,
        after=None if cursor is None else decode_cursor(cursor),
        limit=limit,
    )
    page = _read(history_of(request), q, boiler)
    return _answer(request, page, q, fmt)


def _read(history: History, q: HistoryQuery, boiler: BoilerId) -> Page:
    """The page of ``q``, the store's failures as the API's problems."""
    try:
        page = history.page(q)
    except HistoryError as exc:
        raise ApiError(
            422, "validation_error", f"query.{exc.field}: {exc}", field=f"query.{exc.field}"
        ) from None
    except (duckdb.ConversionException, duckdb.BinderException) as exc:
        if q.after is not None:
            raise ApiError(
                422,
                "validation_error",
                "query.cursor: not one of this query's",
                field="query.cursor",
            ) from None
        raise ApiError(503, "store_unavailable", f"the store cannot be read: {exc}") from None
    except duckdb.Error as exc:
        raise ApiError(503, "store_unavailable", f"the store cannot be read: {exc}") from None
    if page is None:
        raise ApiError(
            404,
            "no_history",
            f"the voyage store holds no {q.kind} of {boiler}",
            field="path.boiler",
        )
    return page


def _answer(request: Request, page: Page, q: HistoryQuery, fmt: Format) -> Response:
    """The page as JSON, CSV or Parquet, with the next page's link."""
    headers = {}
    nxt = None
    next_cursor = None if page.next_key is None else encode_cursor(page.next_key)
    if next_cursor is not None:
        nxt = str(request.url.include_query_params(cursor=next_cursor))
        nxt = nxt[len(str(request.base_url)) - 1 :]  # the path and query, as the request's
        headers["Link"] = f'<{nxt}>; rel="next"'
    raw = q.interval_s is None
    meta = {
        "kind": q.kind,
        "vessel": q.vessel,
        "boiler": q.boiler,
        "resolution": "raw" if raw else f"{q.interval_s:g}s",
        "agg": None if raw else q.agg,
        "next_cursor": next_cursor,
        "next": nxt,
    }
    if fmt != "json":
        name = re.sub(r"[^\w.-]", "_", f"{q.vessel}-{q.boiler}-{q.kind}.{fmt}", flags=re.ASCII)
        headers["Content-Disposition"] = f'attachment; filename="{name}"'
    return Response(_body(page, fmt, meta), media_type=MEDIA[fmt], headers=headers)
