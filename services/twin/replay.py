"""Replay: the twin run again over a recorded voyage, offline and as fast as the core goes.

The voyage store keeps every sample the live twin offered its core, in the order it did
(``arrival``), with the offer it came in (``batch``) and the step of the loop before
which it came (``round``: each advance of the filter and each diagnosis the loop asked
for when nothing more waited; services/store/twin.py). A replay offers the same batches
to a ``FleetTwin`` built from the same settings and, where ``round`` moves on, does what
the live loop did there: advance the filter (``advance(defer_diagnostics=True)``, as
live), and diagnose the waiting round alone where the rounds skip one or more (the live
loop's idle steps). States, forecasts and alarm transitions go to a new run of the store
(role ``replay``, its ``replay_of`` naming the source), and to a recording, through the
functions the live loop publishes with (services/twin/publishing.py, with no bus).

What is live-only, and how a replay stands in for it:

- Forecasts come from a thread of their own in a live twin, so the round at which their
  crossings reach the predictive alarms depends on the machine's load. A replay issues
  them on the loop's own rule (a forecast due each ``forecast_every_s`` of fleet time)
  at once: predictive alarms (``PRED_*``) may move by a forecast period.
- The feed watch (COMM_LOSS, ``feed.*``) runs on the wall clock. A replay runs it on the
  recorded wall clock (each sample's ``wall_s``), every ``watch_every_s``; what the
  gateway's liveliness token said is not recorded, so a token lost before the last
  sample shows only as silence. The journal's own alarm (JOURNAL_FAULT) is not replayed.
- Operator actions (acknowledge, shelve …) are not applied again, nor alarm states a
  live twin restored from its journal at its start.

Everything else (the states, every other alarm's transitions at their sensor times) is
the same as live, with the same settings: tests/test_replay.py holds a replay of a demo
to its live run, state for state within 1e-9.

The source may also be a data logger's CSV export (``services/twin/replay_csv.py``,
docs/replay.md), replayed through the live intake's decoding and checks.
"""

from __future__ import annotations

import json
import shutil
import sys
import time
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, TextIO

import numpy as np
import orjson
import pyarrow as pa
import pyarrow.compute as pc
from pydantic import ValidationError

from dashboards.live import RunInfo, TwinRecorder
from services.bus import BoilerId, KeySpace
from services.manifest import (
    ALL_BOILERS,
    Group,
    ManifestError,
    coefficient_sets,
    one_or_each,
    per_boiler,
    pressure_offsets,
)
from services.store import VoyageStore, new_run_id
from services.store.twin import TwinStore
from services.twin import replay_csv
from services.twin.groups import groups_of
from services.twin.intake import Intake, Item, record_samples
from services.twin.loop import twin_config
from services.twin.publishing import (
    AlarmPublisher,
    publish_feed_changes,
    publish_forecasts,
    publish_states,
)
from services.twin.report import fleet_clock
from services.twin.settings import TwinSettings
from services.twin.storage import open_twin_store
from services.twin.watchdog import FeedWatch
from twin_core.model.models import get_model
from twin_core.model.rating import SIGNALS
from twin_core.twin.alarms import parse_alarm_set
from twin_core.twin.fleet import FleetTwin
from twin_core.twin.stream import REJECTED

ROWS_PER_READ = 200_000
"""Samples read from the store at a time (a fleet's voyage need not fit in memory)."""
NOT_REPLAYED = ("JOURNAL_FAULT",)
"""Alarms a replay cannot judge (they watch the live twin's own disk)."""
FIXED_SETTINGS = ("store", "journal", "run_id")
"""Twin settings a replay chooses itself: its outputs go under its own directory."""
_SIGNALS = pa.array(list(SIGNALS))


class ReplayError(ValueError):
    """A source, run or override that cannot be replayed; the message names it."""


@dataclass(frozen=True)
class Overrides:
    """What a replay changes from the recorded run ("what would the twin have said").

    ``model``: another model; ``params``: a JSON file of coefficient overrides for
    every boiler (``{"k": 0.9, …}``, as a manifest's ``params``); ``alarms``: an alarm
    set file for every boiler (docs/alarms.md); ``manifest``: another manifest (its
    groups replace the recorded ones); ``settings``: twin settings by field name
    (``lateness_s``, ``forecast_every_s`` …)."""

    model: str | None = None
    params: Path | None = None
    alarms: Path | None = None
    manifest: Path | None = None
    settings: dict[str, Any] = field(default_factory=dict)


