"""The twin's recording, written and read back from a real .rrd file."""

from __future__ import annotations

from collections import defaultdict
from pathlib import Path

import numpy as np
import rerun as rr

from dashboards.live import TwinRecorder


def read_back(path: Path) -> tuple[dict[str, int], set[str]]:
    rows: dict[str, int] = defaultdict(int)
    timelines: set[str] = set()
    for chunk in rr.chunk.RrdReader(str(path)).stream().collect().stream():
        timelines.update(chunk.timeline_names)
        if not chunk.is_static:
            rows[str(chunk.entity_path)] += chunk.num_rows
    return dict(rows), timelines


def test_measurements_estimates_forecasts_and_events_land_on_the_sensor_timeline(
    tmp_path: Path,
) -> None:
    path = tmp_path / "twin.rrd"
    rec = TwinRecorder(path, ["ship/b1", "ship/b2"])
    for k in range(300):
        t = k * 0.1
        for b in ("ship/b1", "ship/b2"):
            rec.measurement(b, "drum_pressure", t, 16.0 + 0.01 * k)
            rec.measurement(b, "level_a", t, -3.0)
            rec.estimate(b, "drum_pressure", t, 16.0, 0.05)
    ahead = np.arange(0.0, 601.0, 10.0)
    rec.forecast(
        "ship/b1", "drum_pressure", 10.0, ahead, 16 + 0 * ahead, 15 + 0 * ahead, 17 + 0 * ahead
    )
    rec.event("ship/b1", 12.0, "WARN", "level_b stale for 5.0 s")
    rec.close()
    rows, timelines = read_back(path)
    assert "sensor_time" in timelines
    root = "/fleet/ship/b1"
    assert rows[f"{root}/sensor/drum_pressure"] == 300
    assert rows[f"{root}/sensor/level_a"] == 300
    for edge in ("mean", "lower", "upper"):
        assert rows[f"{root}/twin/state/drum_pressure/{edge}"] == 300
    assert rows[f"{root}/twin/forecast/drum_pressure"] == 1
    assert rows[f"{root}/twin/forecast/drum_pressure/ahead_60s"] == 1
    assert rows[f"{root}/events"] == 1
    assert rows["/fleet/ship/b2/sensor/drum_pressure"] == 300
    blueprints = rr.chunk.RrdReader(str(path)).blueprints()
    assert blueprints  # the layout travels with the recording
