"""The voyage store's tables: one Arrow schema per kind, versioned in each file's metadata.

Every kind but ``runs`` is kept per vessel, boiler and UTC day (of the wall clock at
which the rows were taken in), as hive partitions the readers turn back into columns:
``{root}/{kind}/vessel=V/boiler=B/date=YYYY-MM-DD/part-{run}-{role}-{n}.parquet``. The
partition keys are not repeated inside the files. ``runs`` is one file per writer of a
run: ``{root}/runs/{run}-{role}.parquet``.

Times: ``t_s`` and the other ``_s`` columns are seconds of sensor time (the clock the
sensors stamp their samples with, as on the bus); ``wall_s`` is the wall clock (Unix
seconds, UTC) at which the twin or the recorder took the row in. Units as on the bus
(docs/zenoh.md): a state's and a forecast's values are in their ``unit``.

A schema change that an old reader would misread makes a new version of that kind
(``boiler-twin/store/{kind}/2``); readers look at ``boiler_twin.schema`` in the file's
metadata. Columns may be added at the end of a version (readers use ``union_by_name``).
"""

from __future__ import annotations

from typing import Final, Literal

import pyarrow as pa

Kind = Literal["samples", "states", "forecasts", "alarms", "faults"]
KINDS: Final[tuple[Kind, ...]] = ("samples", "states", "forecasts", "alarms", "faults")
"""The kinds partitioned by vessel, boiler and day (``runs`` is the run table)."""
SCHEMA_KEY: Final = b"boiler_twin.schema"
PARTITIONS: Final = ("vessel", "boiler", "date")
HIVE_TYPES: Final = {"vessel": "VARCHAR", "boiler": "VARCHAR", "date": "DATE"}

_STR = pa.dictionary(pa.int32(), pa.string())
"""Strings that repeat (signals, verdicts, run ids): dictionary-encoded in memory too."""
_F64_LIST = pa.list_(pa.float64())

SAMPLES: Final = pa.schema(
    [
        ("run", _STR),
        ("arrival", pa.int64()),  # the sample's place in the order the twin took samples in
        ("batch", pa.int64()),  # the offer (one drain's usable samples) it came in
        ("round", pa.int64()),  # the loop's step (advance, diagnosis) it was offered before
        ("wall_s", pa.float64()),  # wall clock when offered [Unix s]
        ("t_s", pa.float64()),  # the sample's own time [sensor s]
        ("signal", _STR),
        ("value", pa.float64()),  # as offered; null where its quality was bad (NaN)
        ("seq", pa.int64()),
        ("source", _STR),
        ("epoch", pa.int64()),
        ("verdict", _STR),  # twin_core.twin.stream.Verdict's value
    ]
)
"""Raw sensor samples as the twin offered them to its core, in arrival order, with the
aligner's verdict; what a replay feeds through the same code path."""

STATES_BASE: Final = pa.schema(
    [
        ("run", _STR),
        ("wall_s", pa.float64()),
        ("t_s", pa.float64()),
        ("model", _STR),
        ("status", _STR),
    ]
)
"""The fixed columns of a state; then, for each of the model's variables and the
engineering signals (``drum_pressure`` [bar(g)], ``drum_level`` [mm]), a column of its
mean named after it and ``{name}_std``, its standard deviation, in its unit."""

FORECASTS: Final = pa.schema(
    [
        ("run", _STR),
        ("wall_s", pa.float64()),
        ("issued_t_s", pa.float64()),
        ("signal", _STR),  # drum_pressure, drum_level, steam_flow, fuel/feed/steam_valve
        ("unit", _STR),
        ("horizon_s", pa.float64()),
        ("coverage", pa.float64()),  # of the band, e.g. 0.9
        ("assumption", _STR),
        ("demand_std_1min_pct", pa.float64()),
        ("governor_step_s", pa.float64()),
        ("lead_s", _F64_LIST),  # seconds after issued_t_s
        ("mean", _F64_LIST),
        ("lower", _F64_LIST),
        ("upper", _F64_LIST),
        ("crossings", pa.string()),  # JSON list of this signal's predicted crossings, or null
    ]
)
"""One row per forecast issued and signal: its curves as lists over ``lead_s``."""

ALARMS: Final = pa.schema(
    [
        ("run", _STR),
        ("wall_s", pa.float64()),
        ("t_s", pa.float64()),
        ("alarm", _STR),
        ("state", _STR),
        ("previous", _STR),
        ("priority", _STR),
        ("message", pa.string()),
        ("value", pa.float64()),
        ("limit", pa.float64()),
        ("user", pa.string()),
        ("comment", pa.string()),
    ]
)
"""Alarm transitions (the bus's AlarmEvent), in the order the twin published them."""

FAULTS: Final = pa.schema(
    [
        ("run", _STR),
        ("wall_s", pa.float64()),
        ("t_s", pa.float64()),  # when the simulator reported it
        ("fault_id", _STR),
        ("kind", _STR),
        ("target", _STR),
        ("start_s", pa.float64()),
        ("end_s", pa.float64()),
        ("magnitude", pa.float64()),
        ("active", pa.bool_()),
    ]
)
"""Fault truths where a simulator runs (the bus's FaultTruth): each fault when it is
defined and whenever it starts or ends."""

RUNS: Final = pa.schema(
    [
        ("run", pa.string()),
        ("role", pa.string()),  # twin, sensors, recorder
        ("started_unix_s", pa.float64()),
        ("started_utc", pa.timestamp("us", tz="UTC")),
        ("ended_unix_s", pa.float64()),  # null while the run goes on
        ("software_version", pa.string()),
        ("model", pa.string()),
        ("host", pa.string()),
        ("settings", pa.string()),  # JSON
        ("manifest", pa.string()),  # JSON, or null
        ("params", pa.string()),  # JSON: per model, its parameters and state names
        ("rows", pa.string()),  # JSON: rows written per kind, at the end
    ]
)
"""One row per writer of a run (the twin's, the simulator's, a recorder's)."""

FIXED: Final[dict[str, pa.Schema]] = {
    "samples": SAMPLES,
    "states": STATES_BASE,
    "forecasts": FORECASTS,
    "alarms": ALARMS,
    "faults": FAULTS,
    "runs": RUNS,
}


def schema_id(kind: str) -> str:
    return f"boiler-twin/store/{kind}/1"


def schema_of(kind: str, names: list[str]) -> pa.Schema:
    """The schema of a table of ``kind`` with the columns ``names``: the fixed columns'
    types, and float64 for a state's variables (``states`` alone has columns of its own).
    KeyError naming the column that does not belong."""
    fixed = FIXED[kind]
    fields = []
    for name in names:
        i = fixed.get_field_index(name)
        if i >= 0:
            fields.append(fixed.field(i))
        elif kind == "states":
            fields.append(pa.field(name, pa.float64()))
        else:
            raise KeyError(f"{kind} has no column {name!r}")
    return pa.schema(fields, metadata={SCHEMA_KEY: schema_id(kind).encode()})
