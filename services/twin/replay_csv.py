"""A data logger's CSV export replayed through the twin (docs/replay.md has the format).

One row per reading, in the order the logger took them::

    t_s,vessel,boiler,signal,value,unit,quality,seq,wall_s
    0.0,aurora,b1,drum_pressure,16.02,bar(g),,,
    0.0,aurora,b1,level_a,1.5,mm,,,

``t_s``, ``vessel``, ``boiler``, ``signal`` and ``value`` are required; ``unit`` (checked
against the signal's, docs/sensors.md), ``quality`` (flags separated by ``;``: ``bad``,
``out_of_range``, …), ``seq`` (per signal; default: the row's count of its signal),
``source`` (default ``csv``) and ``wall_s`` (Unix s, for the feed watch; default: the
twin's own clock, the newest sample time it accepted, so that a refused sample's time
moves nothing) are optional. The rows of one time (consecutive rows of the same ``t_s``) are one
scan: each boiler's readings of it go, as a sensor batch document, through the live
intake (its decoding and checks), then a round of the filter and its diagnosis.

A row the twin cannot use (a time or value that is not a number, an unknown signal, a
wrong unit, an unknown boiler with --manifest) is counted by its reason, with the first
line of each reason in the summary; no row stops the replay.
"""

from __future__ import annotations

import csv
import math
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import TextIO

import orjson

from services.bus.schemas import QUALITY_FLAGS, SensorBatch
from services.bus.zenoh_config import JSON
from services.manifest import BoilerSpec, Manifest, VesselSpec, to_toml
from services.twin.intake import Intake, Item
from twin_core.model.rating import UNITS

REQUIRED = ("t_s", "vessel", "boiler", "signal", "value")
OPTIONAL = ("unit", "quality", "seq", "source", "wall_s")
SOURCE = "csv"
_JSON_TEXT = str(JSON)
NO_VALUE = "no value, as quality bad"
TAKEN = frozenset({NO_VALUE})
"""Reasons of rows that are taken all the same (a reading known to be bad, not a value)."""


class CsvError(ValueError):
    """A CSV that cannot be replayed at all (no such file, no header, a column missing)."""


@dataclass
class Rejects:
    """Rows left out (or taken as bad), by reason, with the first line of each reason."""

    counts: dict[str, int] = field(default_factory=dict)
    first: dict[str, str] = field(default_factory=dict)

    def add(self, reason: str, where: str) -> None:
        self.counts[reason] = self.counts.get(reason, 0) + 1
        self.first.setdefault(reason, where)

    def lines(self) -> list[str]:
        return [
            f"csv: {n} rows {'taken' if reason in TAKEN else 'left out'}: {reason} "
            f"(first: {self.first[reason]})"
            for reason, n in sorted(self.counts.items())
        ]


@dataclass(frozen=True)
class Row:
    t_s: float
    wall_s: float | None
    vessel: str
    boiler: str
    reading: dict[str, object]
    source: str


def _open(path: Path) -> tuple[TextIO, csv.DictReader[str]]:
    try:
        f = path.open(newline="", encoding="utf-8")
    except OSError as err:
        raise CsvError(f"{path}: {err.strerror or err}") from None
    reader = csv.DictReader(f)
    try:
        header = reader.fieldnames or []
    except (UnicodeDecodeError, csv.Error):
        f.close()
        raise CsvError(
            f"{path}: neither a voyage store (a directory) nor a CSV export (UTF-8 text); "
            "docs/replay.md"
        ) from None
    missing = [c for c in REQUIRED if c not in header]
    if missing:
        f.close()
        raise CsvError(
            f"{path}: columns {', '.join(missing)} missing (header: {','.join(header) or 'none'};"
            f" required: {','.join(REQUIRED)}; docs/replay.md)"
        )
    return f, reader


def row_counts(path: Path) -> dict[tuple[str, str], int]:
    """Rows per (vessel, boiler) the CSV names, in the order they first appear."""
    f, reader = _open(path)
    seen: dict[tuple[str, str], int] = {}
    with f:
        try:
            for rec in reader:
                v, b = (rec.get("vessel") or "").strip(), (rec.get("boiler") or "").strip()
                if v and b:
                    seen[(v, b)] = seen.get((v, b), 0) + 1
        except UnicodeDecodeError as err:
            where = f"line {reader.line_num + 1}"
            raise CsvError(f"{path}: {where}: not UTF-8 text ({err.reason})") from None
    if not seen:
        raise CsvError(f"{path}: no row names a vessel and a boiler")
    return seen


def boilers_of(path: Path) -> list[tuple[str, list[str]]]:
    """The vessels and their boilers the CSV names, in the order they first appear."""
    vessels: dict[str, list[str]] = {}
    for v, b in row_counts(path):
        vessels.setdefault(v, []).append(b)
    return list(vessels.items())


SPARSE = 0.01
"""A boiler with fewer rows than this share of the median boiler's is likely a typo."""


