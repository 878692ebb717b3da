"""The twin's rerun recording: measurements, estimates with bands, hidden disturbances,
diagnoses, forecasts, alarm states and events, and the run's metadata.

Entity paths mirror the zenoh keys, on the ``sensor_time`` timeline; under a boiler's
root ``fleet/{vessel}/{boiler}`` (docs/recording.md lists every path with its unit):

- ``sensor/{signal}``: raw measurements, engineering units;
- ``twin/state/{drum_pressure|drum_level}/{mean|lower|upper}``: the estimate
  and its 90 % band (``drum_level``: what both level transmitters measure);
- ``twin/disturbance/{name}/{mean|lower|upper}``: the filter's hidden disturbances with
  their band, ``twin/diagnosis/{name}``: the diagnostics' process condition values
  (dashboards/twin_series.py);
- ``twin/forecast/{signal}/ahead_60s/{mean|lower|upper}``: what each forecast said of one
  minute after its issue, at that minute (against what happened), and
  ``twin/forecast/{signal}/curve/{mean|lower|upper}``: a forecast every ``CURVE_S``
  drawn over its first ``CURVE_S`` ahead of its issue time (a gap between two);
- ``twin/alarms/state/{TAG}``: each alarm's state as a number (``ALARM_CODE``) and as a
  state lane, from its first transition on; ``twin/alarms/{active|unack}``: counts;
  ``twin/alarms/log``: every transition as a text log with the alarm's severity;
- ``twin/status``: the boiler's status as a state lane; ``events/quality``: data-quality
  events (samples refused, with their verdict); ``events/crossings``: the limits a
  forecast crosses; ``events/twin``: the boiler's first state (and the alarms it started
  with);
- ``{prefix}/overview``: the fleet overview, one row per recorded boiler (status, alarms
  needing attention), logged when it changes.

Recording properties (``RunInfo``) say which run this is. Scalar series are buffered and
sent with ``send_columns`` (one call per entity per flush), about a hundred times cheaper
than a ``log`` call per point; on ``close`` the file is compacted (``rerun rrd
optimize``: a few large chunks in place of thousands of small ones).
"""

from __future__ import annotations

import subprocess
import sys
import threading
import time
import uuid
from collections import defaultdict
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from datetime import UTC, datetime
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import rerun as rr

from dashboards.blueprints import twin_blueprint
from dashboards.twin_series import ESTIMATES, SERIES, active_alarms, derived_series
from twin_core.model.terms import FloatArray

if TYPE_CHECKING:
    from twin_core.twin.estimation import Estimate
    from twin_core.twin.fleet import FleetTwin

APP_ID = "boiler_twin"
TIMELINE = "sensor_time"
BAND_Z = 1.6448536269514722  # two-sided 90 %
FLUSH_POINTS = 2000
FLUSH_PER_ENTITY = 100
FLUSH_EVERY_S = 5.0
"""Buffered points go out once there are FLUSH_POINTS, and either FLUSH_PER_ENTITY per
entity or FLUSH_EVERY_S of wall time since the last flush: a send_columns call costs
about 0.1 ms whatever its length, and a twin recording 16 boilers has some 1,600 series
(flushing every 2,000 points took a third of a core)."""
CURVE_S = 120.0
"""Seconds between the forecasts drawn whole, and how far ahead each is drawn."""
AHEAD_S = 60.0
SLOW_EVERY_S = 1.0
"""Sensor seconds between two points of a boiler's slow series (disturbances, diagnoses,
alarm counts, status): the estimates are recorded at every state (10 a second), these
move over tens of seconds, and at every state they were three quarters of the file."""
STEP_S = 1e-3
"""How long before a transition an alarm's series holds its previous state."""

