"""The snapshot in the journal (services/journal/store.py) and its body
(services/twin/snapshots.py): written, replaced, read back, refused when foreign, and a
full disk costs a snapshot, never the twin."""

from __future__ import annotations

import io
from pathlib import Path

import numpy as np
import pytest

from services.journal.store import Journal
from services.twin.publishing import to_event
from services.twin.snapshots import NAMES, Snapshots, decode, encode
from tests.test_failsafe_io import fill, small_disk
from twin_core.model.rating import SIGNALS
from twin_core.twin import resume as rs
from twin_core.twin.fleet import FleetTwin, TwinConfig


def _fed_twin(n: int = 2) -> FleetTwin:
    twin = FleetTwin(n, TwinConfig(lateness_s=0.0))
    src = twin.aligner.source_code("gw@ship")
    values = np.array([16.0, 0.0, 0.0, 50.0, 50.0, 50.0, 10.0])
    k = len(SIGNALS)
    for step in range(20):
        t = 0.1 * step
        b, j = np.repeat(np.arange(n), k), np.tile(np.arange(k), n)
        q = np.full(len(b), step)
        twin.offer_many(b, j, np.full(len(b), t), q, values[j], np.full(len(b), src), 9)
        twin.advance()
    return twin


def test_a_snapshot_is_one_row_replaced_and_read_back(tmp_path: Path) -> None:
    j = Journal(tmp_path / "j.sqlite", to_event=to_event)
    assert j.snapshot() is None
    assert j.save_snapshot("abc", 12.5, b"one") is None
    assert j.save_snapshot("abc", 13.5, b"two") is None
    got = j.snapshot()
    assert got is not None and (got.fingerprint, got.t_s, got.body) == ("abc", 13.5, b"two")
    j.close()
    again = Journal(tmp_path / "j.sqlite", readonly=True)
    assert again.snapshot() == got
    assert "read-only" in str(again.save_snapshot("abc", 1.0, b"x"))
    again.close()


def test_a_body_keeps_its_sources_by_name_and_a_new_twin_interns_them() -> None:
    twin = _fed_twin()
    body = encode(twin.learned(), {0: "", 1: "gw@ship"})
    fresh = FleetTwin(2, TwinConfig(lateness_s=0.0))
    fresh.aligner.source_code("another")  # codes differ in the restarted process
    learned = decode(body, fresh.learned(), fresh.aligner.source_code)
    assert learned.source.tolist() == [fresh.aligner.source_code("gw@ship")] * 2
    assert learned.epoch.tolist() == [9, 9]
    with pytest.raises(rs.SnapshotError, match="unreadable body"):
        decode(b"not an npz", fresh.learned(), fresh.aligner.source_code)
    buf = io.BytesIO()
    np.savez(buf, **{k: v for k, v in rs.to_arrays(twin.learned()).items()})
    with pytest.raises(rs.SnapshotError, match="no stream sources"):
        decode(buf.getvalue(), fresh.learned(), fresh.aligner.source_code)
    assert NAMES not in rs.to_arrays(learned)


def test_a_restart_resumes_from_the_journal_or_says_why_not(tmp_path: Path) -> None:
    out = io.StringIO()
    twin = _fed_twin()
    j = Journal(tmp_path / "j.sqlite", to_event=to_event)
    snaps = Snapshots(twin, j, ["v/b1", "v/b2"], 5.0, out)
    snaps.arm(0, 600.0, 60.0)  # a new journal: nothing to resume, nothing said
    assert out.getvalue() == "" and not twin.restart.waiting.any()
    snaps.save({0: "", 1: "gw@ship"}, 1.9, 0.0)
    snaps.close()
    assert snaps.saved == 1 and j.snapshot() is not None
    again = FleetTwin(2, TwinConfig(lateness_s=0.0))
    Snapshots(again, j, ["v/b1", "v/b2"], 5.0, out).arm(0, 600.0, 60.0)
    assert "snapshot of sensor time 1.9 s" in out.getvalue()
    assert again.restart.learned is not None and again.restart.waiting.all()
    other = FleetTwin(2, TwinConfig(lateness_s=0.0))
    Snapshots(other, j, ["v/b1", "v/b9"], 5.0, out).arm(0, 600.0, 60.0)
    assert "snapshot refused: taken for another fleet" in out.getvalue()
    assert other.restart.learned is None and other.restart.waiting.all()
    j.close()


def test_a_full_disk_costs_a_snapshot_and_the_next_one_is_written(tmp_path: Path) -> None:
    with small_disk(tmp_path / "disk") as disk:
        j = Journal(disk / "j.sqlite", to_event=to_event)
        assert j.save_snapshot("abc", 1.0, b"small") is None
        filler = fill(disk)
        err = j.save_snapshot("abc", 2.0, b"x" * 1_000_000)
        assert err is not None and "snapshot not written" in err, err
        got = j.snapshot()
        assert got is not None and got.body == b"small"  # the older one kept
        filler.unlink()
        assert j.save_snapshot("abc", 3.0, b"y" * 1_000_000) is None
        got = j.snapshot()
        assert got is not None and got.t_s == 3.0
        j.close()