@dataclass
class GroupResult:
    """What a replay of one group did."""

    label: str
    boilers: int
    samples: int = 0
    batches: int = 0
    rounds: int = 0
    forecasts: int = 0
    transitions: int = 0
    sensor_time_s: float = 0.0
    # each boiler's overrides of nominal (boilers without any left out), and the boilers
    # whose sets were fitted to them (calibrated: their diagnostics start from them)
    coefficients: dict[str, dict[str, float]] = field(default_factory=dict)
    calibrated: list[str] = field(default_factory=list)
    pressure_offset_bar: dict[str, float] = field(default_factory=dict)  # taken off readings
    refused: dict[str, int] = field(default_factory=dict)  # the aligner's rejections
    gated: int = 0  # samples the filter's innovation gate left out
    unusable: int = 0  # samples of no usable value (bad quality, range end)


@dataclass
class ReplaySummary:
    """What a replay did, and how its alarm transitions compare with the source run's."""

    source: str
    source_run: str
    run: str
    out: str
    wall_s: float = 0.0
    groups: list[GroupResult] = field(default_factory=list)
    same: int = 0
    only_live: list[dict[str, Any]] = field(default_factory=list)
    only_replay: list[dict[str, Any]] = field(default_factory=list)
    moved: list[dict[str, Any]] = field(default_factory=list)  # a transition at another time
    warnings: list[str] = field(default_factory=list)

    @property
    def samples(self) -> int:
        return sum(g.samples for g in self.groups)

    @property
    def sensor_time_s(self) -> float:
        return max((g.sensor_time_s for g in self.groups), default=0.0)

    @property
    def speed(self) -> float:
        """Sensor time replayed per wall second (× real time)."""
        return self.sensor_time_s / self.wall_s if self.wall_s > 0 else 0.0

    def to_text(self, shown: int = 10) -> str:
        boilers = sum(g.boilers for g in self.groups)
        what = f"run {self.source_run} of {self.source}" if self.source_run else self.source
        lines = [
            f"replayed {what} as run {self.run} in {self.out}",
            f"  {boilers} boilers, {self.samples} samples over {self.sensor_time_s:.1f} s of "
            f"sensor time in {self.wall_s:.2f} s ({self.speed:,.0f}x real time)",
        ]
        for g in self.groups:
            lines.append(
                f"  {g.label}: {g.samples} samples in {g.batches} offers, {g.rounds} rounds, "
                f"{g.forecasts} forecasts, {g.transitions} alarm transitions"
            )
            for b, coeffs in g.coefficients.items():
                text = ", ".join(f"{k} {v:.4g}" for k, v in coeffs.items())
                how = "calibrated" if b in g.calibrated else "overrides of nominal"
                lines.append(f"    {b} coefficients ({how}): {text}")
            for b, x in g.pressure_offset_bar.items():
                lines.append(f"    {b} pressure offset {x:+.3f} bar (taken off its readings)")
            refused = ", ".join(f"{n} {k}" for k, n in sorted(g.refused.items()))
            lines.append(
                f"    refused by the aligner: {refused or 'none'}; unusable values "
                f"{g.unusable}; gated by the filter {g.gated} "
                f"({100 * g.gated / max(g.samples, 1):.1f} %)"
            )
        if self.source_run:
            lines.append(
                f"  alarm transitions: {self.same} as live, {len(self.moved)} moved, "
                f"{len(self.only_live)} only live, {len(self.only_replay)} only in the replay"
            )
            for m in self.moved[:shown]:
                lines.append(
                    f"    moved: {m['boiler']} {m['alarm']} {m['previous']}->{m['state']} "
                    f"at {m['t_s']:.2f} s, live {m['live_t_s']:.2f} s ({m['by_s']:+.2f} s)"
                )
            shown_rows: tuple[tuple[str, list[dict[str, Any]]], ...] = (
                ("only live", self.only_live),
                ("only replay", self.only_replay),
            )
        else:
            lines.append(f"  alarm transitions: {len(self.only_replay)} (no live run to compare)")
            shown_rows = (("replay", self.only_replay),)
        for title, rows in shown_rows:
            for r in rows[:shown]:
                lines.append(
                    f"    {title}: {r['boiler']} {r['alarm']} {r['previous']}->{r['state']} "
                    f"at {r['t_s']:.2f} s"
                )
            if len(rows) > shown:
                lines.append(f"    {title}: … {len(rows) - shown} more")
        lines += [f"  {w}" for w in self.warnings]
        return "\n".join(lines)

    def to_json(self) -> dict[str, Any]:
        return {
            "source": self.source,
            "source_run": self.source_run,
            "run": self.run,
            "out": self.out,
            "wall_s": self.wall_s,
            "sensor_time_s": self.sensor_time_s,
            "samples": self.samples,
            "speed": self.speed,
            "groups": [g.__dict__ for g in self.groups],
            "alarms": {
                "same": self.same,
                "moved": self.moved,
                "only_live": self.only_live,
                "only_replay": self.only_replay,
            },
            "warnings": self.warnings,
        }