ALARM_CODE: Mapping[str, int] = {
    "normal": 0,
    "rtn_unack": 1,
    "acked": 2,
    "unack": 3,
    "shelved": -1,
    "suppressed": -2,
    "out_of_service": -3,
}
"""An alarm's state as a number: above 0 it needs attention, the higher the more (3: its
condition active and not acknowledged); below 0 an operator or the design took it out."""
ALARM_COLORS: Mapping[str, int] = {
    "normal": 0x4CAF50FF,
    "rtn_unack": 0xFFC107FF,
    "acked": 0xFF9800FF,
    "unack": 0xE53935FF,
    "shelved": 0x9E9E9EFF,
    "suppressed": 0xBDBDBDFF,
    "out_of_service": 0x757575FF,
}
STATUS_COLORS: Mapping[str, int] = {
    "initializing": 0x9E9E9EFF,
    "ok": 0x4CAF50FF,
    "degraded": 0xFFC107FF,
    "stale": 0xE53935FF,
}
SEVERITY: Mapping[str, str] = {"critical": "CRITICAL", "high": "ERROR", "medium": "WARN"}
"""The text-log level of an alarm's activation by its priority (low: INFO); every other
transition (acknowledged, cleared, shelved) is INFO."""
BANDED = frozenset(p for p, s in SERIES.items() if p in ESTIMATES or "disturbance" in p)
GREY = [150, 150, 150]


def _steps(name: str) -> rr.SeriesLines:
    """The style of a series of states or counts: held until the next point, and the
    highest of a pixel's points shown (an average would draw an alarm half raised)."""
    return rr.SeriesLines(
        names=name, widths=1.5, interpolation_mode="StepAfter", aggregation_policy="Max"
    )


def software_version() -> str:
    """The installed boiler-twin distribution's version ("unknown" from a bare tree)."""
    try:
        return version("boiler-twin")
    except PackageNotFoundError:
        return "unknown"


@dataclass(frozen=True)
class RunInfo:
    """The run a recording is of, sent as its recording properties (``run``): the viewer
    shows them, and a reader of many recordings tells them apart by ``run_id``."""

    model: str
    vessel: str
    boilers: tuple[str, ...]
    run_id: str = field(default_factory=lambda: uuid.uuid4().hex)
    started_utc: str = field(default_factory=lambda: datetime.now(UTC).isoformat())
    software: str = field(default_factory=software_version)
    command: str = "twin"

    def properties(self) -> rr.AnyValues:
        return rr.AnyValues(
            run_id=self.run_id,
            model=self.model,
            vessel=self.vessel,
            boilers=", ".join(self.boilers),
            boiler_count=len(self.boilers),
            software_version=self.software,
            wall_clock_start_utc=self.started_utc,
            command=self.command,
        )


