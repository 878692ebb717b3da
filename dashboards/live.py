"""The twin's rerun recording: measurements, estimates with bands, forecasts and events.

Entity paths mirror the zenoh keys, on the ``sensor_time`` timeline:

- ``fleet/{vessel}/{boiler}/sensor/{signal}``: raw measurements, engineering units;
- ``fleet/{vessel}/{boiler}/twin/state/{signal}/{mean|lower|upper}``: the estimate and its
  90 % band, in the same units as the measurement it estimates;
- ``fleet/{vessel}/{boiler}/twin/forecast/{signal}``: the latest forecast as line strips
  (x: seconds ahead, y: value; mean and band), logged at its issue time, and
  ``.../twin/forecast/{signal}/ahead_60s`` the value it predicts one minute ahead;
- ``fleet/{vessel}/{boiler}/events``: data-quality and alarm events as a text log.

Scalar series are buffered and sent with ``send_columns`` (one call per entity per
flush), which is about a hundred times cheaper than a ``log`` call per point.
"""

from __future__ import annotations

import threading
from collections import defaultdict
from pathlib import Path

import numpy as np
import rerun as rr

from dashboards.blueprints import twin_blueprint
from twin_core.model.terms import FloatArray

APP_ID = "boiler_twin"
TIMELINE = "sensor_time"
BAND_Z = 1.6448536269514722  # two-sided 90 %
FLUSH_POINTS = 2000


class TwinRecorder:
    """An explicit RecordingStream saving an .rrd, optionally streaming to a viewer too."""

    def __init__(
        self,
        path: Path | None,
        boilers: list[str],
        *,
        prefix: str = "fleet",
        viewer_url: str | None = None,
        recording_id: str | None = None,
        blueprint_boilers: int = 4,
    ) -> None:
        self.prefix = prefix
        self.rec = rr.RecordingStream(APP_ID, recording_id=recording_id)
        self.path = path
        blueprint = twin_blueprint(prefix, boilers[:blueprint_boilers])
        if path is not None:
            path.parent.mkdir(parents=True, exist_ok=True)
            self.rec.save(str(path), default_blueprint=blueprint)
        if viewer_url is not None:
            self.rec.connect_grpc(viewer_url, default_blueprint=blueprint)
        self._series: dict[str, tuple[list[float], list[float]]] = defaultdict(lambda: ([], []))
        self._lock = threading.RLock()  # the twin logs from its loop and its forecaster
        self._pending = 0
        for b in boilers:
            self._static_styles(b)

    def _root(self, boiler: str) -> str:
        return f"{self.prefix}/{boiler}"

    def _static_styles(self, boiler: str) -> None:
        root = self._root(boiler)
        for signal in ("drum_pressure", "level_a", "level_b"):
            self.rec.log(
                f"{root}/twin/state/{signal}/mean", rr.SeriesLines(widths=2.0), static=True
            )
            for edge in ("lower", "upper"):
                self.rec.log(
                    f"{root}/twin/state/{signal}/{edge}",
                    rr.SeriesLines(colors=[150, 150, 150], widths=0.8, names=f"90 % {edge}"),
                    static=True,
                )

    def _add(self, entity: str, t_s: float, value: float) -> None:
        with self._lock:
            times, values = self._series[entity]
            times.append(t_s)
            values.append(value)
            self._pending += 1
            if self._pending >= FLUSH_POINTS:
                self.flush()

    def measurement(self, boiler: str, signal: str, t_s: float, value: float) -> None:
        """A raw sample; NaN values are kept as gaps."""
        self._add(f"{self._root(boiler)}/sensor/{signal}", t_s, value)

    def estimate(self, boiler: str, signal: str, t_s: float, mean: float, std: float) -> None:
        """The estimate of what ``signal`` measures, with its 90 % band."""
        root = f"{self._root(boiler)}/twin/state/{signal}"
        self._add(f"{root}/mean", t_s, mean)
        self._add(f"{root}/lower", t_s, mean - BAND_Z * std)
        self._add(f"{root}/upper", t_s, mean + BAND_Z * std)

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
        """A forecast issued at ``t_s``: curves against seconds ahead, and its 60 s value."""
        root = f"{self._root(boiler)}/twin/forecast/{signal}"
        strips = [np.column_stack([ahead_s, y]) for y in (mean, lower, upper)]
        with self._lock:
            self.rec.set_time(TIMELINE, duration=t_s)
            self.rec.log(
                root,
                rr.LineStrips2D(
                    strips,
                    colors=[[31, 119, 180], [150, 150, 150], [150, 150, 150]],
                    labels=["mean", "90 % lower", "90 % upper"],
                ),
            )
        if ahead_s.size and ahead_s[-1] >= 60.0:
            self._add(f"{root}/ahead_60s", t_s + 60.0, float(np.interp(60.0, ahead_s, mean)))

    def event(self, boiler: str, t_s: float, level: str, text: str) -> None:
        """A data-quality or alarm event (level: INFO, WARN, ERROR)."""
        with self._lock:
            self.rec.set_time(TIMELINE, duration=t_s)
            self.rec.log(f"{self._root(boiler)}/events", rr.TextLog(text, level=level))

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

    def close(self) -> None:
        self.flush()
        self.rec.flush()
        self.rec.disconnect()
