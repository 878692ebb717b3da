"""How the twin's loop is woken and given way to: its doorbell (a sample on its key wakes
the idle loop; a silent bell moves) and the forecaster's pauses."""

from __future__ import annotations

import threading
import time
from collections.abc import Iterator

import numpy as np
import pytest
import zenoh

from services.bus import BoilerId, KeySpace
from services.bus.zenoh_config import embedded_config
from services.twin import pacing
from services.twin.pacing import BELL_PATIENCE, Doorbell
from services.twin.publishing import Publisher

A, B = "fleet/aurora/b1/sensors/batch", "fleet/aurora/b2/sensors/batch"


@pytest.fixture
def session() -> Iterator[zenoh.Session]:
    with zenoh.open(embedded_config(listen=["tcp/127.0.0.1:0"])) as s:
        yield s


def bells() -> list[threading.Thread]:
    return [t for t in threading.enumerate() if t.name == "doorbell"]


def drained(bell: Doorbell, key: str) -> None:
    """What the loop tells the bell of a drain that found a sample on ``key``."""
    bell.after([(key, b"{}", "application/json")])


def burst(bell: Doorbell, key: str) -> None:
    """A burst of samples on ``key``: one drain, then an empty one."""
    drained(bell, key)
    bell.after([])


def ring(bell: Doorbell, session: zenoh.Session, key: str) -> None:
    """A sample on ``key``, which the bell is on: it rings."""
    bell.rung.clear()
    session.put(key, b"{}")
    assert bell.rung.wait(5.0)


def test_a_sample_on_its_key_rings_the_bell_and_one_on_another_does_not(
    session: zenoh.Session,
) -> None:
    bell = Doorbell(session, A)
    try:
        session.put(B, b"{}")
        time.sleep(0.3)
        assert not bell.rung.is_set() and bell.rings == 0
        session.put(A, b"{}")
        assert bell.rung.wait(5.0)
        assert bell.rings == 1
    finally:
        bell.close()
    assert bells() == []


def test_a_bell_that_rings_stays_and_a_silent_one_moves_to_a_key_that_came(
    session: zenoh.Session, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr(pacing, "BELL_MOVE_S", 0.0)
    bell = Doorbell(session, A)
    try:
        for _ in range(2 * BELL_PATIENCE):  # rung by every burst: it stays
            ring(bell, session, A)
            burst(bell, A)
        assert (bell.key, bell.moves) == (A, 1)
        for _ in range(BELL_PATIENCE - 1):  # the samples now come on B only
            burst(bell, B)
        assert bell.key == A
        burst(bell, B)
        assert (bell.key, bell.moves) == (B, 2)
        assert len(bells()) == 1  # the old bell's thread ended with its subscriber
        ring(bell, session, B)
    finally:
        bell.close()
    assert bells() == []


def test_a_poll_in_the_middle_of_the_bells_scan_waits_for_it_and_one_of_another_does_not(
    session: zenoh.Session,
) -> None:
    """A scan of the bell's gateway begins with B and ends with the bell's key A; another
    gateway's begins with C."""
    c = "fleet/aurora/b3/sensors/batch"
    bell = Doorbell(session, A)
    try:
        drained(bell, B)
        assert not bell.due()  # it has never rung: nothing to wait for
        ring(bell, session, A)
        burst(bell, A)
        drained(bell, B)  # a poll in the middle of the next scan of the bell's gateway
        assert bell.due()
        ring(bell, session, A)  # the end of that scan
        assert not bell.due()
        burst(bell, A)
        drained(bell, c)  # another gateway's scan: the bell will not tell its end
        assert not bell.due()
        bell.after([])
        drained(bell, B)  # the bell's gateway again, after a burst that did not ring
        assert bell.due()
    finally:
        bell.close()


def test_a_silent_bell_moves_at_most_once_in_bell_move_s(
    session: zenoh.Session, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr(pacing, "BELL_MOVE_S", 3600.0)
    bell = Doorbell(session, A)
    try:
        for _ in range(3 * BELL_PATIENCE):
            burst(bell, B)
        assert (bell.key, bell.moves) == (A, 1)  # BELL_MOVE_S has not passed since it began
    finally:
        bell.close()


def test_the_forecaster_pauses_before_it_makes_each_document_and_sends_it(
    session: zenoh.Session,
) -> None:
    boilers = [BoilerId("aurora", f"b{i}") for i in (1, 2, 3)]
    pub = Publisher(session, KeySpace(), boilers)
    log: list[str] = []

    def docs() -> Iterator[bytes]:
        for i in range(3):
            log.append(f"made {i}")
            yield b"{}"

    try:
        pub.forecasts_out(np.array([2, 0, 1]), docs(), lambda: log.append("pause"))
    finally:
        pub.close()
    assert log == ["pause", "made 0", "pause", "made 1", "pause", "made 2"]
    assert pub.forecasts == 3 and all(d == b"{}" for d in pub.latest_forecast)


def test_the_forecasters_pauses_last_forecaster_yield_s_at_most_in_all_over_a_forecast() -> None:
    quiet = threading.Event()  # the loop busy all along
    pause = pacing.Yield(quiet)
    t0 = time.monotonic()
    for _ in range(20):
        pause()
    waited = time.monotonic() - t0
    assert pacing.FORECASTER_YIELD_S <= waited < pacing.FORECASTER_YIELD_S + 1.0
    quiet.set()
    t0 = time.monotonic()
    pacing.Yield(quiet)()  # the loop resting: no wait
    assert time.monotonic() - t0 < pacing.FORECASTER_YIELD_S