# -- the recorded run -----------------------------------------------------------------


@dataclass(frozen=True)
class RecordedRun:
    """A twin run as the store's ``runs`` table has it: its id, its settings (those of
    its first twin writer: the groups of one run share them but for vessel and model)
    and each writer's boilers."""

    run: str
    settings: dict[str, Any]
    manifest: dict[str, Any] | None
    ended_unix_s: float | None = None


def recorded_run(store: VoyageStore, run: str | None) -> RecordedRun:
    """The twin run ``run`` of the store (default: its latest), a live twin's or a
    replay's; ReplayError if none."""
    rows = store.query(
        "SELECT run, settings, manifest, ended_unix_s FROM runs "
        "WHERE role IN ('twin', 'replay') "
        "ORDER BY started_unix_s"
    ).to_pylist()
    if not rows:
        raise ReplayError(f"{store.root}: no twin run in this store (nor a replay's)")
    if run is None:
        chosen = rows[-1]
    else:
        matching = [r for r in rows if r["run"] == run]
        if not matching:
            known = ", ".join(sorted({r["run"] for r in rows}))
            raise ReplayError(f"{store.root}: no twin run {run!r}; runs: {known}")
        chosen = matching[0]
    manifest = orjson.loads(chosen["manifest"]) if chosen["manifest"] else None
    ended = chosen["ended_unix_s"]
    return RecordedRun(chosen["run"], orjson.loads(chosen["settings"]), manifest, ended)


def replay_settings(rec: RecordedRun, out_dir: Path, o: Overrides, run_id: str) -> TwinSettings:
    """The recorded run's settings with the replay's outputs and overrides."""
    fields = set(TwinSettings.model_fields)
    recorded = {k: v for k, v in rec.settings.items() if k in fields}
    base = {
        **recorded,
        "manifest": o.manifest or _recorded_manifest(rec, out_dir),
        "rrd": out_dir / "twin.rrd" if recorded.get("rrd") is not None else None,
        "duration_s": None,
        "idle_timeout_s": None,
    }
    return _settings(base, o, out_dir, run_id)


def _settings(base: dict[str, Any], o: Overrides, out_dir: Path, run_id: str) -> TwinSettings:
    """``base`` with the overrides' settings and the replay's own outputs."""
    unknown = sorted(set(o.settings) - set(TwinSettings.model_fields))
    if unknown:
        raise ReplayError(f"unknown twin settings: {', '.join(unknown)}")
    fixed = sorted(set(o.settings) & set(FIXED_SETTINGS))
    if fixed:
        raise ReplayError(f"a replay sets {', '.join(fixed)} itself (see docs/replay.md)")
    own = {"store": out_dir / "store", "journal": None, "run_id": run_id}
    model = {} if o.model is None else {"model": o.model}
    try:
        return TwinSettings(**{**base, **o.settings, **own, **model})
    except ValidationError as err:
        raise ReplayError(f"replay settings: {settings_error(err)}") from None


def settings_error(err: ValidationError) -> str:
    """A settings validation error in one line: the field, what is wrong, the value."""
    first = err.errors()[0]
    where = ".".join(str(p) for p in first["loc"]) or "settings"
    message = first["msg"].removeprefix("Value error, ")
    return f"{where}: {message} (got {first.get('input')!r})"


