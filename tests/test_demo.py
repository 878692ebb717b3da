"""``boiler-twin demo``: the whole system from one command, stopping by itself."""

from __future__ import annotations

from pathlib import Path

import pytest

from services.journal.store import Journal
from tests.processes import BoilerTwin, free_port
from tests.test_live_recording import read_back


@pytest.mark.timeout(200)  # on a loaded machine the demo waits for its twin to catch up
def test_the_demo_runs_sensors_twin_and_api_and_writes_its_recording(tmp_path: Path) -> None:
    rrd = tmp_path / "demo.rrd"
    port = str(free_port())
    args = ("--boilers", "2", "--duration", "120", "--speed", "20", "--rrd", str(rrd))
    with BoilerTwin("demo", *args, "--port", port) as demo:
        demo.wait_for(f"REST API on http://127.0.0.1:{port}")
        assert demo.wait(150.0) == 0, demo.output()
    out = demo.output()
    assert "rejected payloads: {}" in out and f"recording: {rrd}" in out
    journal = Journal(rrd.parent / "journal.sqlite", readonly=True)
    raised = [(e.boiler, e.event.alarm) for e in journal.history(limit=1000)]
    assert ("aurora/b2", "STEAM_LEAK") in raised  # the leak injected halfway
    assert not [r for r in raised if r[0] == "aurora/b1"], raised  # no false alarm
    rows, timelines = read_back(rrd)
    assert "sensor_time" in timelines
    assert rows.get("/fleet/aurora/b2/twin/state/drum_level/mean", 0) > 10


def _demo(directory: Path, *args: str) -> str:
    """A short demo into ``directory`` (no API), run to its end; its output."""
    rrd = directory / "twin.rrd"
    base = ("--boilers", "2", "--speed", "20", "--no-api", "--rrd", str(rrd))
    with BoilerTwin("demo", *base, *args) as demo:
        assert demo.wait(150.0) == 0, demo.output()
    return demo.output()


@pytest.mark.timeout(300)
def test_a_second_demo_is_a_new_run_and_inherits_nothing_unless_it_resumes(
    tmp_path: Path,
) -> None:
    """The first demo's leak alarms; a demo with --resume continues that twin (its alarm
    restored); a third, by default, is a new twin: nothing restored, no alarm of the
    first two active, its sensor time apart from theirs by its run id."""
    journal = tmp_path / "journal.sqlite"
    first = _demo(tmp_path, "--duration", "100")  # the leak from 50 s, alarmed by ~75 s
    leak = [e for e in Journal(journal, readonly=True).active() if e.event.alarm == "STEAM_LEAK"]
    assert leak and "restored" not in first, first
    resumed = _demo(tmp_path, "--duration", "40", "--no-fault", "--resume")
    assert "restored" in resumed and "resumed the last twin" in resumed, resumed
    fresh = _demo(tmp_path, "--duration", "40", "--no-fault")
    assert "restored" not in fresh and "a new twin" in fresh, fresh
    rows = Journal(journal, readonly=True)
    runs = rows.runs()
    assert len(runs) == 3 and len({r.run_id for r in runs}) == 3
    assert [r.resumed_from for r in runs] == [None, runs[2].run_id, None]
    assert all(r.ended_at is not None and r.started_at < r.ended_at for r in runs)
    assert runs[0].run_id in fresh and runs[1].run_id in resumed
    assert leak[0].run_id == runs[2].run_id
    assert not [e for e in rows.active() if e.run_id != runs[0].run_id], rows.active()
    assert rows.history(run_id=runs[0].run_id, alarm="STEAM_LEAK", limit=100) == []
    # the first run's sensor time reaches past the last's: only the run id tells them apart
    spans = {
        r.run_id: [e.event.t_s for e in rows.history(run_id=r.run_id, limit=10_000)] for r in runs
    }
    assert max(spans[runs[2].run_id]) > 40.0
    rows.close()
