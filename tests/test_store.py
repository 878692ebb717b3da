"""The voyage store (services/store): real Parquet files written and read back with DuckDB.

A demo run keeps every sample the twin took, in order, with its verdict, beside its
states, forecasts, alarm transitions (the journal's, the same) and fault truths; the
twin's rows made from arrays equal the recorder's made from the published documents; a
full disk loses nothing it later takes and counts the rest; malformed rows are counted.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
import orjson
import pyarrow.parquet as pq
import pytest

from services.bus import BoilerId, encode
from services.bus.schemas import AlarmEvent
from services.journal.store import Journal
from services.store import RunInfo, StoreWriter, VoyageStore, new_run_id
from services.store.bus import BusStore
from services.store.schemas import SCHEMA_KEY
from services.store.twin import TwinStore
from services.twin.publishing import (
    FORECAST_SIGNALS,
    Crossings,
    forecast_documents,
    state_documents,
)
from tests.disks import fill, small_disk
from tests.processes import BoilerTwin, free_port
from tests.test_manifest import GOOD
from twin_core.model.rating import SIGNALS
from twin_core.twin.fleet import FleetTwin, TwinConfig
from twin_core.twin.forecast import engineering_bands

BOILERS = [BoilerId("aurora", "b1"), BoilerId("aurora", "b2")]


def _writer(root: Path, **kw: object) -> StoreWriter:
    return StoreWriter(root, RunInfo(new_run_id(), "test"), background=False, **kw)  # type: ignore[arg-type]


def _samples(store: TwinStore, n: int, boiler: int = 0, t0: float = 0.0) -> None:
    """``n`` samples of one boiler, signals in turn, as one offer."""
    b = np.full(n, boiler)
    j = np.arange(n) % len(SIGNALS)
    t = t0 + 0.1 * np.arange(n)
    src = np.zeros(n, dtype=np.int64)
    taken = (b, j, t, np.arange(n), np.sin(t), src, np.ones(n, dtype=np.int64))
    store.samples(taken, np.zeros(n, dtype=np.int64), {0: "gw"})


# -- a twin's run, end to end --------------------------------------------------------


def test_a_demo_run_keeps_its_samples_states_forecasts_alarms_and_faults(tmp_path: Path) -> None:
    rrd = tmp_path / "demo" / "twin.rrd"
    args = ("--boilers", "2", "--duration", "120", "--speed", "20", "--rrd", str(rrd), "--no-api")
    with BoilerTwin("demo", *args) as demo:
        assert demo.wait(180.0) == 0, demo.output()
    out = demo.output()
    taken = int(out.split(" samples over ")[0].rsplit(", ", 1)[1])
    store = VoyageStore(rrd.parent / "store")

    # every sample the twin took, each once, in the order it took them
    s = store.query("SELECT * FROM samples ORDER BY arrival")
    assert s.num_rows == taken > 1000
    assert s.column("arrival").to_pylist() == list(range(taken))
    assert set(s.column("verdict").to_pylist()) <= {"accepted", "out_of_order"}
    assert set(s.column("boiler").to_pylist()) == {"b1", "b2"}
    for key in (("b1", "drum_pressure"), ("b2", "steam_flow")):
        one = store.query(
            "SELECT seq, batch, round FROM samples WHERE boiler = ? AND signal = ? "
            "ORDER BY arrival",
            list(key),
        )
        seq = one.column("seq").to_numpy()
        assert (np.diff(seq) > 0).all()  # a signal's samples arrive in its gateway's order
        assert (np.diff(one.column("batch").to_numpy()) >= 0).all()
        assert (np.diff(one.column("round").to_numpy()) >= 0).all()
    replay = store.samples_in_order("aurora", "b2")
    assert replay.num_rows == sum(1 for b in s.column("boiler").to_pylist() if b == "b2")

    # states with their uncertainty: the model's variables and the engineering signals
    st = store.query("SELECT * FROM states WHERE boiler = 'b2' ORDER BY t_s")
    assert st.num_rows > 5
    for col in ("d_leak", "d_leak_std", "drum_pressure", "drum_pressure_std", "drum_level"):
        assert col in st.column_names
    assert (st.column("drum_pressure_std").to_numpy() > 0).all()
    # with the diagnoses' condition values: the leak isolated on b2 (null before judged)
    leak = st.column("process_leak_pct").to_numpy(zero_copy_only=False)
    assert np.nanmax(leak) >= 4.0 and np.isnan(leak[0])
    assert "process_unexplained_pct" in st.column_names and "feed_valve_error" in st.column_names

    # forecasts as issued: six signals per issue, curves over the lead time
    fc = store.query("SELECT * FROM forecasts")
    per_issue = store.query(
        "SELECT boiler, issued_t_s, count(*) AS n FROM forecasts GROUP BY ALL"
    ).column("n")
    assert fc.num_rows > 0 and set(per_issue.to_pylist()) == {6}
    lens = store.query(
        "SELECT DISTINCT len(lead_s) = len(mean) AND len(mean) = len(upper) AS ok FROM forecasts"
    )
    assert lens.column("ok").to_pylist() == [True]

    # the alarm transitions are the journal's
    journal = Journal(rrd.parent / "journal.sqlite", readonly=True)
    expected = [
        (e.boiler.split("/")[1], e.event.alarm, e.event.state, e.event.t_s)
        for e in reversed(journal.history(limit=10_000))
    ]
    got = store.query(
        "SELECT boiler, alarm, state, t_s FROM alarms ORDER BY wall_s, t_s"
    ).to_pylist()
    assert [(r["boiler"], r["alarm"], r["state"], r["t_s"]) for r in got] == expected

    # the leak's truth from the simulator, and one run for both writers
    faults = store.query(
        "SELECT boiler, kind, active, start_s FROM faults ORDER BY t_s"
    ).to_pylist()
    assert [(f["boiler"], f["kind"], f["active"]) for f in faults] == [
        ("b2", "steam_leak", False),
        ("b2", "steam_leak", True),
    ]
    runs = store.query("SELECT run, role, ended_unix_s, rows, software_version FROM runs")
    assert len(set(runs.column("run").to_pylist())) == 1
    assert sorted(runs.column("role").to_pylist()) == ["sensors", "twin"]
    rows = {r["role"]: orjson.loads(r["rows"]) for r in runs.to_pylist()}
    assert rows["twin"]["samples"] == taken and rows["sensors"]["faults"] == 2
    assert None not in runs.column("ended_unix_s").to_pylist()

    # each file names its schema, and a boiler's day is one file per kind after the run
    for f in (rrd.parent / "store").glob("*/vessel=*/boiler=*/date=*/*.parquet"):
        meta = pq.read_schema(f).metadata
        assert meta[SCHEMA_KEY].startswith(b"boiler-twin/store/"), f
    days = list((rrd.parent / "store" / "samples").glob("vessel=aurora/boiler=b1/date=*"))
    assert len(days) == 1 and len(list(days[0].glob("*.parquet"))) == 1


# -- the same rows from arrays and from the bus's documents --------------------------


def _warm_twin(level_mm: float = 0.0) -> FleetTwin:
    twin = FleetTwin(2, TwinConfig(model="seed"))
    n = 600
    b = np.repeat([0, 1], n // 2)
    j = np.tile(np.arange(n // 2) % len(SIGNALS), 2)
    t = np.tile(np.arange(n // 2) * 0.1, 2)
    nominal = {"drum_pressure": 16.0, "steam_flow": 8.0, "level_a": level_mm, "level_b": level_mm}
    v = np.array([nominal.get(SIGNALS[k], 50.0 if "valve" in SIGNALS[k] else 0.0) for k in j])
    twin.offer_many(b, j, t, np.tile(np.arange(n // 2), 2), v)
    twin.advance()
    return twin


@pytest.mark.parametrize("level_mm", [0.0, 250.0])  # at 250 mm, LAHH is forecast crossed
def test_the_twins_rows_and_the_recorders_rows_are_the_same(
    tmp_path: Path, level_mm: float
) -> None:
    twin = _warm_twin(level_mm)
    idx = np.arange(2)
    e = twin.estimate(idx)
    eng = twin.engineering(e, idx)
    status, ages = twin.quality()
    fc = twin.forecast(idx)
    bands = engineering_bands(fc, twin.model, twin.rating)
    t = twin.state.t_s

    direct = TwinStore(_writer(tmp_path / "direct"), BOILERS)
    direct.states(t, idx, twin.model.name, e, eng, status)
    direct.forecasts(fc, bands, FORECAST_SIGNALS, idx, Crossings(fc, twin.limits, idx))
    direct.writer.close()

    bus = BusStore(tmp_path / "bus", RunInfo(new_run_id(), "recorder"), background=False)
    docs = state_documents(t, twin.model, idx, e, eng, status, ages)
    for boiler, doc in zip(BOILERS, docs, strict=True):
        assert bus.take("states", boiler.vessel, boiler.boiler, orjson.loads(doc), 0.0)
    fdocs = forecast_documents(fc, twin.model, twin.rating, twin.limits, idx, bands)
    for boiler, doc in zip(BOILERS, fdocs, strict=True):
        assert bus.take("forecasts", boiler.vessel, boiler.boiler, orjson.loads(doc), 0.0)
    assert bus.close() == []

    a, b = VoyageStore(tmp_path / "direct"), VoyageStore(tmp_path / "bus")
    states = "SELECT * EXCLUDE (run, wall_s, date) FROM states ORDER BY boiler"
    assert a.query(states).to_pylist() == b.query(states).to_pylist()
    fcs = "SELECT * EXCLUDE (run, wall_s, date) FROM forecasts ORDER BY boiler, signal"
    left, right = a.query(fcs).to_pylist(), b.query(fcs).to_pylist()
    assert len(left) == 12
    crossed = [x["signal"] for x in left if x["crossings"] is not None]
    assert crossed == ([] if level_mm == 0.0 else ["drum_level", "drum_level"])
    for x, y in zip(left, right, strict=True):
        lead_x, lead_y = x.pop("lead_s"), y.pop("lead_s")
        np.testing.assert_allclose(lead_x, lead_y, atol=1e-9)  # the bus's are t_s − issued
        assert x == y


def test_alarm_transitions_from_the_twin_and_from_the_bus_are_the_same_rows(
    tmp_path: Path,
) -> None:
    events = [
        AlarmEvent(
            alarm="STEAM_LEAK",
            state="unack",
            previous="normal",
            priority="high",
            message="steam leak 8 %",
            t_s=322.5,
            value=0.08,
            limit=0.05,
        ),
        AlarmEvent(
            alarm="STEAM_LEAK",
            state="acked",
            previous="unack",
            priority="high",
            message="steam leak 8 %",
            t_s=330.0,
            user="chief",
            comment="seen",
        ),
        AlarmEvent(
            alarm="LEVEL_LOW",
            state="unack",
            previous="normal",
            priority="medium",
            message="level low",
            t_s=331.0,
        ),
    ]
    direct = TwinStore(_writer(tmp_path / "direct"), BOILERS)
    direct.alarms([1, 1, 0], events)
    assert direct.close() == []
    bus = BusStore(tmp_path / "bus", RunInfo(new_run_id(), "recorder"), background=False)
    for b, ev in zip([1, 1, 0], events, strict=True):
        assert bus.take("alarms", "aurora", BOILERS[b].boiler, orjson.loads(encode(ev)), 0.0)
    assert bus.close() == []
    sql = "SELECT * EXCLUDE (run, wall_s, date) FROM alarms ORDER BY t_s"
    rows = VoyageStore(tmp_path / "direct").query(sql).to_pylist()
    assert rows == VoyageStore(tmp_path / "bus").query(sql).to_pylist()
    assert [(r["boiler"], r["alarm"], r["state"], r["user"]) for r in rows] == [
        ("b2", "STEAM_LEAK", "unack", None),
        ("b2", "STEAM_LEAK", "acked", "chief"),
        ("b1", "LEVEL_LOW", "unack", None),
    ]


def test_samples_keep_their_offer_and_round_and_a_replay_reads_them_in_order(
    tmp_path: Path,
) -> None:
    store = TwinStore(_writer(tmp_path), BOILERS)
    _samples(store, 10, boiler=0)
    _samples(store, 5, boiler=1)
    store.advanced()
    _samples(store, 7, boiler=0, t0=1.0)
    store.writer.flush()
    _samples(store, 3, boiler=0, t0=2.0)  # in a later file
    assert store.writer.close().ok
    got = VoyageStore(tmp_path).samples_in_order("aurora", "b1")
    assert got.column("arrival").to_pylist() == [*range(10), *range(15, 25)]
    assert got.column("batch").to_pylist() == [0] * 10 + [2] * 7 + [3] * 3
    assert got.column("round").to_pylist() == [0] * 10 + [1] * 10
    assert got.column("source").to_pylist() == ["gw"] * 20
    assert got.column("signal").to_pylist()[:8] == [*SIGNALS, SIGNALS[0]]


def test_an_empty_store_answers_with_no_rows(tmp_path: Path) -> None:
    store = VoyageStore(tmp_path / "nothing")
    for kind in ("samples", "states", "forecasts", "alarms", "faults", "runs"):
        assert store.query(f"SELECT * FROM {kind}").num_rows == 0


# -- faults ----------------------------------------------------------------------------


def test_malformed_rows_and_documents_are_counted_not_written(tmp_path: Path) -> None:
    w = _writer(tmp_path)
    p = w.partition("aurora", "b1")
    assert not w.append("samples", p, {"t_s": [1.0, 2.0], "seq": [1]})  # lengths disagree
    assert not w.append("nonsense", p, {"t_s": [1.0]})
    assert w.append("alarms", p, {"t_s": [1.0], "bogus": ["x"]})  # found when written
    assert w.append("alarms", p, {"t_s": ["not a time"], "alarm": ["X"]})
    assert w.append("alarms", p, {"t_s": [2.0], "alarm": ["GOOD"], "state": ["unack"]})
    health = w.close()
    assert health.malformed == 4 and health.written == 1 and health.ok
    assert VoyageStore(tmp_path).query("SELECT alarm FROM alarms").to_pylist() == [
        {"alarm": "GOOD"}
    ]
    bus = BusStore(tmp_path / "bus", RunInfo(new_run_id(), "recorder"), background=False)
    assert not bus.take("states", "aurora", "b1", {"t_s": 1.0}, 0.0)  # no states
    assert not bus.take("forecasts", "aurora", "b1", [1, 2], 0.0)
    assert bus.close() == ["store: 2 documents without their kind's fields"]


def test_a_full_disk_holds_the_rows_and_writes_them_when_there_is_room(tmp_path: Path) -> None:
    with small_disk(tmp_path / "disk", "2m") as disk:
        w = _writer(disk / "store")
        store = TwinStore(w, BOILERS)
        _samples(store, 100)
        assert w.flush().ok
        filler = fill(disk)
        for k in range(5):
            _samples(store, 100, t0=10.0 * (k + 1))
            health = w.flush()
        assert not health.ok and health.pending == 500 and health.dropped == 0
        assert health.write_errors >= 5 and "No space left" in str(health.last_error)
        assert not list(disk.rglob(".*.tmp"))  # no half-written file left behind
        filler.unlink()
        healed = w.close()
        assert healed.ok and healed.written == 600 and healed.dropped == 0
        got = VoyageStore(disk / "store").samples_in_order("aurora", "b1")
        assert got.column("arrival").to_pylist() == list(range(600))


def test_rows_beyond_the_bound_are_dropped_oldest_first_and_counted(tmp_path: Path) -> None:
    with small_disk(tmp_path / "disk", "2m") as disk:
        w = _writer(disk / "store", max_rows=250, compact=False)
        store = TwinStore(w, BOILERS)
        filler = fill(disk)
        for k in range(6):
            _samples(store, 100, t0=10.0 * k)
            w.flush()
        health = w.health()
        assert health.pending == 200 and health.dropped == 400
        filler.unlink()
        assert w.close().ok
        got = VoyageStore(disk / "store").samples_in_order("aurora", "b1")
        assert got.column("arrival").to_pylist() == list(range(400, 600))  # the newest


def test_files_are_compacted_as_they_accumulate_and_a_day_over_into_one(tmp_path: Path) -> None:
    w = _writer(tmp_path)
    store = TwinStore(w, BOILERS)
    day = tmp_path / "samples" / "vessel=aurora" / "boiler=b1"
    for k in range(25):  # 25 flushes: the first 20 merged into one
        _samples(store, 14, t0=10.0 * k)
        w.flush()
    files = list(day.glob("date=*/*.parquet"))
    assert len(files) == 1 + 5
    # rows of a day that is over (taken in yesterday, by the wall clock) are one file
    yesterday = time.time() - 86_400.0
    for k in range(3):
        b = np.zeros(7, dtype=np.int64)
        taken = (b, np.arange(7), np.full(7, 1e3 + k), np.arange(7), np.ones(7), b, b + 1)
        store.samples(taken, b, {0: "gw"}, wall_s=yesterday)
        w.flush()
    days = sorted(day.glob("date=*"))
    assert len(days) == 2 and len(list(days[0].glob("*.parquet"))) == 1
    assert w.close().ok
    assert [len(list(d.glob("*.parquet"))) for d in days] == [1, 1]
    # the compacted day is sorted by signal; arrival still gives the order taken in
    one = pq.read_table(next(days[1].glob("*.parquet")))
    signals = one.column("signal").to_pylist()
    assert signals == sorted(signals, key=SIGNALS.index) or signals == sorted(signals)
    got = VoyageStore(tmp_path).samples_in_order("aurora", "b1")
    assert got.column("arrival").to_pylist() == list(range(25 * 14 + 21))


def test_a_fleets_store_ashore_holds_what_its_twin_kept_aboard(tmp_path: Path) -> None:
    """``twin``, ``sensors`` and ``recorder --store`` as processes over zenoh, on a
    manifest of two models (the simulator's three groups, the twin's two: aux2's own
    coefficients share aux1's core fleet): the twin's groups write one run; the recorder
    ashore keeps every state and alarm transition the twin kept, and its forecasts."""
    manifest = tmp_path / "fleet.toml"
    manifest.write_text(GOOD)
    ep = f"tcp/127.0.0.1:{free_port()}"
    aboard, ashore = tmp_path / "aboard", tmp_path / "ashore"
    of_aurora = ("--manifest", str(manifest), "--vessel", "aurora", "--status-every", "0")
    twin_args = ("--listen", ep, "--journal", str(tmp_path / "j.sqlite"), "--store", str(aboard))
    with BoilerTwin("twin", *of_aurora, *twin_args) as twin:
        twin.wait_for("twin: ready: serving 3 boilers in 2 groups", timeout_s=90.0)
        rec_args = ("--connect", ep, "--out", str(tmp_path / "rec"), "--store", str(ashore))
        with BoilerTwin("recorder", *rec_args, "--status-every", "0") as recorder:
            recorder.wait_for("recorder: ready", timeout_s=30.0)
            sensor_args = ("--connect", ep, "--speed", "10", "--duration", "60")
            with BoilerTwin("sensors", *of_aurora, *sensor_args, "--store", str(aboard)) as sim:
                assert sim.wait(120.0) == 0, sim.output()
            time.sleep(2.0)  # the last states reach the recorder
            assert twin.stop() == 0, twin.output()
            time.sleep(1.0)
            assert recorder.stop() == 0, recorder.output()
    a, b = VoyageStore(aboard), VoyageStore(ashore)
    runs = a.query("SELECT run, role FROM runs ORDER BY role").to_pylist()
    assert [r["role"] for r in runs] == ["sensors"] * 3 + ["twin"] * 2  # a writer per group
    for role in ("sensors", "twin"):  # the groups' one run
        assert len({r["run"] for r in runs if r["role"] == role}) == 1
    states = "SELECT boiler, t_s, model, drum_pressure, drum_pressure_std FROM states"
    kept = {tuple(r.values()) for r in a.query(states).to_pylist()}
    got = {tuple(r.values()) for r in b.query(states).to_pylist()}
    assert len(kept) > 5 and kept <= got, sorted(kept - got)[:5]
    models = {
        r["boiler"]: r["model"] for r in b.query("SELECT boiler, model FROM states").to_pylist()
    }
    assert models == {"aux1": "seed", "aux2": "seed", "exhaust_gas": "bell_astrom"}
    alarms = "SELECT boiler, alarm, state, t_s FROM alarms ORDER BY boiler, t_s, alarm, state"
    assert a.query(alarms).to_pylist() == b.query(alarms).to_pylist()
    fc = "SELECT boiler, issued_t_s, signal, mean FROM forecasts"
    kept_fc = {
        (r["boiler"], r["issued_t_s"], r["signal"]): r["mean"] for r in a.query(fc).to_pylist()
    }
    got_fc = {
        (r["boiler"], r["issued_t_s"], r["signal"]): r["mean"] for r in b.query(fc).to_pylist()
    }
    assert kept_fc and all(got_fc.get(k) == v for k, v in kept_fc.items())
