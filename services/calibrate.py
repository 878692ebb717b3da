"""``boiler-twin calibrate``'s shell: a recorded voyage read, fitted by the core
(twin_core.model.calibrate), the result written as JSON (docs/calibrate.md).

The source is a voyage store (docs/store.md: its ``samples`` of one twin run, the
aligner's accepted ones) or a data logger's CSV (docs/replay.md; read by
services/twin/replay_csv.py's parser, bad rows counted as a replay counts them).
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from services.store import VoyageStore
from services.twin import replay_csv
from twin_core.model import calibrate as core
from twin_core.model import calibrate_bell
from twin_core.model.instruments import default_rating
from twin_core.model.models import get_model
from twin_core.model.rating import SIGNALS, Rating

SCHEMA = "boiler-twin/calibration/1"
FITS: dict[str, tuple[Any, Any]] = {
    "seed": (core.grid, core.calibrate),
    "bell_astrom": (calibrate_bell.grid, calibrate_bell.calibrate),
}
"""Each model's grid and fit (the seed's linear predictor, bell_astrom's extended one)."""


class CalibrateError(ValueError):
    """A source or a request that cannot be calibrated; the message is the line printed."""


@dataclass
class Recorded:
    """One vessel's samples of a voyage, as columns (boiler and signal as indices)."""

    source: str
    run: str | None
    vessel: str
    model: str
    boilers: list[str]
    boiler: np.ndarray
    signal: np.ndarray
    t_s: np.ndarray
    value: np.ndarray
    notes: list[str] = field(default_factory=list)
    rating: Rating | None = None  # the boilers' rating, where the source says (a store)


def read_store(
    root: Path, run: str | None, vessel: str | None, boilers: Sequence[str], model: str | None
) -> Recorded:
    """The accepted samples of a store's twin run (default: the latest)."""
    if not (root / "samples").is_dir() and not (root / "runs").is_dir():
        raise CalibrateError(f"{root}: not a voyage store (no samples/ or runs/; docs/store.md)")
    store = VoyageStore(root)
    try:
        if run is None:
            got = store.query("SELECT max(run::VARCHAR) AS run FROM samples").column("run")
            run = got[0].as_py() if len(got) else None
            if run is None:
                raise CalibrateError(f"{root}: the store has no samples")
        vessels = [
            v.as_py()
            for v in store.query(
                "SELECT DISTINCT vessel::VARCHAR AS v FROM samples WHERE run = ? ORDER BY v", [run]
            ).column("v")
        ]
        if not vessels:
            sql = "SELECT DISTINCT run::VARCHAR AS r FROM samples ORDER BY r"
            runs = ", ".join(r.as_py() for r in store.query(sql).column("r")) or "none"
            raise CalibrateError(f"{root}: no samples of run {run!r}; runs: {runs}")
        vessel = _one_vessel(vessel, vessels, f"{root} run {run}")
        table = store.query(
            "SELECT boiler::VARCHAR AS boiler, signal, t_s, value FROM samples "
            "WHERE run = ? AND vessel = ? AND verdict = 'accepted' ORDER BY boiler, t_s",
            [run, vessel],
        )
        ratings = _ratings(store, run)
        models = store.query(
            "SELECT DISTINCT model FROM runs WHERE run = ? AND model IS NOT NULL", [run]
        ).column("model")
        known = sorted({m.as_py() for m in models})
        if model is None:
            model = known[0] if len(known) == 1 else "seed"
        elif known and model not in known:  # a run's own model is what its samples are of
            raise CalibrateError(
                f"--model {model}: run {run} of {root} ran {', '.join(known)}; calibrate it as "
                f"that (leave out --model)"
            )
    finally:
        store.close()
    names = [str(b) for b in table.column("boiler").to_pylist()]
    signals = [str(s) for s in table.column("signal").to_pylist()]
    values = table.column("value").to_numpy(zero_copy_only=False)
    rec = _columns(
        str(root), run, vessel, model, boilers, names, signals,
        table.column("t_s").to_numpy(), np.asarray(values, dtype=float), [],
    )  # fmt: skip
    mine = {ratings[b] for b in rec.boilers if b in ratings}
    if len(mine) > 1:
        raise CalibrateError(
            f"{root} run {run}: its boilers have {len(mine)} ratings "
            f"({', '.join(f'{b}: {ratings[b]}' for b in rec.boilers if b in ratings)}): "
            "calibrate those of one rating at a time (--boiler)"
        )
    return replace(rec, rating=mine.pop()) if mine else rec


