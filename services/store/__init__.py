"""The voyage store: everything a twin takes in and puts out, per vessel, boiler and day,
as Parquet files that DuckDB, pandas, polars or a cluster engine read directly
(docs/store.md). ``StoreWriter`` writes (batched, on a thread of its own, never in the
twin's way); ``VoyageStore`` reads with DuckDB."""

from services.store.reader import VoyageStore
from services.store.writer import RunInfo, StoreHealth, StoreWriter, new_run_id

__all__ = ["RunInfo", "StoreHealth", "StoreWriter", "VoyageStore", "new_run_id"]
