"""Fail-safe I/O: forecasts bounded in points (core, bus and REST alike), a journal
that survives a full, read-only or damaged disk, and API workers that die with the API."""

from __future__ import annotations

import contextlib
import json
import math
import os
import signal
import sqlite3
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import httpx
import numpy as np
import pytest

from services.bus.codec import DecodeError, decode, encode
from services.bus.schemas import WhatIfRequest
from services.journal import Journal, JournalError
from services.journal.store import JournalHealth
from services.twin.publishing import to_event
from tests import test_journal as tj
from tests.conftest import scenario_doc
from tests.disks import fill, small_disk
from tests.test_api_support import AUTH, KEY, ApiServer
from tests.test_twin_core import feed
from twin_core.twin import alarms as al
from twin_core.twin.bounds import MAX_FORECAST_POINTS, MIN_FORECAST_STEP_S, check_forecast_span
from twin_core.twin.fleet import FleetTwin, TwinConfig
from twin_core.twin.forecast import forecast

ROOT = Path(__file__).resolve().parents[1]

# -- bounded work -------------------------------------------------------------------------

BAD_STEPS = [0.001, 1e-5, 5e-324, math.nan, math.inf, -1.0, 0.0]


@pytest.fixture(scope="module")
def twin() -> FleetTwin:
    twin = FleetTwin(1, TwinConfig(lateness_s=0.0, horizon_s=120.0))
    feed(twin, 1, 5.0)
    return twin


@pytest.mark.parametrize("step_s", BAD_STEPS)
def test_the_core_refuses_a_step_below_the_floor_naming_it(twin: FleetTwin, step_s: float) -> None:
    with pytest.raises(ValueError, match=r"^step_s: must be a finite step of at least 0\.1 s"):
        forecast(twin.state, twin.fp, None, horizon_s=60.0, step_s=step_s)
    if math.isfinite(step_s):  # the fleet clamps an infinite step to the horizon
        with pytest.raises(ValueError, match=r"^step_s: "):
            twin.forecast(horizon_s=60.0, step_s=step_s)


def test_the_core_refuses_too_many_points_or_a_step_over_the_horizon(twin: FleetTwin) -> None:
    with pytest.raises(ValueError, match=r"^step_s: horizon_s / step_s = 6000 points exceeds 3600"):
        twin.forecast(horizon_s=600.0, step_s=0.1)
    with pytest.raises(ValueError, match=r"^step_s: 20 s must not exceed horizon_s = 10 s"):
        check_forecast_span(10.0, 20.0)
    for horizon in (math.nan, math.inf, -5.0, 1e308):
        with pytest.raises(ValueError, match=r"^(horizon_s|step_s): "):
            check_forecast_span(horizon, 1.0)
    # the fleet clamps its step to a shorter horizon: the horizon has the step's floor
    with pytest.raises(ValueError, match=r"^horizon_s: must be a finite horizon of at least"):
        twin.forecast(horizon_s=0.05)


def test_a_legal_small_step_still_forecasts(twin: FleetTwin) -> None:
    fc = twin.forecast(horizon_s=MAX_FORECAST_POINTS * MIN_FORECAST_STEP_S, step_s=0.1)
    assert fc.lead_s.shape == (MAX_FORECAST_POINTS + 1,)
    assert np.all(np.isfinite(fc.mean))


@pytest.mark.parametrize(
    ("doc", "field"),
    [
        *(({"step_s": s}, "step_s") for s in (0.001, 1e-5, 5e-324, -1.0, 0.0)),
        ({"horizon_s": 600.0, "step_s": 0.1}, "step_s"),  # 6000 points
        ({"horizon_s": 10.0, "step_s": 20.0}, "step_s"),
        ({"horizon_s": 7200.0}, "horizon_s"),
        ({"horizon_s": 0.05}, "horizon_s"),
    ],
)
def test_a_zenoh_what_if_out_of_bounds_is_refused_naming_the_field(
    doc: dict[str, Any], field: str
) -> None:
    payload = json.dumps({"schema": WhatIfRequest.SCHEMA, **doc}).encode()
    with pytest.raises(DecodeError) as info:
        decode(payload, WhatIfRequest)
    assert info.value.field == field, info.value
    assert field in str(info.value)