def _recorded_manifest(rec: RecordedRun, out_dir: Path) -> Path | None:
    """The manifest the run used: its file if it is still there and the same, else its
    text as kept in the store, written beside the replay's outputs."""
    if rec.manifest is None:
        return None
    path, text = Path(rec.manifest["path"]), str(rec.manifest["text"])
    try:
        if path.read_text() == text:
            return path
    except OSError:
        pass
    copy = out_dir / f"manifest{path.suffix or '.toml'}"
    copy.write_text(text)
    return copy


def replay_groups(settings: TwinSettings, o: Overrides) -> list[Group]:
    """The groups the replay serves, with the overrides' parameters and alarms."""
    try:
        groups = groups_of(settings)
    except (ManifestError, OSError) as err:
        raise ReplayError(f"manifest: {err}") from None
    if o.model is not None:
        groups = [replace(g, model=o.model, params=()) for g in groups]
    if o.params is not None:
        groups = _with_params(groups, o.params)
    if o.alarms is not None:
        try:
            aset = parse_alarm_set(json.loads(o.alarms.read_text()), str(o.alarms))
        except OSError as err:
            raise ReplayError(f"--alarms {o.alarms}: {err.strerror or err}") from None
        except ValueError as err:
            raise ReplayError(f"--alarms {o.alarms}: {' '.join(str(err).split())}") from None
        wrong = sorted({g.model for g in groups if g.model != aset.model})
        if wrong:
            raise ReplayError(f"--alarms {o.alarms} defines alarms of {aset.model}, not {wrong[0]}")
        groups = [replace(g, alarms=str(o.alarms), alarm_set=aset) for g in groups]
    return groups


def _with_params(groups: list[Group], path: Path) -> list[Group]:
    """The groups with ``path``'s coefficients (services.manifest.coefficient_sets): one
    set for all, or a calibration's set per boiler, those boilers calibrated (a boiler
    the file does not name keeps its own); each group stays one core fleet."""
    try:
        sets = coefficient_sets(path, models={g.model for g in groups})
        offsets = pressure_offsets(path)
    except ManifestError as err:
        raise ReplayError(str(err)) from None
    out: list[Group] = []
    for g in groups:
        model = get_model(g.model)
        mine, fitted, offset = [], [], []
        for i, b in enumerate(g.boilers):
            name = next((n for n in (f"{g.vessel}/{b}", b) if n in sets), None)
            given = sets.get(ALL_BOILERS, sets.get(name or "", {}))
            try:
                model.param_set().with_overrides(given, model.param_specs)
            except (KeyError, ValueError) as err:
                raise ReplayError(f"--params {path}: boiler {b}: {err}") from None
            mine.append({**g.boiler_params(i), **given})
            fitted.append(g.boiler_calibrated(i) or name is not None)
            offset.append(offsets.get(name or "", g.boiler_pressure_offset(i)))
        params, calibrated = per_boiler(g.model, mine, fitted)
        pressure = one_or_each(offset)
        out.append(replace(g, params=params, calibrated=calibrated, pressure_offset_bar=pressure))
    known = {b for g in groups for b in g.boilers} | {
        f"{g.vessel}/{b}" for g in groups for b in g.boilers
    }
    unknown = sorted(set(sets) - known - {ALL_BOILERS})
    if unknown:
        raise ReplayError(
            f"--params {path}: no boiler {unknown[0]} in the replay; boilers: "
            f"{', '.join(b for g in groups for b in g.boilers)}"
        )
    return out


# -- one group's loop -------------------------------------------------------------------


Batch = tuple[np.ndarray, ...]
"""One offer: boiler, signal, t_s, seq, value, source code, epoch arrays, and wall_s."""


