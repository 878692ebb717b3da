"""The twin's recording, written and read back from a real .rrd file with rerun's
dataframe API (``ChunkStore.reader``, a DataFusion frame): what it holds, that every
entity the blueprint shows is in it, and that the file is compacted when closed."""

from __future__ import annotations

from collections import defaultdict
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import rerun as rr
import rerun.blueprint as rrb

from dashboards.blueprints import twin_blueprint
from dashboards.live import ALARM_CODE, CURVE_S, TwinRecorder, compact
from dashboards.twin_series import SERIES
from services.journal.store import Journal
from services.store import VoyageStore
from tests.processes import BoilerTwin


def read_back(path: Path) -> tuple[dict[str, int], set[str]]:
    """Rows per entity (temporal chunks) and the timelines, chunk by chunk."""
    rows: dict[str, int] = defaultdict(int)
    timelines: set[str] = set()
    for chunk in rr.chunk.RrdReader(str(path)).stream().collect().stream():
        timelines.update(chunk.timeline_names)
        if not chunk.is_static:
            rows[str(chunk.entity_path)] += chunk.num_rows
    return dict(rows), timelines


def store_of(path: Path) -> rr.chunk.ChunkStore:
    return rr.chunk.RrdReader(str(path)).stream().collect()


def column(store: rr.chunk.ChunkStore, entity: str, component: str) -> list[Any]:
    """The non-null values of one component of one entity on the sensor timeline, in
    time order, each a list (a row's batch), read through the dataframe API."""
    name = f"{entity}:{component}"
    table: pa.Table = store.reader("sensor_time", contents=entity).to_arrow_table()
    if name not in table.column_names:
        return []
    table = table.sort_by("sensor_time")
    return [v for v in table.column(name).to_pylist() if v is not None]


def scalars(store: rr.chunk.ChunkStore, entity: str) -> np.ndarray:
    return np.array([x for v in column(store, entity, "Scalars:scalars") for x in v], dtype=float)


def properties(store: rr.chunk.ChunkStore) -> dict[str, Any]:
    table = store.reader(None, contents="/__properties/**").to_arrow_table()
    return {k.removeprefix("property:"): v[0][0] for k, v in table.to_pydict().items() if v[0]}


def named_paths(blueprint: rrb.Blueprint) -> Iterator[str]:
    """Every entity path (or ``path/**`` subtree) the blueprint's views name."""

    def walk(part: Any) -> Iterator[str]:
        if isinstance(part, rrb.Container):
            for child in part.contents:
                yield from walk(child)
            return
        contents = part.contents
        if isinstance(contents, str):  # "$origin/**"
            contents = [contents.replace("$origin", str(part.origin))]
        yield from (str(c) for c in contents)

    yield from walk(blueprint.root_container)


def missing_from(blueprint: rrb.Blueprint, entities: set[str]) -> list[str]:
    """Paths the blueprint names that hold nothing in the recording."""
    out = []
    for path in named_paths(blueprint):
        base = "/" + path.removesuffix("/**").strip("/")
        if base not in entities and not any(e.startswith(base + "/") for e in entities):
            out.append(path)
    return out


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
    for t0 in (10.0, 11.0, 10.0 + CURVE_S):  # the second is within the first's curve
        rec.forecast(
            "ship/b1", "drum_pressure", t0, ahead, 16 + 0 * ahead, 15 + 0 * ahead, 17 + 0 * ahead
        )
    rec.event("ship/b1", 12.0, "WARN", "level_b stale for 5.0 s")
    rec.alarm("ship/b1", 20.0, "PAH", "unack", "normal", "high", "pressure high")
    rec.alarm("ship/b1", 25.0, "PAH", "acked", "unack", "high", "pressure high")
    rec.close()
    rows, timelines = read_back(path)
    assert "sensor_time" in timelines
    root = "/fleet/ship/b1"
    assert rows[f"{root}/sensor/drum_pressure"] == 300
    assert rows[f"{root}/sensor/level_a"] == 300
    for edge in ("mean", "lower", "upper"):
        assert rows[f"{root}/twin/state/drum_pressure/{edge}"] == 300
        assert rows[f"{root}/twin/forecast/drum_pressure/ahead_60s/{edge}"] == 3
    assert rows[f"{root}/events/quality"] == 1
    assert rows["/fleet/ship/b2/sensor/drum_pressure"] == 300
    store = store_of(path)
    # two curves of CURVE_S each (points before CURVE_S ahead, and a gap after each)
    curve = scalars(store, f"{root}/twin/forecast/drum_pressure/curve/mean")
    assert len(curve) == 2 * (int(CURVE_S / 10) + 1) and np.isnan(curve).sum() == 2
    # the alarm's state steps normal → unack → acked, and is carried to the last time
    pah = scalars(store, f"{root}/twin/alarms/state/PAH")
    assert pah.tolist() == [0, 3, 3, 2, 2]
    assert ALARM_CODE["unack"] == 3 and ALARM_CODE["acked"] == 2
    states = column(store, f"{root}/twin/alarms/state/PAH", "StateChange:state")
    assert states == [["unack"], ["acked"]]
    log = column(store, f"{root}/twin/alarms/log", "TextLog:level")
    assert log == [["ERROR"], ["INFO"]]  # a high alarm's activation, then its ack
    assert rr.chunk.RrdReader(str(path)).blueprints()  # the layout travels with it