def test_a_zenoh_what_if_within_bounds_is_accepted() -> None:
    req = WhatIfRequest(horizon_s=360.0, step_s=0.1)
    assert decode(encode(req), WhatIfRequest) == req


REST_BAD = [
    *(
        ({"horizon_s": 60, "step_s": s}, "query.step_s")
        for s in ("0.001", "1e-5", "5e-324", "nan", "inf", "-1", "0")
    ),
    ({"horizon_s": 10, "step_s": 20}, "query.step_s"),
    ({"horizon_s": 600, "step_s": 0.1}, "query.step_s"),  # 6000 points
    ({"step_s": 0.5}, "query.step_s"),  # against a twin's horizon of up to 3600 s
    ({"horizon_s": 0.05}, "query.horizon_s"),  # the twin's step clamped to it: too small
]


@pytest.mark.parametrize(("params", "field"), REST_BAD)
def test_rest_forecast_out_of_bounds_is_a_422_naming_the_field(
    api: httpx.Client, params: dict[str, Any], field: str
) -> None:
    r = api.get("/boilers/aurora/b1/forecast", params=params)
    assert r.status_code == 422, r.text
    assert r.json()["field"] == field and field[6:] in r.json()["message"], r.json()


@pytest.mark.parametrize(
    ("body", "field"),
    [
        *(({"horizon_s": 60, "step_s": s}, "body.step_s") for s in (0.001, 1e-5, 5e-324, -1, 0)),
        ({"horizon_s": 10, "step_s": 20}, "body.step_s"),
        ({"horizon_s": 600, "step_s": 0.1}, "body.step_s"),
        ({"horizon_s": 0.05}, "body.horizon_s"),
    ],
)
def test_rest_what_if_out_of_bounds_is_a_422_naming_the_field(
    api: httpx.Client, body: dict[str, Any], field: str
) -> None:
    r = api.post("/boilers/aurora/b1/forecast/what-if", json=body)
    assert r.status_code == 422, r.text
    assert r.json()["field"] == field and field[5:] in r.json()["message"], r.json()


def test_rest_non_finite_what_if_steps_are_a_422(api: httpx.Client) -> None:
    for text in (b"NaN", b"Infinity", b"-Infinity", b"1e999"):
        body = b'{"horizon_s": 60, "step_s": ' + text + b"}"
        r = api.post(
            "/boilers/aurora/b1/forecast/what-if",
            content=body,
            headers={"Content-Type": "application/json"},
        )
        assert r.status_code == 422, (text, r.text)
        assert r.json()["field"] == "body.step_s", r.json()


def test_rest_a_legal_small_step_still_works(api: httpx.Client) -> None:
    r = api.get("/boilers/aurora/b1/forecast", params={"horizon_s": 60, "step_s": 0.1})
    assert r.status_code == 200, r.text
    plan = {"horizon_s": 60, "step_s": 0.1}
    assert api.post("/boilers/aurora/b1/forecast/what-if", json=plan).status_code == 200


# -- the journal: durable but not fatal -----------------------------------------------------


def _rows(path: Path) -> list[tuple[str, str, str, float]]:
    with Journal(path, readonly=True) as j:
        return [
            (e.boiler, e.event.alarm, e.event.state, e.event.t_s)
            for e in reversed(j.history(limit=10_000))
        ]


def _reference(tmp_path: Path, k1: int) -> list[tuple[str, str, str, float]]:
    """What ticks 0 … k1 − 1 publish with a healthy disk."""
    tab = tj.table()
    with Journal(tmp_path / "reference.sqlite", to_event=to_event) as j:
        _, published = tj.drive(j, tab, al.initial_bank(tab), 0, k1)
    return [tuple(p) for p in published]  # type: ignore[misc]


