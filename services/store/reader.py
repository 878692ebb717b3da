"""Reading the voyage store with DuckDB: one view per kind over its partition tree.

``VoyageStore(root).query(sql)`` runs SQL over the views ``samples``, ``states``,
``forecasts``, ``alarms``, ``faults`` and ``runs`` (hive partitioning turns the
directories back into the columns ``vessel``, ``boiler`` and ``date``; files of several
versions of a state's columns are read by name) and returns an Arrow table, whose
columns ``to_numpy()`` gives as arrays. A kind with no file yet is an empty view of its
fixed columns, so a query over a young store runs and finds nothing.

``samples_in_order`` gives what a replay needs: one boiler's raw samples of one run in
the order the twin took them in, with the offers and rounds they came in.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import duckdb
import pyarrow as pa

from services.store.schemas import FIXED, HIVE_TYPES, KINDS, PARTITIONS


def _literal(text: str) -> str:
    return "'" + text.replace("'", "''") + "'"


class VoyageStore:
    """A store's Parquet tree under ``root``, as DuckDB views (see the module)."""

    def __init__(self, root: Path, connection: duckdb.DuckDBPyConnection | None = None) -> None:
        self.root = Path(root)
        self.db = connection if connection is not None else duckdb.connect()
        self.db.execute("SET enable_progress_bar = false")  # no bar on a replay's terminal
        self.refresh()

    def refresh(self) -> None:
        """(Re)declare the views, e.g. once a kind's first files are written."""
        hive = "{" + ", ".join(f"{_literal(k)}: {_literal(v)}" for k, v in HIVE_TYPES.items()) + "}"
        for kind in (*KINDS, "runs"):
            files = self.root / kind
            pattern = "*.parquet" if kind == "runs" else "*/*/*/*.parquet"
            if any(files.glob(pattern)):
                options = "union_by_name = true"
                if kind != "runs":
                    options += f", hive_partitioning = true, hive_types = {hive}"
                source = f"read_parquet({_literal(str(files / pattern))}, {options})"
                self.db.execute(f"CREATE OR REPLACE VIEW {kind} AS SELECT * FROM {source}")
            else:
                self.db.execute(f"CREATE OR REPLACE VIEW {kind} AS {_empty(kind)}")

    def query(self, sql: str, params: list[Any] | None = None) -> pa.Table:
        """The result of ``sql`` (``?`` placeholders filled from ``params``) as Arrow."""
        result = self.db.sql(sql, params=params or None)
        if result is None:
            raise ValueError(f"not a query: {sql!r}")
        return result.to_arrow_table()

    def samples_in_order(self, vessel: str, boiler: str, run: str | None = None) -> pa.Table:
        """One boiler's raw samples of ``run`` (default: its latest run) in the order the
        twin took them in: what a replay offers again, batch by batch, round by round."""
        if run is None:
            latest = self.query(
                "SELECT max(run::VARCHAR) AS run FROM samples WHERE vessel = ? AND boiler = ?",
                [vessel, boiler],
            )
            run = latest.column("run")[0].as_py()
        return self.query(
            "SELECT * EXCLUDE (vessel, boiler, date) FROM samples "
            "WHERE vessel = ? AND boiler = ? AND run = ? ORDER BY arrival",
            [vessel, boiler, run],
        )

    def close(self) -> None:
        self.db.close()


def _empty(kind: str) -> str:
    """A query of no rows with the kind's fixed columns (and its partition columns)."""
    cols = [f"CAST(NULL AS {_duck_type(f.type)}) AS {_quote(f.name)}" for f in FIXED[kind]]
    if kind != "runs":
        cols += [f"CAST(NULL AS {HIVE_TYPES[p]}) AS {p}" for p in PARTITIONS]
    return f"SELECT {', '.join(cols)} WHERE false"


def _quote(name: str) -> str:
    return '"' + name.replace('"', '""') + '"'


def _duck_type(t: pa.DataType) -> str:
    if pa.types.is_dictionary(t) or pa.types.is_string(t):
        return "VARCHAR"
    if pa.types.is_list(t):
        return f"{_duck_type(t.value_type)}[]"
    if pa.types.is_timestamp(t):
        return "TIMESTAMPTZ"
    return {"double": "DOUBLE", "int64": "BIGINT", "bool": "BOOLEAN"}[str(t)]
