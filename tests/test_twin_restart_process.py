"""The twin killed (kill -9) during an active fault (a level transmitter biased) and
started again on the same journal, as processes over real zenoh: it resumes from its
snapshot, raises no new alarm, and the fault's alarm stays active."""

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


LEVEL_FAULTS = frozenset({"LT_A_BIAS", "LT_B_BIAS", "LT_DISAGREE"})
"""What the twin may name a level transmitter's bias by (a twin that starts under load
after the bias began cannot tell which one jumped)."""


def _level_fault(journal: Path) -> set[str]:
    """The level-fault alarms of b1 active in the journal."""
    if not journal.exists():
        return set()
    rows = Journal(journal, readonly=True)
    try:
        return {e.event.alarm for e in rows.active("aurora/b1")} & LEVEL_FAULTS
    finally:
        rows.close()


@pytest.mark.slow
@pytest.mark.timeout(600)
def test_a_twin_killed_during_a_fault_resumes_without_new_alarms(tmp_path: Path) -> None:
    ep = f"tcp/127.0.0.1:{free_port()}"
    journal = tmp_path / "journal.sqlite"
    # the gateway listens, so that each twin connects to it whenever it starts
    with BoilerTwin(
        "sensors", "--boilers", "2", "--listen", ep, "--speed", "1", "--status-every", "0"
    ) as sensors:
        sensors.wait_for("sensors: ready")
        first = _twin(ep, journal)
        try:
            first.wait_for("twin: ready", 120.0)
            time.sleep(30.0)  # healthy samples: the detectors' history
            with BoilerTwin(
                "inject", "--connect", ep, "bias:level_a,magnitude=-60,boiler=b1"
            ) as inject:
                assert inject.wait(60.0) == 0, inject.output()
            assert wait_until(lambda: bool(_level_fault(journal)), 90.0), first.output()
            fault = _level_fault(journal)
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
            again.wait_for("restart: 2 boilers resumed, 0 afresh", 60.0)
            time.sleep(30.0)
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
    assert rows.snapshot() is not None
    rows.close()
    assert _level_fault(journal) >= fault