class GroupReplay:
    """One group's twin, fed batch by batch the way its live loop was (see the module)."""

    def __init__(
        self,
        settings: TwinSettings,
        group: Group,
        recorder: TwinRecorder | None,
        recorded: Sequence[str],
        source: dict[str, Any],
        out: TextIO,
    ) -> None:
        self.settings, self.group = settings, group
        self.boilers = [BoilerId(group.vessel, b) for b in group.boilers]
        s = settings
        self.twin = FleetTwin(len(self.boilers), twin_config(s, group))
        names = {str(b) for b in self.boilers}
        self.recorded = [b for b in self.boilers if str(b) in set(recorded) & names]
        if self.recorded and self.recorded != self.boilers[: len(self.recorded)]:
            self.recorded = []  # the recorder's rows must be the fleet's first boilers
        self.recorder = recorder if self.recorded else None
        self.store: TwinStore | None = open_twin_store(
            s, self.twin, self.boilers, group, out, role="replay", source=source
        )
        self.alarms = AlarmPublisher(
            None,
            KeySpace(s.prefix),
            self.boilers,
            None,
            self.recorder,
            self.recorded,
            store=self.store,
        )
        self.last_state = np.full(len(self.boilers), -np.inf)
        self.next_forecast = -np.inf
        self.feed: FeedWatch | None = None
        self.next_watch = -np.inf
        self.result = GroupResult(
            group.label,
            len(self.boilers),
            coefficients=group.overrides_by_boiler(),
            calibrated=group.calibrated_boilers(),
            pressure_offset_bar=group.pressure_offsets(),
        )
        self.source_names: dict[int, str] = {0: ""}  # the aligner's codes, as read

    def clock(self) -> float:
        """The twin's clock (the newest sample time it accepted; 0 before any): a CSV's
        wall clock where it gives none."""
        c = fleet_clock(self.twin)
        return float(c) if np.isfinite(c) else 0.0

    def _feed(self, wall_s: float) -> FeedWatch:
        if self.feed is None:  # the watch starts with the first samples
            self.feed = FeedWatch(self.boilers, wall_s, self.settings.feed_grace_s)
        return self.feed

    def offer_items(self, intake: Intake, items: list[Item], wall_s: float) -> None:
        """Messages as the bus carried them, through the live intake (a CSV's scans)."""
        feed = self._feed(wall_s)
        self.result.samples += intake.offer(
            self.twin, items, self.recorder, self.recorded, feed, wall_s, self.store
        )
        self.result.batches += 1

    def offer(self, batch: Batch, wall_s: float) -> None:
        """One offer of the store's samples, as the live intake made it."""
        b, j, t, q, v, src, ep = batch
        codes = self.twin.offer_many(b, j, t, q, v, src, ep)
        if self.store is not None:
            self.store.samples(batch, codes, self.source_names, wall_s)
        self._feed(wall_s).heard(b, codes, wall_s)
        if self.recorder is not None:
            record_samples(self.recorder, self.recorded, b, j, t, v, codes)
        self.result.samples += len(b)
        self.result.batches += 1

    def step(self, skipped: bool) -> None:
        """What the live loop did where ``round`` moved on: advance the filter, then (
        ``skipped``: the rounds skip one or more) diagnose the waiting round alone."""
        upd = self.twin.advance(defer_diagnostics=True)
        self.alarms(upd.transitions)
        self.result.transitions += len(upd.transitions)
        self.result.rounds += 1
        if self.store is not None:
            self.store.advanced()
        if len(upd.boilers):
            publish_states(
                self.twin,
                None,
                upd.boilers,
                self.settings.state_every_s,
                self.last_state,
                self.recorder,
                self.recorded,
                self.store,
            )
        if skipped:
            self.diagnose()
        self._between_rounds()

    def diagnose(self) -> None:
        trs = self.twin.diagnose_pending()
        self.alarms(trs)
        self.result.transitions += len(trs)
        if self.store is not None:
            self.store.advanced()

    def _between_rounds(self) -> None:
        clock = fleet_clock(self.twin)
        s = self.settings
        if np.isfinite(clock) and clock >= self.next_forecast and self.twin.initialized.any():
            publish_forecasts(self.twin, None, self.recorder, self.recorded, None, self.store)
            self.result.forecasts += 1
            self.next_forecast = clock + s.forecast_every_s

    def watch(self, wall_s: float) -> None:
        """The feed watch at recorded wall time ``wall_s``, every ``watch_every_s``, and
        the states of boilers whose feed was lost or is back, as live."""
        if self.feed is None or wall_s < self.next_watch:
            return
        self.next_watch = wall_s + self.settings.watch_every_s
        clock = fleet_clock(self.twin)
        trs = self.twin.watch(
            self.feed.silent_s(wall_s), False, clock if np.isfinite(clock) else 0.0
        )
        self.alarms(trs)
        self.result.transitions += len(trs)
        publish_feed_changes(self.twin, None, trs, self.recorder, self.recorded, self.store)

    def finish(self, ended_wall_s: float | None = None) -> list[str]:
        """The last round out and diagnosed, as a live loop stops (``ended_wall_s``: when
        the live run ended, its feed watch's last look); the store closed."""
        self.step(skipped=True)
        if ended_wall_s is not None and np.isfinite(ended_wall_s):
            self.next_watch = -np.inf
            self.watch(ended_wall_s)
        counts = self.twin.aligner.counts
        self.result.refused = {v.value: counts[v.value] for v in REJECTED if counts.get(v.value)}
        self.result.gated = self.twin.counters.gated
        self.result.unusable = self.twin.counters.unusable
        self.result.sensor_time_s = max(0.0, fleet_clock(self.twin))
        self.alarms.close()
        return self.store.close() if self.store is not None else []