def sparse_boilers(path: Path) -> list[str]:
    """Warnings for the boilers the CSV names in a few rows only (a mistyped name makes a
    boiler of its own, which then alarms as silent)."""
    counts = row_counts(path)
    median = sorted(counts.values())[len(counts) // 2]
    return [
        f"csv: boiler {v}/{b} has {n} rows against a median of {median}: a mistyped name?"
        for (v, b), n in counts.items()
        if n < SPARSE * median
    ]


def manifest_for(path: Path, model: str) -> str:
    """A manifest of the CSV's boilers, all of ``model``, as TOML."""
    vessels = boilers_of(path)
    try:
        doc = Manifest(
            vessels=[
                VesselSpec(name=v, boilers=[BoilerSpec(name=b, model=model) for b in bs])
                for v, bs in vessels
            ]
        )
    except ValueError as err:  # a name that is no key chunk
        raise CsvError(f"{path}: {' '.join(str(err).split())}") from None
    return to_toml(doc)


def rows(path: Path, rejects: Rejects) -> Iterator[Row]:
    """The CSV's usable rows, in order; the others counted in ``rejects``."""
    f, reader = _open(path)
    seqs: dict[tuple[str, str, str], int] = {}
    width = len(reader.fieldnames or [])
    with f:
        try:
            for rec in reader:
                where = f"line {reader.line_num}"
                given = sum(v is not None for k, v in rec.items() if k is not None)
                if given < width or None in rec:
                    rejects.add("wrong number of fields", f"{where}: {given} of {width}")
                    continue
                row = _row(rec, seqs, rejects, where)
                if row is not None:
                    yield row
        except UnicodeDecodeError as err:
            where = f"line {reader.line_num + 1}"
            raise CsvError(f"{path}: {where}: not UTF-8 text ({err.reason})") from None


def _number(text: str | None) -> float | None:
    try:
        x = float(text) if text not in (None, "") else math.nan
    except ValueError:
        return None
    return x


def _row(
    rec: dict[str, str | None],
    seqs: dict[tuple[str, str, str], int],
    rejects: Rejects,
    where: str,
) -> Row | None:
    t = _number(rec.get("t_s"))
    if t is None or not math.isfinite(t):
        rejects.add("t_s not a number", f"{where}: {rec.get('t_s')!r}")
        return None
    signal = (rec.get("signal") or "").strip()
    unit = UNITS.get(signal)
    if unit is None:
        rejects.add("unknown signal", f"{where}: {signal!r}")
        return None
    given_unit = (rec.get("unit") or "").strip()
    if given_unit and given_unit != unit:
        rejects.add("wrong unit", f"{where}: {signal} in {given_unit!r}, not {unit!r}")
        return None
    value = _number(rec.get("value"))
    if value is None:
        rejects.add("value not a number", f"{where}: {rec.get('value')!r}")
        return None
    flags = [q.strip() for q in (rec.get("quality") or "").split(";") if q.strip()]
    unknown = [q for q in flags if q not in QUALITY_FLAGS]
    if unknown:
        rejects.add("unknown quality flag", f"{where}: {unknown[0]!r}")
        return None
    if not math.isfinite(value):  # no value: a reading known to be bad, as a gateway sends it
        rejects.add(NO_VALUE, where)
        value, flags = 0.0, sorted({*flags, "bad"})
    vessel, boiler = (rec.get("vessel") or "").strip(), (rec.get("boiler") or "").strip()
    key = (vessel, boiler, signal)
    seq_text = rec.get("seq")
    if seq_text not in (None, ""):
        try:
            seq = int(str(seq_text))
        except ValueError:
            rejects.add("seq not an integer", f"{where}: {seq_text!r}")
            return None
    else:
        seq = seqs.get(key, -1) + 1
    seqs[key] = seq
    wall = _number(rec.get("wall_s"))
    reading = {"signal": signal, "value": value, "unit": unit, "t_s": t, "seq": seq}
    if flags:
        reading["quality"] = flags
    return Row(
        t,
        wall if wall is not None and math.isfinite(wall) else None,
        vessel,
        boiler,
        reading,
        (rec.get("source") or "").strip() or SOURCE,
    )


def scans(path: Path, rejects: Rejects) -> Iterator[tuple[float | None, list[Row]]]:
    """The rows grouped into scans (consecutive rows of one time), with their wall time
    (None: the CSV gives none)."""
    scan: list[Row] = []
    for row in rows(path, rejects):
        if scan and row.t_s != scan[-1].t_s:
            yield scan[0].wall_s, scan
            scan = []
        scan.append(row)
    if scan:
        yield scan[0].wall_s, scan


def items_of(scan: list[Row], prefix: str) -> list[Item]:
    """A scan as the bus would carry it: one sensor batch document per boiler and source."""
    by: dict[tuple[str, str, str], list[dict[str, object]]] = {}
    for r in scan:
        by.setdefault((r.vessel, r.boiler, r.source), []).append(r.reading)
    items = []
    for (vessel, boiler, source), readings in by.items():
        doc = {"schema": SensorBatch.SCHEMA, "source": source, "samples": readings}
        items.append((f"{prefix}/{vessel}/{boiler}/batch/sensor", orjson.dumps(doc), _JSON_TEXT))
    return items


def offer_scan(intake: Intake, scan: list[Row], prefix: str) -> list[Item]:
    """The scan's items for one group's intake (the rows of its boilers)."""
    mine = [r for r in scan if (r.vessel, r.boiler) in intake.index]
    return items_of(mine, prefix) if mine else []