def test_a_full_disk_holds_the_transitions_and_writes_them_when_there_is_room(
    tmp_path: Path,
) -> None:
    with small_disk(tmp_path / "disk") as disk:
        path = disk / "j.sqlite"
        tab = tj.table()
        j = Journal(path, retry_every_s=0.0, to_event=to_event)
        bank, published = tj.drive(j, tab, al.initial_bank(tab), 0, 10)
        assert j.health().ok and j.health().written == len(published)
        filler = fill(disk)
        k, faulted_at = 10, None
        while k < 400:  # until the disk refuses a write, then 40 ticks more
            bank, more = tj.drive(j, tab, bank, k, k + 1)
            published += more
            k += 1
            health = j.health()
            if faulted_at is None and not health.ok:
                faulted_at = k
                assert "database or disk is full" in str(health.last_error), health
                assert health.since is not None and health.dropped == 0
            if faulted_at is not None and k >= faulted_at + 40:
                break
        assert faulted_at is not None, "the full disk never refused a write"
        health = j.health()
        assert not health.ok and health.pending > 0 and health.dropped == 0
        assert health.written + health.pending == len(published)
        # every event was returned, so published, as with a healthy disk
        assert published == tj_published(_reference(tmp_path, k))
        assert j.flush().pending == health.pending  # still full: still waiting
        filler.unlink()
        after = j.flush()
        assert after.ok and after.pending == 0 and after.since is None
        assert after.written == len(published) and after.last_error == health.last_error
        j.close()
        assert _rows(path) == tj_published(published)


def tj_published(rows: list[Any]) -> list[tuple[str, str, str, float]]:
    return [(str(b), str(a), str(s), float(t)) for b, a, s, t in rows]


def test_an_overflowing_buffer_drops_the_oldest_and_counts_them(tmp_path: Path) -> None:
    with small_disk(tmp_path / "disk") as disk:
        path = disk / "j.sqlite"
        tab = tj.table()
        j = Journal(path, buffer_rows=8, retry_every_s=0.0, to_event=to_event)
        bank, published = tj.drive(j, tab, al.initial_bank(tab), 0, 5)
        written = len(published)
        filler = fill(disk)
        k = 5
        while j.health().ok:  # until the disk refuses a write
            bank, more = tj.drive(j, tab, bank, k, k + 1)
            published += more
            k += 1
        written = j.health().written
        bank, more = tj.drive(j, tab, bank, k, k + 60)
        published += more
        health = j.health()
        assert health.pending == 8
        assert health.dropped == len(published) - written - 8 > 0
        filler.unlink()
        assert j.flush().ok
        j.close()
        # the journal has what was written before the fault, then the newest 8
        expected = published[:written] + published[-8:]
        assert _rows(path) == tj_published(expected)


WRITER = """
import json, os, resource, signal, sys
sys.path.insert(0, {root!r})
from tests.test_journal import BOILERS, table, drive
from services.journal import Journal
from services.twin.publishing import to_event
from twin_core.twin import alarms as al
signal.signal(signal.SIGXFSZ, signal.SIG_IGN)  # a write past the limit fails with EFBIG
tab = table()
j = Journal({path!r}, retry_every_s=0.0, to_event=to_event)
bank, published = drive(j, tab, al.initial_bank(tab), 0, 10)
soft, hard = resource.getrlimit(resource.RLIMIT_FSIZE)
# no file may grow past its size now (the WAL's next frames, the database's pages)
resource.setrlimit(resource.RLIMIT_FSIZE, (os.path.getsize({path!r}), hard))
k = 10
while j.health().ok and k < 2000:
    bank, more = drive(j, tab, bank, k, k + 1)
    published += more
    k += 1
bank, more = drive(j, tab, bank, k, k + 20)
published += more
faulted = j.health()
resource.setrlimit(resource.RLIMIT_FSIZE, (soft, hard))
healed = j.flush()
j.close()
print(json.dumps(dict(published=published, faulted=faulted.__dict__, healed=healed.__dict__)))
"""


def test_a_file_size_limit_is_a_fault_the_journal_survives(tmp_path: Path) -> None:
    path = tmp_path / "j.sqlite"
    script = WRITER.format(root=str(ROOT), path=str(path))
    done = subprocess.run(
        [sys.executable, "-c", script], capture_output=True, text=True, timeout=120, check=False
    )
    assert done.returncode == 0, done.stderr
    out = json.loads(done.stdout)
    faulted, healed = out["faulted"], out["healed"]
    assert not faulted["ok"] and faulted["pending"] > 0, faulted
    assert "write failed" in faulted["last_error"]
    assert healed["ok"] and healed["written"] == len(out["published"]), healed
    assert _rows(path) == tj_published(out["published"])


