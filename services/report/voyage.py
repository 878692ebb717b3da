"""A voyage read out of the voyage store for the diagnosis report: one run's metadata,
each boiler's alarm transitions, fault truths and (thinned) states, as plain values.

``load(source, run, vessel, boilers)`` checks what it is given and raises
``ReportError`` with one line naming what is wrong: a path that is missing or no
store, a store with no run, a run or boiler it does not hold.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from services.store.reader import VoyageStore
from services.store.schemas import KINDS

MAX_POINTS = 1000
"""States kept per boiler for the plots: every k-th row, so a long voyage stays small."""


class ReportError(ValueError):
    """Bad input to the report: the message is the one line the command prints."""


@dataclass(frozen=True)
class Writer:
    """One row of ``runs``: a writer of the run (twin, sensors, recorder)."""

    role: str
    started_unix_s: float
    ended_unix_s: float | None
    software_version: str
    model: str
    host: str
    settings: dict[str, Any]
    params: dict[str, Any]
    manifest: dict[str, Any]


@dataclass(frozen=True)
class Transition:
    """One alarm transition as the store keeps it, in published order."""

    t_s: float
    alarm: str
    state: str
    previous: str
    priority: str
    message: str


@dataclass(frozen=True)
class FaultTruth:
    """A fault the simulator ran: its onset (NaN: defined, never started in the run)
    and end (NaN: still on at the end)."""

    fault_id: str
    kind: str
    target: str
    magnitude: float
    onset_s: float
    end_s: float


@dataclass
class BoilerVoyage:
    """One boiler's part of the run."""

    vessel: str
    boiler: str
    model: str
    transitions: list[Transition] = field(default_factory=list)
    faults: list[FaultTruth] = field(default_factory=list)
    states: dict[str, np.ndarray] = field(default_factory=dict)  # column → values, by t_s
    states_total: int = 0  # rows before thinning


@dataclass
class Voyage:
    """What the report shows: the run, its writers, its boilers, the store's other runs."""

    root: Path
    run: str
    writers: list[Writer]
    boilers: list[BoilerVoyage]
    other_runs: list[str]
    t0_s: float
    t1_s: float

    @property
    def twin(self) -> Writer | None:
        return next((w for w in self.writers if w.role == "twin"), None)

    @property
    def recording(self) -> str | None:
        """The rerun recording's path the twin's settings name, if any."""
        w = self.twin
        rrd = w.settings.get("rrd") if w is not None else None
        return str(rrd) if rrd else None


def _json(text: str | None) -> dict[str, Any]:
    if not text:
        return {}
    try:
        value = json.loads(text)
    except json.JSONDecodeError:
        return {}
    return value if isinstance(value, dict) else {}


def _float(x: object, default: float = math.nan) -> float:
    return default if x is None else float(x)  # type: ignore[arg-type]


def open_store(source: Path) -> VoyageStore:
    """The store at ``source``; ReportError if it is missing or not a store."""
    if not source.exists():
        raise ReportError(f"{source}: no such directory")
    if not source.is_dir():
        raise ReportError(f"{source}: not a voyage store (a file, not a directory)")
    present = [k for k in (*KINDS, "runs") if (source / k).is_dir()]
    if not present:
        raise ReportError(
            f"{source}: not a voyage store (none of {', '.join((*KINDS, 'runs'))}/ in it; "
            "docs/store.md)"
        )
    return VoyageStore(source)


def load(
    source: Path,
    run: str | None = None,
    vessel: str | None = None,
    boilers: list[str] | None = None,
) -> Voyage:
    """One run of the store at ``source`` (default its latest), its vessels (or
    ``vessel``) and boilers (or ``boilers``), read for the report."""
    store = open_store(source)
    try:
        return _load(store, source, run, vessel, boilers)
    finally:
        store.close()