def batches(
    store: VoyageStore, run: str, vessel: str, boilers: Sequence[str], source_code: Any
) -> Iterator[tuple[int, float, Batch, dict[int, str]]]:
    """The group's samples of ``run`` as the offers they came in, in their order: (round,
    wall_s, arrays, source names by code), read ``ROWS_PER_READ`` at a time."""
    index = pa.array(list(boilers))
    names: dict[int, str] = {0: ""}
    reader = store.db.sql(
        "SELECT boiler, batch, round, wall_s, t_s, signal, value, seq, source, epoch "
        "FROM samples WHERE run = ? AND vessel = ? AND list_contains(?, boiler) "
        "ORDER BY arrival",
        params=[run, vessel, list(boilers)],
    ).to_arrow_reader(ROWS_PER_READ)
    held: list[pa.RecordBatch] = []  # an offer that may go on in the next chunk
    for chunk in reader:
        table = pa.Table.from_batches([*held, chunk])
        bat = table.column("batch").to_numpy()
        if not len(bat):
            continue
        starts = np.concatenate([[0], np.flatnonzero(np.diff(bat)) + 1])
        last = int(starts[-1])
        held = table.slice(last).to_batches()
        if last:
            yield from _offers(table.slice(0, last), starts, index, names, source_code)
    if held:
        table = pa.Table.from_batches(held)
        yield from _offers(table, np.array([0]), index, names, source_code)


def _offers(
    table: pa.Table,
    starts: np.ndarray,
    index: pa.Array,
    names: dict[int, str],
    source_code: Any,
) -> Iterator[tuple[int, float, Batch, dict[int, str]]]:
    b = pc.index_in(table.column("boiler"), value_set=index).to_numpy().astype(np.int64)
    j = pc.index_in(table.column("signal"), value_set=_SIGNALS).to_numpy(zero_copy_only=False)
    t = table.column("t_s").to_numpy()
    q = table.column("seq").to_numpy()
    v = table.column("value").to_numpy(zero_copy_only=False)
    ep = table.column("epoch").to_numpy()
    rnd = table.column("round").to_numpy()
    wall = table.column("wall_s").to_numpy()
    sources = table.column("source").to_pylist()
    src = np.empty(len(t), dtype=np.int64)
    for k, name in enumerate(sources):  # one gateway name per row: few distinct ones
        code = source_code(name or "")
        names[code] = name or ""
        src[k] = code
    ji = np.asarray(j, dtype=np.int64)
    starts = starts[starts < len(t)]
    ends = np.append(starts[1:], len(t))
    for a, z in zip(starts.tolist(), ends.tolist(), strict=True):
        arrays = (b[a:z], ji[a:z], t[a:z], q[a:z], v[a:z], src[a:z], ep[a:z])
        yield int(rnd[a]), float(wall[a]), arrays, names


# -- a whole run ------------------------------------------------------------------------


def replay(
    source: Path,
    out_dir: Path,
    *,
    run: str | None = None,
    overrides: Overrides | None = None,
    out: TextIO = sys.stderr,
) -> ReplaySummary:
    """Replay a voyage store's twin run ``run`` (default: its latest; ``source`` a
    directory) or a CSV export (a file) into a new run of a store under ``out_dir``, and
    a recording (a store's run: where it had one)."""
    o = overrides or Overrides()
    source = source.resolve()
    if not source.exists():
        raise ReplayError(f"{source}: no such file or directory")
    if not source.is_dir() and run is not None:
        raise ReplayError(f"--run {run}: a CSV export has no runs (--run is for a store)")
    existed = out_dir.exists()
    try:
        if source.is_dir():
            return _replay_store(source, out_dir, run, o, out)
        return _replay_log(source, out_dir, o, out)
    except Exception:
        if not existed:  # a replay refused leaves no directory behind
            shutil.rmtree(out_dir, ignore_errors=True)
        raise


