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