def _load(
    store: VoyageStore,
    source: Path,
    run: str | None,
    vessel: str | None,
    boilers: list[str] | None,
) -> Voyage:
    runs = [r["run"] for r in store.query("SELECT DISTINCT run FROM runs ORDER BY run").to_pylist()]
    if not runs:
        raise ReportError(f"{source}: the store holds no run (its runs/ table is empty)")
    if run is None:
        run = runs[-1]
    elif run not in runs:
        raise ReportError(f"--run: no run {run!r} in {source}; runs: {', '.join(runs)}")
    writers = [
        Writer(
            role=r["role"],
            started_unix_s=float(r["started_unix_s"]),
            ended_unix_s=r["ended_unix_s"],
            software_version=r["software_version"] or "",
            model=r["model"] or "",
            host=r["host"] or "",
            settings=_json(r["settings"]),
            params=_json(r["params"]),
            manifest=_json(r["manifest"]),
        )
        for r in store.query(
            "SELECT * FROM runs WHERE run = ? ORDER BY started_unix_s", [run]
        ).to_pylist()
    ]
    found = store.query(
        "SELECT DISTINCT vessel, boiler FROM (SELECT vessel, boiler FROM states WHERE run = ?"
        " UNION ALL SELECT vessel, boiler FROM alarms WHERE run = ?"
        " UNION ALL SELECT vessel, boiler FROM faults WHERE run = ?) ORDER BY vessel, boiler",
        [run, run, run],
    ).to_pylist()
    pairs = [(r["vessel"], r["boiler"]) for r in found]
    if vessel is not None:
        if vessel not in {v for v, _ in pairs}:
            vessels = sorted({v for v, _ in pairs})
            raise ReportError(f"--vessel: no vessel {vessel!r} in run {run}; vessels: {vessels}")
        pairs = [(v, b) for v, b in pairs if v == vessel]
    if boilers:
        unknown = [b for b in boilers if b not in {b for _, b in pairs}]
        if unknown:
            raise ReportError(
                f"--boiler: no boiler {unknown[0]!r} in run {run}; "
                f"boilers: {sorted({b for _, b in pairs})}"
            )
        pairs = [(v, b) for v, b in pairs if b in boilers]
    if not pairs:
        raise ReportError(f"{source}: run {run} holds no state, alarm or fault of any boiler")
    model = next(
        (w.model for w in writers if w.role == "twin"), writers[0].model if writers else ""
    )
    voyage = [_boiler(store, run, v, b, model) for v, b in pairs]
    span = store.query(
        "SELECT min(t_s) AS t0, max(t_s) AS t1 FROM (SELECT t_s FROM states WHERE run = ?"
        " UNION ALL SELECT t_s FROM alarms WHERE run = ?)",
        [run, run],
    ).to_pylist()[0]
    return Voyage(
        root=source,
        run=run,
        writers=writers,
        boilers=voyage,
        other_runs=[r for r in runs if r != run],
        t0_s=_float(span["t0"], 0.0),
        t1_s=_float(span["t1"], 0.0),
    )


def _boiler(store: VoyageStore, run: str, vessel: str, boiler: str, model: str) -> BoilerVoyage:
    key = [run, vessel, boiler]
    where = "WHERE run = ? AND vessel = ? AND boiler = ?"
    # the store keeps transitions in published order (wall_s, then sensor time)
    alarms = store.query(
        f"SELECT t_s, alarm, state, previous, priority, message FROM alarms {where} "
        "ORDER BY wall_s, t_s",
        key,
    ).to_pylist()
    kept = store.query(f"SELECT any_value(model) AS m FROM states {where}", key).column("m")
    out = BoilerVoyage(vessel, boiler, str(kept[0].as_py() or model))
    out.transitions = [
        Transition(
            float(a["t_s"]),
            str(a["alarm"]),
            str(a["state"]),
            str(a["previous"] or ""),
            str(a["priority"] or ""),
            str(a["message"] or ""),
        )
        for a in alarms
    ]
    out.faults = _faults(store, where, key)
    n = int(store.query(f"SELECT count(*) AS n FROM states {where}", key).column("n")[0].as_py())
    every = max(1, math.ceil(n / MAX_POINTS))
    table = store.query(
        "SELECT * EXCLUDE (run, vessel, boiler, date, model, status, wall_s) FROM ("
        f"SELECT *, row_number() OVER (ORDER BY t_s) - 1 AS k_ FROM states {where}) "
        f"WHERE k_ % {every} = 0 ORDER BY t_s",
        key,
    )
    out.states = {
        name: table.column(name).to_numpy(zero_copy_only=False).astype(np.float64)
        for name in table.column_names
        if name != "k_"
    }
    out.states_total = n
    return out


def _faults(store: VoyageStore, where: str, key: list[str]) -> list[FaultTruth]:
    rows = store.query(
        f"SELECT fault_id, kind, target, magnitude, start_s, end_s, active, t_s FROM faults "
        f"{where} ORDER BY t_s, wall_s",
        key,
    ).to_pylist()
    by: dict[str, dict[str, Any]] = {}
    for r in rows:
        f = by.setdefault(r["fault_id"], {**r, "onset": math.nan, "end": _float(r["end_s"])})
        if r["active"] and math.isnan(f["onset"]):
            f["onset"] = _float(r["start_s"], float(r["t_s"]))
        elif not r["active"] and not math.isnan(f["onset"]):
            f["end"] = _float(r["end_s"], float(r["t_s"]))
    return [
        FaultTruth(
            fault_id=str(k),
            kind=str(f["kind"]),
            target=str(f["target"] or ""),
            magnitude=_float(f["magnitude"]),
            onset_s=float(f["onset"]),
            end_s=float(f["end"]),
        )
        for k, f in by.items()
    ]