def _ratings(store: VoyageStore, run: str) -> dict[str, Rating]:
    """Each boiler's rating as the run's twin kept it (its group's, services.twin.storage)."""
    out: dict[str, Rating] = {}
    rows = store.query("SELECT params FROM runs WHERE run = ? AND params IS NOT NULL", [run])
    for text in rows.column("params").to_pylist():
        try:
            doc = json.loads(text)
            rating = Rating(**doc["rating"]) if isinstance(doc.get("rating"), dict) else None
        except (ValueError, TypeError, KeyError):
            continue  # a writer that keeps no rating (the sensors')
        if rating is not None:
            out.update(dict.fromkeys(map(str, doc.get("boilers", [])), rating))
    return out


def read_csv(path: Path, vessel: str | None, boilers: Sequence[str], model: str | None) -> Recorded:
    """A data logger's CSV (docs/replay.md), by replay's parser."""
    try:
        vessels = [v for v, _ in replay_csv.boilers_of(path)]
        vessel = _one_vessel(vessel, vessels, str(path))
        rejects = replay_csv.Rejects()
        names, signals, t, v = [], [], [], []
        for row in replay_csv.rows(path, rejects):
            if row.vessel != vessel:
                continue
            r = row.reading
            bad = "bad" in (r.get("quality") or ())  # type: ignore[operator]
            names.append(row.boiler)
            signals.append(str(r["signal"]))
            t.append(row.t_s)
            v.append(float("nan") if bad else float(r["value"]))  # type: ignore[arg-type]
    except replay_csv.CsvError as err:
        raise CalibrateError(str(err)) from None
    return _columns(
        str(path), None, vessel, model or "seed", boilers, names, signals,
        np.asarray(t, dtype=float), np.asarray(v, dtype=float), rejects.lines(),
    )  # fmt: skip


def _one_vessel(vessel: str | None, vessels: list[str], where: str) -> str:
    if vessel is None:
        if len(vessels) > 1:
            raise CalibrateError(
                f"{where} has vessels {', '.join(vessels)}; choose one with --vessel"
            )
        return vessels[0]
    if vessel not in vessels:
        raise CalibrateError(f"{where}: no vessel {vessel!r}; vessels: {', '.join(vessels)}")
    return vessel


def _columns(
    source: str,
    run: str | None,
    vessel: str,
    model: str,
    wanted: Sequence[str],
    names: list[str],
    signals: list[str],
    t_s: np.ndarray,
    value: np.ndarray,
    notes: list[str],
) -> Recorded:
    heard = list(dict.fromkeys(names))
    boilers = list(wanted) if wanted else heard
    missing = [b for b in boilers if b not in heard]
    if missing:
        raise CalibrateError(
            f"{source}: no samples for boiler {missing[0]!r} of vessel {vessel!r}; "
            f"boilers: {', '.join(heard) or 'none'}"
        )
    index = {b: i for i, b in enumerate(boilers)}
    sig_index = {s: j for j, s in enumerate(SIGNALS)}
    b = np.array([index.get(n, -1) for n in names], dtype=np.int64)
    j = np.array([sig_index.get(s, -1) for s in signals], dtype=np.int64)
    keep = (b >= 0) & (j >= 0)
    return Recorded(
        source, run, vessel, model, boilers, b[keep], j[keep], t_s[keep], value[keep], notes
    )


def read(
    source: Path,
    run: str | None = None,
    vessel: str | None = None,
    boilers: Sequence[str] = (),
    model: str | None = None,
) -> Recorded:
    """A store directory or a CSV file; CalibrateError naming what is wrong."""
    kind = "store" if source.is_dir() else "csv" if source.exists() else None
    if kind is None:
        raise CalibrateError(f"{source}: no such file or directory")
    if kind == "csv" and run is not None:
        raise CalibrateError(f"--run {run}: a CSV has no runs; --run is for a voyage store")
    if kind == "store":
        return read_store(source, run, vessel, boilers, model)
    return read_csv(source, vessel, boilers, model)


@dataclass(frozen=True)
class Outcome:
    document: dict[str, Any]
    result: core.Calibration
    notes: list[str]

    def lines(self) -> list[str]:
        out = [*self.notes]
        for fit in self.result.fits:
            det = [e for e in fit.estimates if e.determined]
            text = ", ".join(
                f"{e.name} {e.value:.4g}±{e.half_width:.2g}" for e in det
            )  # fmt: skip
            out.append(f"{fit.boiler}: {len(det)} determined ({text or 'none'})")
            for e in fit.estimates:
                if not e.determined:  # (a likeness under 0.5 says nothing: not shown)
                    like = (
                        f" (most like {e.correlated_with}, {e.correlation:.2f})"
                        if e.correlated_with and abs(e.correlation) >= 0.5
                        else ""
                    )
                    out.append(f"  {e.name} undetermined{like}; would need: {e.excitation}")
        return out