def test_a_read_only_journal_is_written_once_it_is_writable_again() -> None:
    """Permissions bind root only through a user without privileges: the writer runs as
    nobody when the test runs as root."""
    with tempfile.TemporaryDirectory() as tmp:  # pytest's tmp_path is closed to nobody
        home = Path(tmp)
        script = READ_ONLY.format(root=str(ROOT), path=str(home / "j.sqlite"))
        if os.getuid() == 0:
            os.chown(home, 65534, 65534)
        done = subprocess.run(
            [sys.executable, "-c", script], capture_output=True, text=True, timeout=120, check=False
        )
        assert done.returncode == 0, done.stderr
        out = json.loads(done.stdout)
        faulted, healed = out["faulted"], out["healed"]
        assert not faulted["ok"] and faulted["pending"] == len(out["second"]) > 0, faulted
        assert "readonly" in faulted["last_error"], faulted
        assert healed["ok"] and healed["written"] == len(out["second"]), healed
        assert _rows(home / "j.sqlite") == tj_published(out["first"] + out["second"])


READ_ONLY = """
import glob, json, os, sys
sys.path.insert(0, {root!r})
from tests.test_journal import BOILERS, table, drive
from services.journal import Journal
from services.twin.publishing import to_event
from twin_core.twin import alarms as al
if os.getuid() == 0:
    os.setgid(65534)
    os.setuid(65534)
tab = table()
with Journal({path!r}, to_event=to_event) as j:
    bank, first = drive(j, tab, al.initial_bank(tab), 0, 20)
os.chmod({path!r}, 0o444)
# reads work: the restart restores its states
j = Journal({path!r}, retry_every_s=0.0, to_event=to_event)
bank = al.restore(tab, j.restored(BOILERS), 20.0)
bank, second = drive(j, tab, bank, 20, 40)
faulted = j.health()
for name in glob.glob({path!r} + "*"):  # SQLite gives its -shm the database's mode
    os.chmod(name, 0o644)
healed = j.flush()
j.close()
out = dict(first=first, second=second, faulted=faulted.__dict__, healed=healed.__dict__)
print(json.dumps(out))
"""


def _journal_at(path: Path, k1: int = 10) -> None:
    tab = tj.table()
    with Journal(path, to_event=to_event) as j:
        tj.drive(j, tab, al.initial_bank(tab), 0, k1)


def test_a_file_that_is_not_a_journal_is_refused_at_open_in_one_line(tmp_path: Path) -> None:
    def refused(path: Path, what: str, readonly: bool = False) -> None:
        before = path.read_bytes()
        with pytest.raises(JournalError) as info:
            Journal(path, readonly=readonly)
        text = str(info.value)
        assert "\n" not in text and str(path) in text and what in text, text
        assert path.read_bytes() == before, "a refused file was changed"

    empty = tmp_path / "empty.sqlite"
    empty.touch()
    for ro in (False, True):
        refused(empty, "an empty file, not a journal", ro)
    text = tmp_path / "notes.sqlite"
    text.write_text("minutes of the meeting\n" * 200)
    for ro in (False, True):
        refused(text, "not a usable SQLite database (no SQLite header)", ro)
    foreign = tmp_path / "foreign.sqlite"
    con = sqlite3.connect(foreign)
    con.execute("CREATE TABLE cargo (id INTEGER PRIMARY KEY, tonnes REAL)")
    con.execute("INSERT INTO cargo (tonnes) VALUES (12.5)")
    con.commit()
    con.close()
    for ro in (False, True):
        refused(foreign, "an SQLite database but not a journal", ro)
        refused(foreign, "cargo", ro)
    # damaged pages of a journal: SQLite's quick_check at open
    damaged = tmp_path / "damaged.sqlite"
    _journal_at(damaged, 60)
    data = bytearray(damaged.read_bytes())
    assert len(data) >= 3 * 4096
    data[4096 + 100 : 3 * 4096] = b"\xa5" * (2 * 4096 - 100)
    damaged.write_bytes(bytes(data))
    refused(damaged, "damaged.sqlite: ")
    with pytest.raises(JournalError, match=r"damaged|not a usable SQLite database"):
        Journal(damaged, to_event=to_event)
    # a header overwritten
    data[:16] = b"garbage garbage!"
    damaged.write_bytes(bytes(data))
    refused(damaged, "no SQLite header")