def test_closing_compacts_the_file_and_keeps_every_row(tmp_path: Path) -> None:
    def write(path: Path, compacted: bool) -> None:
        rec = TwinRecorder(path, ["ship/b1"], compact=compacted)
        for k in range(5000):  # flushed every FLUSH_POINTS: many small chunks
            rec.measurement("ship/b1", "drum_pressure", 0.1 * k, 16.0)
            rec.estimate("ship/b1", "drum_pressure", 0.1 * k, 16.0, 0.05)
        rec.close()

    loose, tight = tmp_path / "loose.rrd", tmp_path / "tight.rrd"
    write(loose, False)
    write(tight, True)
    assert read_back(loose)[0] == read_back(tight)[0]
    chunks = {p.name: len(rr.chunk.RrdReader(str(p)).store()) for p in (loose, tight)}
    assert chunks["tight.rrd"] < chunks["loose.rrd"], chunks  # as written, not re-collected
    assert rr.chunk.RrdReader(str(tight)).blueprints()
    # a file rerun cannot read is left as it was
    junk = tmp_path / "junk.rrd"
    junk.write_bytes(b"not a recording")
    assert compact(junk) is None and junk.read_bytes() == b"not a recording"
    assert not list(tmp_path.glob("*.compacting"))


def test_a_demo_recording_holds_every_entity_its_blueprint_names(tmp_path: Path) -> None:
    """A real twin run (the demo: sensors, zenoh, twin, journal), read back."""
    rrd = tmp_path / "twin.rrd"
    args = ("--boilers", "2", "--duration", "120", "--speed", "10", "--rrd", str(rrd))
    with BoilerTwin("demo", *args, "--no-api") as demo:
        assert demo.wait(150.0) == 0, demo.output()
    store = store_of(rrd)
    found = set(read_back(rrd)[0])  # entities with data on the timeline, not only a style
    boilers = ["aurora/b1", "aurora/b2"]
    assert missing_from(twin_blueprint("fleet", boilers), found) == []
    for b in boilers:
        root = f"/fleet/{b}"
        for path in SERIES:
            leaf = f"{root}/{path}/mean" if f"{root}/{path}/mean" in found else f"{root}/{path}"
            values = scalars(store, leaf)
            assert len(values) > 0, leaf
            if "diagnosis" not in path:  # a condition not judged yet is a gap
                assert np.isfinite(values).any(), leaf
        for sig in ("drum_pressure", "drum_level"):
            for kind in ("curve", "ahead_60s"):
                assert len(scalars(store, f"{root}/twin/forecast/{sig}/{kind}/mean")) > 0
        assert column(store, f"{root}/twin/status", "StateChange:state")
    overview = column(store, "/fleet/overview", "TextDocument:text")
    assert overview and all(b in overview[-1][0] for b in boilers)
    # every alarm transition the journal holds is a step of its series in the recording
    journal = Journal(rrd.parent / "journal.sqlite", readonly=True)
    steps: dict[tuple[str, str], list[int]] = defaultdict(list)
    for e in journal.history(limit=10_000):
        previous = e.event.previous or "normal"
        steps[e.boiler, e.event.alarm] += [ALARM_CODE[previous], ALARM_CODE[e.event.state]]
    for (b, tag), codes in steps.items():
        recorded = scalars(store, f"/fleet/{b}/twin/alarms/state/{tag}")
        assert sorted(recorded[:-1]) == sorted(codes), (b, tag)  # the last: carried to the end
    props = properties(store)
    assert props["run:model"] == "seed" and props["run:vessel"] == "aurora"
    assert props["run:boilers"] == "aurora/b1, aurora/b2"
    runs = VoyageStore(rrd.parent / "store").query("select distinct run from runs")
    run_ids = {r["run"] for r in runs.to_pylist()}
    assert run_ids == {props["run:run_id"]}  # the store's and the recording's run are one
    assert props["run:wall_clock_start_utc"].endswith("+00:00") and props["run:software_version"]