def calibrate(
    source: Path,
    out: Path,
    run: str | None = None,
    vessel: str | None = None,
    boilers: Sequence[str] = (),
    model: str | None = None,
    options: core.Options | None = None,
) -> Outcome:
    """Read, fit, write ``out``; CalibrateError (one line) where nothing can be fitted."""
    try:
        m = get_model(model) if model is not None else None
    except ValueError as err:
        raise CalibrateError(f"--model: {err}") from None
    rec = read(source, run, vessel, boilers, m.name if m else None)
    try:
        mod = get_model(rec.model)
        rating = rec.rating or default_rating(mod.name)
        grid, fit = FITS[mod.name]
        voyage = grid(mod, rating, rec.boilers, rec.boiler, rec.signal, rec.t_s, rec.value)
        result = fit(voyage, mod, rating, options=options or core.Options())
    except core.CalibrationError as err:
        raise CalibrateError(f"{source}: {err}") from None
    holes = core.gaps(voyage)
    gap_notes = [
        f"{b}: no pressure or level reading for {sum(e - a for a, e in hs):.0f} s in "
        f"{len(hs)} gap(s), the longest {max(e - a for a, e in hs):.1f} s "
        f"({', '.join(f'{a:.1f}-{e:.1f} s' for a, e in hs[:3])}): the fit bridges them on "
        "the model alone (a twin that fell behind, or a link that dropped)"
        for b, hs in zip(voyage.boilers, holes, strict=True)
        if hs
    ]
    notes = [*rec.notes, *gap_notes]
    nothing = [f.boiler for f in result.fits if not f.params]
    if len(nothing) == len(result.fits):
        first = result.fits[0]
        never = calibrate_bell.HELD if mod.name == calibrate_bell.MODEL else ()
        name = next((n for n in first.undetermined if n not in never), first.undetermined[0])
        raise CalibrateError(
            f"{source}: the voyage determines no coefficient of {', '.join(nothing)} "
            f"(too little excitation; {name} would need: {first.estimate(name).excitation})"
            + (f"; and {gap_notes[0]}" if gap_notes else "")
        )
    doc = document(rec, result, voyage)
    doc["rating"] = asdict(rating)  # what the fit converted the readings with
    for b, hs in zip(voyage.boilers, holes, strict=True):
        if b in doc["boilers"]:
            doc["boilers"][b]["gaps_s"] = [[a, e] for a, e in hs]
    try:
        out.parent.mkdir(parents=True, exist_ok=True)
        out.write_text(json.dumps(doc, indent=2, allow_nan=False) + "\n")
    except OSError as err:
        raise CalibrateError(f"--out {out}: {err.strerror or err}") from None
    return Outcome(doc, result, notes)


def _finite(x: float) -> float | None:
    return x if np.isfinite(x) else None


def document(rec: Recorded, result: core.Calibration, voyage: core.Voyage) -> dict[str, Any]:
    """The result file (docs/calibrate.md): one entry per boiler, each with ``params``,
    the overrides of the nominal set a manifest's ``params`` and ``replay --params`` take."""
    o = result.options
    boilers: dict[str, Any] = {}
    for fit in result.fits:
        offset = fit.estimate(core.OFFSET)
        boilers[fit.boiler] = {
            "params": fit.params,
            "offsets": {"drum_pressure_bar": offset.value} if offset.determined else {},
            "undetermined": fit.undetermined,
            "estimates": {
                e.name: {
                    "value": e.value,
                    "half_width_95": _finite(e.half_width),
                    "unit": e.unit,
                    "nominal": e.nominal,
                    "determined": e.determined,
                    "correlated_with": e.correlated_with,
                    "correlation": e.correlation,
                    "halves": list(e.halves) if e.halves is not None else None,
                    **({"excitation": e.excitation} if e.excitation else {}),
                }
                for e in fit.estimates
            },
            "innovations_rms": dict(fit.rms),
            "process_noise": dict(fit.process_noise),
            "bins": fit.bins,
            "singular_values": [float(f"{s:.4g}") for s in fit.singular_values],
        }
    return {
        "schema": SCHEMA,
        "model": result.model,
        "source": rec.source,
        "run": rec.run,
        "vessel": rec.vessel,
        "t0_s": voyage.t0_s,
        "duration_s": voyage.bins * voyage.dt_s,
        "method": {
            "dt_s": result.dt_s,
            "tolerance": o.tolerance,
            "offset_tolerance": o.offset_tolerance,
            "prior": o.prior,
            "smooth_s": o.smooth_s,
            "burn_s": o.burn_s,
            "hold": list(o.hold),
        },
        "boilers": boilers,
    }