class TwinRecorder:
    """An explicit RecordingStream saving an .rrd, optionally streaming to a viewer too
    (``viewer_url``: a rerun gRPC server, ``rerun+http://127.0.0.1:PORT/proxy``, which
    ``boiler-twin view`` serves; it must be listening: an unreachable one blocks for
    seconds)."""

    def __init__(
        self,
        path: Path | None,
        boilers: list[str],
        *,
        prefix: str = "fleet",
        viewer_url: str | None = None,
        recording_id: str | None = None,
        blueprint_boilers: int = 4,
        run: RunInfo | None = None,
        compact: bool = True,
    ) -> None:
        self.prefix = prefix
        self.run = run
        rid = recording_id if recording_id is not None or run is None else run.run_id
        self.rec = rr.RecordingStream(APP_ID, recording_id=rid)
        self.path = path
        self.compact = compact
        self.compaction: Compaction | None = None  # what ``close`` did to the file
        blueprint = twin_blueprint(prefix, boilers[:blueprint_boilers])
        sinks: list[rr.FileSink | rr.GrpcSink] = []
        if path is not None:
            path.parent.mkdir(parents=True, exist_ok=True)
            sinks.append(rr.FileSink(str(path)))
        if viewer_url is not None:  # a gRPC server (boiler-twin view): live, beside the file
            sinks.append(rr.GrpcSink(viewer_url))
        if sinks:  # one call: each of save() and connect_grpc() replaces the other's sink
            self.rec.set_sinks(*sinks, default_blueprint=blueprint)
        if run is not None:
            self._properties(run, boilers)
        self._series: dict[str, tuple[list[float], list[float]]] = defaultdict(lambda: ([], []))
        self._lock = threading.RLock()  # the twin logs from its loop and its forecaster
        self._pending = 0
        self._flush_at = FLUSH_POINTS
        self._flushed = time.monotonic()
        self._last_t = -np.inf
        self._next_curve: dict[str, float] = {}
        self._next_slow: dict[str, float] = {}
        self._status: dict[str, str] = {}
        self._attention: dict[str, tuple[str, ...]] = {}
        self._alarms: dict[tuple[str, str], str] = {}  # (boiler, tag) → state, once seen
        self._overview_due = False
        for b in boilers:
            self._static_styles(b)

    def _properties(self, run: RunInfo, recorded: list[str]) -> None:
        self.rec.send_property("run", run.properties())
        self.rec.send_property(
            "recorded", rr.AnyValues(boilers=", ".join(recorded), boiler_count=len(recorded))
        )
        self.rec.send_recording_name(f"{run.vessel} · {run.model} · {run.started_utc[:19]}Z")
        started = datetime.fromisoformat(run.started_utc)
        self.rec.send_recording_start_time_nanos(int(started.timestamp() * 1e9))

    def _root(self, boiler: str) -> str:
        return f"{self.prefix}/{boiler}"

    def _band_styles(self, path: str, color: list[int], name: str) -> None:
        self.rec.log(
            f"{path}/mean", rr.SeriesLines(colors=[color], widths=2.0, names=name), static=True
        )
        for edge in ("lower", "upper"):
            self.rec.log(
                f"{path}/{edge}",
                rr.SeriesLines(colors=[GREY], widths=0.8, names=f"{name}: 90 % {edge}"),
                static=True,
            )

    def _static_styles(self, boiler: str) -> None:
        root = self._root(boiler)
        blue, orange, red = [31, 119, 180], [255, 127, 14], [214, 39, 40]
        for path in sorted(BANDED):
            self._band_styles(f"{root}/{path}", red if "disturbance" in path else blue, path)
        for sig in ("drum_pressure", "drum_level"):
            forecast = f"{root}/twin/forecast/{sig}"
            self._band_styles(f"{forecast}/curve", orange, "forecast")
            self._band_styles(f"{forecast}/ahead_60s", [148, 103, 189], "forecast 60 s ahead")
        for count in ("active", "unack"):
            self.rec.log(
                f"{root}/twin/alarms/{count}",
                _steps(f"{boiler}: {count}"),
                static=True,
            )
        self.rec.log(
            f"{root}/twin/status",
            rr.StateConfiguration(
                values=list(STATUS_COLORS),
                colors=np.array(list(STATUS_COLORS.values()), dtype=np.uint32),
            ),
            static=True,
        )

    def _add(self, entity: str, t_s: float, value: float) -> None:
        with self._lock:
            times, values = self._series[entity]
            times.append(t_s)
            values.append(value)
            self._pending += 1
            if t_s > self._last_t:
                self._last_t = t_s
            if self._pending >= self._flush_at:
                self._flush_if_due()

    def _flush_if_due(self) -> None:
        full = self._pending >= FLUSH_PER_ENTITY * len(self._series)
        if full or time.monotonic() - self._flushed >= FLUSH_EVERY_S:
            self._flush()
        else:
            self._flush_at = self._pending + 256  # look at the clock again 256 points on

    def _add_band(self, path: str, t_s: float, mean: float, std: float) -> None:
        self._add(f"{path}/mean", t_s, mean)
        self._add(f"{path}/lower", t_s, mean - BAND_Z * std)
        self._add(f"{path}/upper", t_s, mean + BAND_Z * std)

    def measurement(self, boiler: str, signal: str, t_s: float, value: float) -> None:
        """A raw sample; NaN values are kept as gaps."""
        self._add(f"{self._root(boiler)}/sensor/{signal}", t_s, value)

    def estimate(self, boiler: str, signal: str, t_s: float, mean: float, std: float) -> None:
        """The estimate of what ``signal`` measures, with its 90 % band."""
        self._add_band(f"{self._root(boiler)}/twin/state/{signal}", t_s, mean, std)

    def states(
        self,
        recorded: Sequence[object],
        twin: FleetTwin,
        rows: np.ndarray,
        e: Estimate,
        engineering: Mapping[str, tuple[FloatArray, FloatArray]],
        status: Sequence[str],
    ) -> None:
        """The published states of the boilers ``rows`` (row r of ``e``, ``engineering``
        and ``status`` is boiler rows[r]) that are recorded (``recorded``: their names, by
        index): estimates at each, disturbances, diagnoses, alarm counts and status
        every ``SLOW_EVERY_S`` of a boiler's sensor time."""
        keep = np.flatnonzero(rows < len(recorded)).tolist()
        if not keep:
            return
        t = twin.state.t_s[rows].tolist()
        names = [str(recorded[int(rows[r])]) for r in keep]
        slow = [t[r] >= self._next_slow.get(n, -np.inf) for r, n in zip(keep, names, strict=True)]
        estimates = {f"twin/state/{sig}": ms for sig, ms in engineering.items()}
        derived = derived_series(twin, e, rows) if any(slow) else {}
        tags = twin.table.alarms.tags
        with self._lock:
            for r, name, due in zip(keep, names, slow, strict=True):
                root = self._root(name)
                self._row(root, t[r], r, estimates)
                if due:
                    self._next_slow[name] = t[r] + SLOW_EVERY_S
                    self._row(root, t[r], r, derived)
                    attention = active_alarms(twin, int(rows[r]), tags)
                    self._boiler_status(name, t[r], status[r], attention)

    def _row(
        self, root: str, t_s: float, r: int, series: Mapping[str, tuple[FloatArray, FloatArray]]
    ) -> None:
        for path, (m, s) in series.items():
            if path in BANDED:
                self._add_band(f"{root}/{path}", t_s, float(m[r]), float(s[r]))
            else:
                self._add(f"{root}/{path}", t_s, float(m[r]))

    def _boiler_status(
        self, boiler: str, t_s: float, status: str, attention: tuple[str, ...]
    ) -> None:
        """A boiler's status lane and its row of the overview, when either changed."""
        if boiler not in self._status:
            held = ", ".join(attention) or "none"
            text = f"first state at {t_s:.1f} s ({status}); alarms not normal: {held}"
            self._text(f"{self._root(boiler)}/events/twin", t_s, "INFO", text)
        if self._status.get(boiler) != status:
            self._status[boiler] = status
            self.rec.set_time(TIMELINE, duration=t_s)
            self.rec.log(f"{self._root(boiler)}/twin/status", rr.StateChange(state=status))
            self._overview_due = True
        if self._attention.get(boiler) != attention:
            self._attention[boiler] = attention
            self._overview_due = True
        if self._overview_due:
            self._overview(t_s)

    def _overview(self, t_s: float) -> None:
        lines = [
            "| boiler | status | alarms needing attention |",
            "|---|---|---|",
            *(
                f"| {b} | {self._status.get(b, '-')} | {', '.join(a) or 'none'} |"
                for b, a in sorted(self._attention.items())
            ),
        ]
        self.rec.set_time(TIMELINE, duration=t_s)
        self.rec.log(
            f"{self.prefix}/overview",
            rr.TextDocument("\n".join(lines), media_type=rr.MediaType.MARKDOWN),
        )
        self._overview_due = False

    def forecast(
        self,
        boiler: str,
        signal: str,
        t_s: float,
        ahead_s: FloatArray,
        mean: FloatArray,
        lower: FloatArray,
        upper: FloatArray,
    ) -> None:
        """A forecast issued at ``t_s``: its value one minute ahead, at that minute; and,
        every ``CURVE_S``, its curve over the next ``CURVE_S`` on the sensor timeline."""
        root = f"{self._root(boiler)}/twin/forecast/{signal}"
        if ahead_s.size and ahead_s[-1] >= AHEAD_S:
            at = t_s + AHEAD_S
            for edge, y in (("mean", mean), ("lower", lower), ("upper", upper)):
                self._add(f"{root}/ahead_60s/{edge}", at, float(np.interp(AHEAD_S, ahead_s, y)))
        with self._lock:
            if t_s < self._next_curve.get(root, -np.inf):
                return
            self._next_curve[root] = t_s + CURVE_S
            shown = ahead_s < CURVE_S
            times = (t_s + ahead_s[shown]).tolist()
            gap = t_s + 0.5 * (float(ahead_s[shown][-1]) + CURVE_S) if shown.any() else t_s
            for edge, y in (("mean", mean), ("lower", lower), ("upper", upper)):
                entity = f"{root}/curve/{edge}"
                for tk, yk in zip(times, y[shown].tolist(), strict=True):
                    self._add(entity, tk, yk)
                self._add(entity, gap, float("nan"))  # a break before the next curve

    def crossing(self, boiler: str, t_s: float, text: str) -> None:
        """A limit a forecast issued at ``t_s`` crosses."""
        self._text(f"{self._root(boiler)}/events/crossings", t_s, "WARN", text)

    def event(self, boiler: str, t_s: float, level: str, text: str) -> None:
        """A data-quality event (level: INFO, WARN, ERROR)."""
        self._text(f"{self._root(boiler)}/events/quality", t_s, level, text)

    def _text(self, entity: str, t_s: float, level: str, text: str) -> None:
        with self._lock:
            self.rec.set_time(TIMELINE, duration=t_s)
            self.rec.log(entity, rr.TextLog(text, level=level))

    def alarm(
        self,
        boiler: str,
        t_s: float,
        tag: str,
        state: str,
        previous: str | None,
        priority: str,
        message: str,
    ) -> None:
        """An alarm's transition: a step of its state series, its state lane, and a line
        of the alarm log at the alarm's severity."""
        entity = f"{self._root(boiler)}/twin/alarms/state/{tag}"
        with self._lock:
            if (boiler, tag) not in self._alarms:
                self.rec.log(entity, _steps(tag), static=True)
                self.rec.log(
                    entity,
                    rr.StateConfiguration(
                        values=list(ALARM_COLORS),
                        colors=np.array(list(ALARM_COLORS.values()), dtype=np.uint32),
                    ),
                    static=True,
                )
            self._alarms[boiler, tag] = state
            # a step: the previous state until just before (two rows at one time would be
            # one to a reader of the recording's dataframe, which keeps the last of a time)
            self._add(entity, t_s - STEP_S, float(ALARM_CODE.get(previous or "normal", 0)))
            self._add(entity, t_s, float(ALARM_CODE.get(state, 0)))
            self.rec.set_time(TIMELINE, duration=t_s)
            self.rec.log(entity, rr.StateChange(state=state))
            level = SEVERITY.get(priority, "INFO") if state == "unack" else "INFO"
            text = f"[{priority}] {tag} {previous} → {state}: {message}"
            self.rec.log(f"{self._root(boiler)}/twin/alarms/log", rr.TextLog(text, level=level))

    def flush(self) -> None:
        """Send every buffered series as columns."""
        with self._lock:
            self._flush()

    def _flush(self) -> None:
        for entity, (times, values) in self._series.items():
            if not times:
                continue
            self.rec.send_columns(
                entity,
                indexes=[rr.TimeColumn(TIMELINE, duration=np.asarray(times))],
                columns=rr.Scalars.columns(scalars=np.asarray(values, dtype=np.float64)),
            )
            times.clear()
            values.clear()
        self._pending = 0
        self._flush_at = FLUSH_POINTS
        self._flushed = time.monotonic()

    def close(self) -> None:
        """The last buffered points, each alarm's series carried to the end of the run,
        then the file closed and compacted."""
        with self._lock:
            if np.isfinite(self._last_t):
                end = float(self._last_t)
                for (boiler, tag), state in self._alarms.items():
                    entity = f"{self._root(boiler)}/twin/alarms/state/{tag}"
                    self._add(entity, end, float(ALARM_CODE.get(state, 0)))
            self.flush()
            self.rec.flush()
            self.rec.disconnect()
        if self.path is not None and self.compact:
            self.compaction = compact(self.path)