def _recorder(settings: TwinSettings, groups: list[Group], run_id: str) -> TwinRecorder | None:
    """The replay's recording of the first ``record_boilers`` boilers, if it has one."""
    if settings.rrd is None:
        return None
    names = [f"{g.vessel}/{b}" for g in groups for b in g.boilers]
    return TwinRecorder(
        settings.rrd,
        names[: settings.record_boilers],
        prefix=settings.prefix,
        run=RunInfo(
            ", ".join(sorted({g.model for g in groups})),
            ", ".join(sorted({g.vessel for g in groups})),
            tuple(names),
            run_id=run_id,
            command="replay",
        ),
    )


def _replay_log(path: Path, out_dir: Path, o: Overrides, out: TextIO) -> ReplaySummary:
    """A data logger's CSV export (services/twin/replay_csv.py), through the live intake."""
    out_dir.mkdir(parents=True, exist_ok=True)
    manifest = o.manifest
    if manifest is None:
        manifest = out_dir / "manifest.toml"
        manifest.write_text(replay_csv.manifest_for(path, o.model or "seed"))
    run_id = new_run_id()
    base = {"manifest": manifest, "rrd": out_dir / "twin.rrd"}
    settings = _settings(base, o, out_dir, run_id)
    groups = replay_groups(settings, o)
    summary = ReplaySummary(str(path), "", run_id, str(out_dir))
    recorder = _recorder(settings, groups, run_id)
    names = [f"{g.vessel}/{b}" for g in groups for b in g.boilers][: settings.record_boilers]
    src = {"csv": str(path)}
    loops, intakes = [], []
    for g in groups:
        gs = settings.model_copy(update={"vessel": g.vessel, "model": g.model})
        loops.append(GroupReplay(gs, g, recorder, names, src, out))
        intakes.append(Intake(gs, loops[-1].boilers))
    known = {key for intake in intakes for key in intake.index}
    if o.manifest is None:
        summary.warnings += replay_csv.sparse_boilers(path)
    rejects = replay_csv.Rejects()
    started = time.perf_counter()
    try:
        for wall, scan in replay_csv.scans(path, rejects):
            for r in scan:
                if (r.vessel, r.boiler) not in known:
                    rejects.add("boiler not in the manifest", f"{r.vessel}/{r.boiler}")
            for loop, intake in zip(loops, intakes, strict=True):
                items = replay_csv.offer_scan(intake, scan, settings.prefix)
                if items:
                    at = wall if wall is not None else loop.clock()
                    loop.watch(at)
                    loop.offer_items(intake, items, at)
                    loop.step(skipped=True)
        for loop, intake in zip(loops, intakes, strict=True):
            summary.warnings += loop.finish()
            summary.groups.append(loop.result)
            refused = intake.rejected()
            if refused:
                summary.warnings.append(f"intake refused: {orjson.dumps(refused).decode()}")
    finally:
        if recorder is not None:
            recorder.close()
    summary.wall_s = time.perf_counter() - started
    summary.warnings = rejects.lines() + summary.warnings
    summary.only_replay = transitions_of_root(out_dir / "store", run_id)
    return summary