def test_a_missing_path_is_a_new_journal(tmp_path: Path) -> None:
    path = tmp_path / "new" / "j.sqlite"
    with Journal(path, to_event=to_event) as j:
        assert j.count() == 0 and j.health() == JournalHealth(True, 0, 0, 0, None, None)
    with Journal(path, to_event=to_event) as j:  # and, made, it opens again
        assert j.count() == 0


def test_what_record_returns_is_unchanged_while_writes_succeed(tmp_path: Path) -> None:
    tab = tj.table()
    with Journal(tmp_path / "j.sqlite", to_event=to_event) as j:
        _, trs = al.evaluate(tab, al.initial_bank(tab), tj.values(0), 0.0)
        assert trs
        events = j.record_all(tj.BOILERS, trs)
        assert events == [(tj.BOILERS[tr.boiler], to_event(tr)) for tr in trs]
        assert j.health().written == len(trs) and j.count() == len(trs)
    with pytest.raises(JournalError, match="closed"):
        j.record_all(tj.BOILERS, trs)


# -- no orphans -----------------------------------------------------------------------------


def _children(pid: int) -> set[int]:
    """The pids whose parent is ``pid`` (from /proc)."""
    out = set()
    for stat in Path("/proc").glob("[0-9]*/stat"):
        with contextlib.suppress(OSError, IndexError, ValueError):
            fields = stat.read_text().rsplit(")", 1)[1].split()
            if int(fields[1]) == pid:
                out.add(int(stat.parent.name))
    return out


def _running(pid: int) -> bool:
    """Whether ``pid`` is a live process (a zombie waiting to be reaped is not)."""
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except (OSError, IndexError):
        return False
    return state != "Z"


@pytest.mark.skipif(sys.platform != "linux", reason="reads /proc")
def test_killing_the_api_kills_its_workers_and_the_next_start_sweeps_its_work_dir(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setenv("TMPDIR", str(tmp_path))  # the API's temporary work directory
    stale = tmp_path / "boiler-twin-api-999999999-old"  # a pid that cannot run
    stale.mkdir()
    with ApiServer(key=KEY, max_run_wall_s=600, max_steps=2_000_000) as first:
        pid = first.proc.pid
        # a long run: 2 M steps of the bell_astrom model
        doc = scenario_doc("steam_valve_step", duration_s=20_000.0, dt_s=0.01, output_dt_s=10.0)
        r = first.client.post("/scenarios/runs", json=doc, headers=AUTH)
        assert r.status_code == 202, r.text
        run = r.json()["run_id"]
        deadline = time.monotonic() + 60
        while first.client.get(f"/scenarios/runs/{run}").json()["state"] != "running":
            assert time.monotonic() < deadline, "the run never started"
            time.sleep(0.1)
        workers = _children(pid)
        assert workers, "no worker process"
        work = list(tmp_path.glob(f"boiler-twin-api-{pid}-*"))
        assert len(work) == 1 and (work[0] / run).is_dir() is not None
        assert not stale.exists(), "the start did not sweep a dead server's directory"
        os.kill(pid, signal.SIGKILL)
        first.proc.wait(timeout=10)
        deadline = time.monotonic() + 5.0
        while any(_running(w) for w in workers) and time.monotonic() < deadline:
            time.sleep(0.05)
        left = [w for w in workers if _running(w)]
        assert not left, f"workers outlived the API: {left}"
        assert work[0].is_dir(), "nothing left to sweep: the test proves nothing"
    with ApiServer(key=KEY) as second:
        assert not work[0].exists(), "the next start did not sweep the dead API's directory"
        assert len(list(tmp_path.glob(f"boiler-twin-api-{second.proc.pid}-*"))) == 1
    assert not list(tmp_path.glob("boiler-twin-api-*")), "a clean stop leaves no directory"
