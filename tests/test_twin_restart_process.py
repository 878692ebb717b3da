"""The twin killed (kill -9) during an active fault and started again on the same
journal, as processes over real zenoh: it resumes from its snapshot, raises no new alarm,
and the fault's alarm stays active."""

from __future__ import annotations

import time
from pathlib import Path

import pytest

from services.journal.store import Journal
from tests.processes import BoilerTwin, free_port
from tests.test_twin_service import wait_until

ACTIVE = ("unack", "acked")


def _twin(ep: str, journal: Path) -> BoilerTwin:
    return BoilerTwin(
        "twin", "--boilers", "2", "--connect", ep, "--status-every", "5",
        "--journal", str(journal), "--snapshot-every", "0.5",
    )  # fmt: skip


def _bias_active(journal: Path) -> bool:
    if not journal.exists():
        return False
    rows = Journal(journal, readonly=True)
    try:
        return any(e.event.alarm == "LT_A_BIAS" for e in rows.active("aurora/b1"))
    finally:
        rows.close()


@pytest.mark.slow
@pytest.mark.timeout(400)
def test_a_twin_killed_during_a_fault_resumes_without_new_alarms(tmp_path: Path) -> None:
    ep = f"tcp/127.0.0.1:{free_port()}"
    journal = tmp_path / "journal.sqlite"
    # the gateway listens, so that each twin connects to it whenever it starts
    with BoilerTwin(
        "sensors", "--boilers", "2", "--listen", ep, "--speed", "5", "--status-every", "0"
    ) as sensors:
        sensors.wait_for("sensors: ready")
        first = _twin(ep, journal)
        try:
            first.wait_for("twin: ready", 120.0)
            time.sleep(6.0)  # 30 s of healthy samples: the detectors' history
            with BoilerTwin(
                "inject", "--connect", ep, "bias:level_a,magnitude=-60,boiler=b1"
            ) as inject:
                assert inject.wait(60.0) == 0, inject.output()
            assert wait_until(lambda: _bias_active(journal), 90.0), first.output()
            time.sleep(2.0)  # a few snapshots with the fault known
            first.proc.kill()
            first.wait(10.0)
        finally:
            first.kill()
        rows = Journal(journal, readonly=True)
        before = rows.count()
        rows.close()
        time.sleep(1.0)  # the twin down: samples lost
        with _twin(ep, journal) as again:
            again.wait_for("twin: ready", 120.0)
            assert "restored" in again.output() and "snapshot of sensor time" in again.output()
            again.wait_for("restart: 2 boilers resumed, 0 afresh", 30.0)
            time.sleep(15.0)  # 75 s of sensor time after the restart
            assert again.stop() == 0, again.output()
            log = again.output()
    rows = Journal(journal, readonly=True)
    after = [e for e in reversed(rows.history(limit=10_000)) if e.seq > before]
    raised = [
        (e.boiler, e.event.alarm, e.event.t_s, e.event.value)
        for e in after
        if e.event.state == "unack" and e.event.previous != "unack"
    ]
    assert raised == [], log
    assert {e.event.alarm for e in rows.active("aurora/b1")} >= {"LT_A_BIAS"}
    assert rows.snapshot() is not None
    rows.close()