def _replay_store(
    source: Path, out_dir: Path, run: str | None, o: Overrides, out: TextIO
) -> ReplaySummary:
    """A store's twin run, offer by offer as live."""
    if not (source / "runs").is_dir():
        raise ReplayError(f"{source}: not a voyage store (no runs/ directory; docs/store.md)")
    store = VoyageStore(source)
    try:
        rec = recorded_run(store, run)
        out_dir.mkdir(parents=True, exist_ok=True)
        run_id = new_run_id()
        settings = replay_settings(rec, out_dir, o, run_id)
        groups = replay_groups(settings, o)
        summary = ReplaySummary(str(source), rec.run, run_id, str(out_dir))
        names = [f"{g.vessel}/{b}" for g in groups for b in g.boilers]
        recorder = _recorder(settings, groups, run_id)
        started = time.perf_counter()
        src = {"store": str(source), "run": rec.run}
        try:
            for g in groups:
                gs = settings.model_copy(update={"vessel": g.vessel, "model": g.model})
                loop = GroupReplay(gs, g, recorder, names[: settings.record_boilers], src, out)
                summary.warnings += _replay_group(store, rec.run, loop, rec.ended_unix_s)
                summary.groups.append(loop.result)
        finally:
            if recorder is not None:
                recorder.close()
        summary.wall_s = time.perf_counter() - started
        _compare(summary, store, out_dir / "store", rec.run, run_id)
        return summary
    finally:
        store.close()


def _replay_group(
    store: VoyageStore, run: str, loop: GroupReplay, ended_wall_s: float | None
) -> list[str]:
    names = list(loop.group.boilers)
    previous: int | None = None
    for rnd, wall, batch, sources in batches(
        store, run, loop.group.vessel, names, loop.twin.aligner.source_code
    ):
        if previous is not None and rnd != previous:
            loop.step(skipped=rnd - previous > 1)
        previous = rnd
        loop.source_names = sources
        loop.watch(wall)
        loop.offer(batch, wall)
    return loop.finish(ended_wall_s)


def transitions_of(store: VoyageStore, run: str) -> list[dict[str, Any]]:
    """A run's alarm transitions that a replay judges too, in their order."""
    skip = ", ".join(f"'{a}'" for a in NOT_REPLAYED)
    return store.query(
        "SELECT vessel, boiler, alarm, state, previous, t_s FROM alarms "
        f"WHERE run = ? AND alarm NOT IN ({skip}) AND user IS NULL "
        "ORDER BY t_s, vessel, boiler, alarm, state",
        [run],
    ).to_pylist()


def transitions_of_root(root: Path, run: str) -> list[dict[str, Any]]:
    """``transitions_of`` the store at ``root``."""
    store = VoyageStore(root)
    try:
        return transitions_of(store, run)
    finally:
        store.close()


def _compare(
    summary: ReplaySummary, source: VoyageStore, out_root: Path, live_run: str, run: str
) -> None:
    """The replay's alarm transitions against the live run's: the same (alarm, state,
    previous state, sensor time to 1 µs), only in one."""
    mine = transitions_of_root(out_root, run)
    live = transitions_of(source, live_run)

    def key(r: dict[str, Any]) -> tuple[Any, ...]:
        return (r["vessel"], r["boiler"], r["alarm"], r["state"], r["previous"], round(r["t_s"], 6))

    theirs: dict[tuple[Any, ...], int] = {}
    for r in live:
        theirs[key(r)] = theirs.get(key(r), 0) + 1
    for r in mine:
        k = key(r)
        if theirs.get(k, 0):
            theirs[k] -= 1
            summary.same += 1
        else:
            summary.only_replay.append(r)
    counts = dict(theirs)
    for r in live:
        k = key(r)
        if counts.get(k, 0):
            counts[k] -= 1
            summary.only_live.append(r)
    _pair_moved(summary)


MOVED_WITHIN_S = 120.0
"""A transition of one side and the same one of the other (boiler, alarm, states) at most
this far apart in sensor time are one transition moved, not two."""


def _pair_moved(summary: ReplaySummary) -> None:
    """Pair each replay-only transition with the nearest live-only one of the same alarm
    and states within ``MOVED_WITHIN_S``: ``moved``, with the shift."""

    def what(r: dict[str, Any]) -> tuple[Any, ...]:
        return (r["vessel"], r["boiler"], r["alarm"], r["state"], r["previous"])

    left = list(summary.only_live)
    mine = []
    for r in summary.only_replay:
        near = [
            x for x in left if what(x) == what(r) and abs(x["t_s"] - r["t_s"]) <= MOVED_WITHIN_S
        ]
        if not near:
            mine.append(r)
            continue
        best = min(near, key=lambda x: abs(x["t_s"] - r["t_s"]))
        left.remove(best)
        summary.moved.append({**r, "live_t_s": best["t_s"], "by_s": r["t_s"] - best["t_s"]})
    summary.only_live, summary.only_replay = left, mine
