"""The alarm journal on a real SQLite file: written before published, read back with
filters, restored after a writer killed with SIGKILL, safe for one writer and many
readers, and clear errors for damaged files and rows."""

from __future__ import annotations

import json
import os
import signal
import sqlite3
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from services.bus.codec import decode_any, encode
from services.bus.schemas import AlarmList
from services.journal import Journal, JournalError
from services.twin.publishing import to_event, to_status
from twin_core.twin import alarms as al

ROOT = Path(__file__).resolve().parents[1]
BOILERS = ("ship1/b1", "ship1/b2", "ship2/b1")
DEFS = {
    "model": "test",
    "alarms": [
        {"tag": "LAL", "kind": "process", "signal": "level", "comparison": "<",
         "setpoint": -100, "priority": "high", "message": "low level {value:.0f} mm"},
        {"tag": "PAL", "kind": "process", "signal": "pressure", "comparison": "<",
         "setpoint": 10, "priority": "medium", "message": "low pressure {value:.1f} bar"},
    ],
}  # fmt: skip


def table(batch: int = len(BOILERS)) -> al.AlarmTable:
    return al.alarm_table(al.parse_alarm_set(DEFS), batch)


def values(k: int, batch: int = len(BOILERS)) -> np.ndarray:
    """A scripted upset: each boiler's level and pressure go low and recover in turn."""
    i = np.arange(batch)
    level = np.where(((k + 3 * i) // 7) % 2 == 0, -200.0, 0.0)
    pressure = np.where(((k + 5 * i) // 11) % 2 == 0, 5.0, 15.0)
    return np.stack([level, pressure], axis=1)


def drive(
    journal: Journal, tab: al.AlarmTable, bank: al.AlarmBank, k0: int, k1: int
) -> tuple[al.AlarmBank, list[tuple[str, str, str, float]]]:
    """Ticks k0 … k1 − 1, acknowledging every third tick; what was published."""
    published = []
    for k in range(k0, k1):
        bank, trs = al.evaluate(tab, bank, values(k, tab.batch), float(k))
        if k % 3 == 0:
            for i, j in np.argwhere(bank.published() == al.UNACK):
                bank, tr = al.command(tab, bank, int(i), tab.alarms.tags[j], "ack", "op", float(k))
                trs.append(tr)
        for boiler, ev in journal.record_all(BOILERS[: tab.batch], trs):
            published.append((boiler, ev.alarm, ev.state, ev.t_s))
    return bank, published


def test_record_then_read_back_with_filters(tmp_path: Path) -> None:
    tab = table()
    with Journal(tmp_path / "j.sqlite", to_event=to_event) as j:
        bank, published = drive(j, tab, al.initial_bank(tab), 0, 40)
        assert j.count() == len(published) > 20
        newest = j.history(limit=5)
        assert [e.seq for e in newest] == sorted((e.seq for e in newest), reverse=True)
        assert (newest[0].boiler, newest[0].event.alarm, newest[0].event.state) == published[-1][:3]
        b2 = j.history(boiler="ship1/b2", alarm="LAL", limit=1000)
        assert {(e.boiler, e.event.alarm) for e in b2} == {("ship1/b2", "LAL")}
        assert len(b2) == sum(1 for p in published if p[:2] == ("ship1/b2", "LAL"))
        acked = j.history(state="acked", limit=1000)
        assert acked and all(e.event.user == "op" and e.cause == "ack" for e in acked)
        window = j.history(since_s=10.0, until_s=20.0, priority="medium", limit=1000)
        assert window and all(
            10 <= e.event.t_s <= 20 and e.event.priority == "medium" for e in window
        )
        page = j.history(limit=3, offset=3)
        assert [e.seq for e in page] == [e.seq for e in j.history(limit=6)][3:]
        row = newest[0].as_dict()
        assert {"seq", "boiler", "alarm", "state", "t_s", "first_out", "cause"} <= set(row)
        json.dumps(row)
        # active: the last state of each alarm not normal, as the bank has it
        live = {
            (BOILERS[s.boiler], s.alarm, s.state)
            for i in range(tab.batch)
            for s in al.statuses(tab, bank, i)
        }
        assert {(e.boiler, e.event.alarm, e.event.state) for e in j.active()} == live
        # the twin's reply to a get on .../twin/alarms
        reply = AlarmList(t_s=40.0, alarms=[to_status(s) for s in al.statuses(tab, bank, 0)])
        assert decode_any(encode(reply)) == reply
        for bad in ({"state": "loud"}, {"priority": "urgent"}, {"limit": 0}, {"offset": -1}):
            with pytest.raises(ValueError):
                j.history(**bad)  # type: ignore[arg-type]


def test_performance_from_the_journal(tmp_path: Path) -> None:
    tab = table()
    with Journal(tmp_path / "j.sqlite", to_event=to_event) as j:
        _, published = drive(j, tab, al.initial_bank(tab), 0, 120)
        perf = j.performance()
        activations = [p for p in published if p[2] == "unack"]
        assert perf.activations == len(activations)
        assert perf.end_s - perf.start_s == pytest.approx(published[-1][3] - published[0][3])
        assert perf.peak_per_10min == perf.activations  # all within 2 minutes: a flood
        assert perf.floods and perf.floods[0].activations == perf.activations
        one = j.performance(boiler="ship1/b1")
        assert {c.alarm for c in one.most_frequent} <= {"LAL", "PAL"}
        assert sum(c.count for c in one.most_frequent) == one.activations
        assert {c.alarm.split("/")[0] for c in perf.most_frequent} <= {"ship1", "ship2"}


def test_restore_gives_back_the_states_and_continues_without_a_duplicate(tmp_path: Path) -> None:
    tab = table()
    path = tmp_path / "j.sqlite"
    with Journal(path, to_event=to_event) as j:
        bank, _ = drive(j, tab, al.initial_bank(tab), 0, 30)
        bank, tr = al.command(tab, bank, 2, "PAL", "shelve", "c.engineer", 30.0, "known", 600.0)
        j.record(BOILERS[2], tr)
    with Journal(path) as j:
        back = al.restore(tab, j.restored(BOILERS), 30.0)
        np.testing.assert_array_equal(back.published(), bank.published())
        assert al.statuses(tab, back, 2)[0].shelved_until_s == 630.0
        # the next tick with the last tick's conditions changes nothing
        _, trs = al.evaluate(tab, back, values(29), 30.5)
        assert trs == []


WRITER = """
import json, sys, time
import numpy as np
sys.path.insert(0, {root!r})
from tests.test_journal import BOILERS, table, values
from services.journal import Journal
from services.twin.publishing import to_event
from twin_core.twin import alarms as al
tab = table()
j = Journal({path!r}, to_event=to_event)
bank = al.restore(tab, j.restored(BOILERS))
k = {k0}
while True:
    bank, trs = al.evaluate(tab, bank, values(k), float(k))
    for boiler, ev in j.record_all(BOILERS, trs):  # committed: now publish
        print(json.dumps([boiler, ev.alarm, ev.state, ev.t_s]), flush=True)
    k += 1
    time.sleep(0.002)
"""


def test_a_writer_killed_with_sigkill_loses_no_published_transition(tmp_path: Path) -> None:
    path = tmp_path / "j.sqlite"
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    published: list[list[object]] = []
    for k0 in (0, 10_000):  # the second run is the restart, restoring the first's states
        script = WRITER.format(root=str(ROOT), path=str(path), k0=k0)
        proc = subprocess.Popen(
            [sys.executable, "-c", script], stdout=subprocess.PIPE, text=True, env=env
        )
        assert proc.stdout is not None
        try:
            for line in proc.stdout:
                published.append(json.loads(line))
                if len(published) >= 60 * (1 + k0 // 10_000):
                    break
        finally:
            os.kill(proc.pid, signal.SIGKILL)  # mid-run: no cleanup, no final commit
            proc.wait(timeout=30)
        assert proc.returncode == -signal.SIGKILL
    with Journal(path) as j:
        j.check()
        rows = [
            [e.boiler, e.event.alarm, e.event.state, e.event.t_s]
            for e in reversed(j.history(limit=10_000))
        ]
    # everything published is in the journal, in order; what the journal has past the
    # last line read was committed and would have been published next
    it = iter(rows)
    assert all(any(p == r for r in it) for p in published)
    # the restart restored the states: its first transitions continue the lifecycle
    first_run = [p for p in published if float(p[3]) < 10_000]
    second_run = [p for p in published if float(p[3]) >= 10_000]
    assert first_run and second_run
    last: dict[tuple[object, object], object] = {}
    for b, a, state, _ in rows:
        last[(b, a)] = state
    with Journal(path) as j:
        back = al.restore(table(), j.restored(BOILERS))
    states = {
        (BOILERS[s.boiler], s.alarm): s.state
        for i in range(3)
        for s in al.statuses(table(), back, i)
    }
    assert states == {k: v for k, v in last.items() if v != "normal"}


def test_concurrent_readers_while_one_writer_writes(tmp_path: Path) -> None:
    tab = table()
    errors: list[BaseException] = []
    with Journal(tmp_path / "j.sqlite", to_event=to_event) as j:
        done = threading.Event()

        def read() -> None:
            try:
                while not done.is_set():
                    j.history(limit=50)
                    j.active()
                    j.performance()
            except BaseException as exc:
                errors.append(exc)

        readers = [threading.Thread(target=read) for _ in range(4)]
        for r in readers:
            r.start()
        _, published = drive(j, tab, al.initial_bank(tab), 0, 60)
        done.set()
        for r in readers:
            r.join(timeout=30)
        assert not errors
        assert j.count() == len(published)
    with Journal(tmp_path / "j.sqlite", readonly=True) as ro:
        assert ro.count() == len(published)
        with pytest.raises(JournalError, match="read-only"):
            ro.record("ship1/b1", [])  # nothing to write is still refused: no writer


def test_a_damaged_file_or_row_is_a_clear_error(tmp_path: Path) -> None:
    junk = tmp_path / "junk.sqlite"
    junk.write_bytes(b"this is not a database" * 100)
    with pytest.raises(JournalError, match=r"junk\.sqlite: not a usable SQLite database"):
        Journal(junk)
    path = tmp_path / "j.sqlite"
    tab = table()
    with Journal(path, to_event=to_event) as j:
        drive(j, tab, al.initial_bank(tab), 0, 10)
    con = sqlite3.connect(path)
    con.execute("UPDATE transitions SET state = 'exploded' WHERE seq = 2")
    con.commit()
    con.close()
    with Journal(path) as j, pytest.raises(JournalError, match="row 2 is not a valid alarm"):
        j.history(limit=1000)
    con = sqlite3.connect(path)
    con.execute("UPDATE meta SET value = 'someone-else/9' WHERE key = 'schema'")
    con.commit()
    con.close()
    with pytest.raises(JournalError, match="schema 'someone-else/9'"):
        Journal(path)
    with pytest.raises(JournalError, match="schema 'someone-else/9'"):
        Journal(path, readonly=True)
    with pytest.raises(JournalError, match="no such file"):
        Journal(tmp_path / "missing.sqlite", readonly=True)


def test_the_sqlite_file_copied_alone_after_close_holds_every_row(tmp_path: Path) -> None:
    """close() checkpoints the WAL into the .sqlite file, even with a reader still open
    (the API's, in another process; here another connection and a reading thread), so a
    copy of that one file, without its -wal, has every table and row."""
    tab = table()
    path = tmp_path / "j.sqlite"
    writer = Journal(path, to_event=to_event)
    reader = Journal(path, readonly=True)
    _, published = drive(writer, tab, al.initial_bank(tab), 0, 40)
    thread = threading.Thread(target=lambda: writer.history(limit=5))
    thread.start()
    thread.join()
    assert reader.count() == len(published) > 20
    writer.close()
    copy = tmp_path / "copy" / "j.sqlite"
    copy.parent.mkdir()
    copy.write_bytes(path.read_bytes())  # the .sqlite only: no -wal, no -shm
    reader.close()
    assert sorted(p.name for p in copy.parent.iterdir()) == ["j.sqlite"]
    con = sqlite3.connect(copy)
    try:
        tables = {r[0] for r in con.execute("SELECT name FROM sqlite_master WHERE type='table'")}
        assert {"meta", "transitions"} <= tables, tables
        assert con.execute("SELECT COUNT(*) FROM transitions").fetchone()[0] == len(published)
    finally:
        con.close()
    with Journal(copy, readonly=True) as ro:
        newest = ro.history(limit=1)[0]
        assert (newest.boiler, newest.event.alarm, newest.event.state) == published[-1][:3]


def test_each_writer_is_a_run_and_a_new_twin_inherits_no_alarm(tmp_path: Path) -> None:
    tab = table()
    path = tmp_path / "j.sqlite"
    with Journal(path, to_event=to_event, run_id="first") as j:
        bank, _ = drive(j, tab, al.initial_bank(tab), 0, 30)
        assert j.save_snapshot("fp", 29.0, b"body") is None
    active = {(e.boiler, e.event.alarm) for e in Journal(path, readonly=True).active()}
    assert active  # the scripted upset leaves alarms active at the end
    with Journal(path, to_event=to_event, run_id="resumed") as j:  # a restart: the same twin
        assert {(BOILERS[r.boiler], r.alarm) for r in j.restored(BOILERS)} >= active
        assert j.snapshot() is not None
        j.record_all(BOILERS, al.evaluate(tab, bank, values(0), 100.0)[1])
    with Journal(path, to_event=to_event, run_id="fresh", resume=False) as j:
        assert j.restored(BOILERS) == [] and j.active() == [] and j.snapshot() is None
        fresh = al.restore(tab, j.restored(BOILERS), 0.0)
        trs = al.evaluate(tab, fresh, values(0), 0.0)[1]
        j.record_all(BOILERS, trs)
        assert trs and all(e.run_id == "fresh" for e in j.active())
    rows = Journal(path, readonly=True)
    runs = rows.runs()
    assert [r.run_id for r in runs] == ["fresh", "resumed", "first"]
    assert [r.resumed_from for r in runs] == [None, "first", None]
    assert all(r.ended_at is not None and r.ended_at >= r.started_at for r in runs)
    assert runs[0].started_at >= runs[1].ended_at  # type: ignore[operator]
    every = rows.history(limit=10_000)
    assert {e.run_id for e in every} == {"first", "resumed", "fresh"}
    first = rows.history(run_id="first", limit=10_000)
    assert first and {e.run_id for e in first} == {"first"} and len(first) < len(every)
    assert rows.history(limit=1)[0].as_dict()["run_id"] == "fresh"  # the REST row carries it
    rows.close()


def _as_version_1(path: Path) -> None:
    """Turn a journal into one the code before runs wrote (schema journal/1)."""
    con = sqlite3.connect(path)
    con.executescript(
        "DROP INDEX transitions_by_run; ALTER TABLE transitions DROP COLUMN run_id;"
        " DROP TABLE runs; UPDATE meta SET value = 'boiler-twin/journal/1' WHERE key = 'schema';"
    )
    con.close()


def test_a_journal_of_schema_1_is_read_as_it_is_and_migrated_by_its_next_writer(
    tmp_path: Path,
) -> None:
    tab = table()
    path = tmp_path / "j.sqlite"
    with Journal(path, to_event=to_event) as j:
        drive(j, tab, al.initial_bank(tab), 0, 30)
        before = [(e.seq, e.event.alarm, e.event.state) for e in j.history(limit=10_000)]
        states = j.restored(BOILERS)
    _as_version_1(path)
    old = Journal(path, readonly=True)
    assert [(e.seq, e.event.alarm, e.event.state) for e in old.history(limit=10_000)] == before
    assert {e.run_id for e in old.history(limit=10_000)} == {None} and old.runs() == []
    assert old.active()
    old.close()
    with Journal(path, to_event=to_event, run_id="next") as j:  # migrated, then resumed
        assert j.restored(BOILERS) == states
        legacy = j.runs()[1]
        assert legacy.run_id.endswith("-journal1") and j.runs()[0].resumed_from == legacy.run_id
        assert {e.run_id for e in j.history(limit=10_000)} == {legacy.run_id}
        first = min(e.recorded_at for e in j.history(limit=10_000))
        assert legacy.started_at == first and legacy.ended_at is not None
    con = sqlite3.connect(path)
    assert con.execute("SELECT value FROM meta").fetchone()[0] == "boiler-twin/journal/2"
    con.close()
    con = sqlite3.connect(path)
    con.execute("UPDATE meta SET value = 'boiler-twin/journal/9'")
    con.commit()
    con.close()
    with pytest.raises(JournalError, match=r"schema 'boiler-twin/journal/9'.*journal/2"):
        Journal(path, readonly=True)


@pytest.mark.timeout(240)
def test_a_twin_killed_and_restarted_is_a_new_run_that_resumes_the_last(tmp_path: Path) -> None:
    """kill -9 during a fault, start again on the journal: the second process is a run of
    its own, resumed from the first (which never ended), and the fault's alarm the first
    raised is restored, still active, not raised again."""
    from tests.processes import BoilerTwin, free_port

    ep = f"tcp/127.0.0.1:{free_port()}"
    journal = tmp_path / "journal.sqlite"

    def twin() -> BoilerTwin:
        return BoilerTwin(
            "twin", "--boilers", "2", "--connect", ep, "--status-every", "0",
            "--journal", str(journal), "--snapshot-every", "0.5",
        )  # fmt: skip

    def level_alarms() -> list[object]:
        if not journal.exists():
            return []
        with Journal(journal, readonly=True) as rows:
            return [e for e in rows.active("aurora/b1") if e.event.alarm.startswith("LT_")]

    with BoilerTwin(
        "sensors", "--boilers", "2", "--listen", ep, "--speed", "5", "--status-every", "0",
        "--fault", "bias:level_a,start=60,magnitude=-60,boiler=b1",
    ) as sensors:  # fmt: skip
        sensors.wait_for("sensors: ready")
        first = twin()
        try:
            first.wait_for("twin: ready", 120.0)
            deadline = time.monotonic() + 120.0
            while not level_alarms() and time.monotonic() < deadline:
                time.sleep(0.2)
            raised = level_alarms()
            assert raised, first.output()
            time.sleep(1.5)  # snapshots with the fault known
            first.proc.kill()
            first.wait(10.0)
        finally:
            first.kill()
        with twin() as again:
            again.wait_for("twin: ready", 120.0)
            again.wait_for("restart: 2 boilers resumed", 60.0)
            time.sleep(3.0)
            assert again.stop() == 0, again.output()
    with Journal(journal, readonly=True) as rows:
        second, killed = rows.runs()
        assert killed.ended_at is None and second.ended_at is not None
        assert second.resumed_from == killed.run_id
        still = {(e.event.alarm, e.run_id) for e in rows.active("aurora/b1")}
        assert {(e.event.alarm, killed.run_id) for e in raised} <= still  # type: ignore[attr-defined]
        again_raised = [
            e for e in rows.history(run_id=second.run_id, state="unack", limit=1000)
            if e.event.previous == "normal"
        ]  # fmt: skip
        assert again_raised == [], again_raised