@dataclass(frozen=True)
class Compaction:
    """What compacting a recording did: its chunks and bytes before and after."""

    chunks: tuple[int, int]
    bytes: tuple[int, int]
    seconds: float

    def __str__(self) -> str:
        (c0, c1), (b0, b1) = self.chunks, self.bytes
        sizes = f"{b0 / 1e6:.2f} → {b1 / 1e6:.2f} MB"
        return f"compacted: {c0} → {c1} chunks, {sizes} in {self.seconds:.1f} s"


def chunk_count(path: Path) -> int:
    """The chunks of a recording as written (its manifest; none re-collected)."""
    return len(rr.chunk.RrdReader(str(path)).store())


def compact(path: Path) -> Compaction | None:
    """Rewrite a closed recording with rerun's own compaction (``rerun rrd optimize``),
    in place; None (the file as it was) if rerun could not."""
    tmp = path.with_name(path.name + ".compacting")
    started = time.monotonic()
    done = subprocess.run(
        [sys.executable, "-m", "rerun_cli", "rrd", "optimize", str(path), "-o", str(tmp)],
        capture_output=True,
        check=False,
    )
    if done.returncode != 0 or not tmp.exists():
        tmp.unlink(missing_ok=True)
        return None
    before = (chunk_count(path), path.stat().st_size)
    after = (chunk_count(tmp), tmp.stat().st_size)
    tmp.replace(path)
    seconds = time.monotonic() - started
    return Compaction((before[0], after[0]), (before[1], after[1]), seconds)
