"""How the twin's loop is paced: the doorbell that wakes it when samples come, the
backoff of its polls while nothing comes, and the forecaster's thread, which gives way
to the loop."""

from __future__ import annotations

import threading
import time
from collections.abc import Callable, Sequence
from typing import Any, TextIO

import numpy as np
import zenoh

from services.twin.report import log

IDLE_POLL_S = (0.0002, 0.004)
"""Bounds on the loop's sleep when nothing has arrived: it starts at the first and doubles
while idle up to a cap, between the first and the second, at which polling every FIFO
costs POLL_SHARE of a core (the cap bounds the latency a sample waits to be seen)."""
POLL_SHARE = 0.02
TOP_UPS = 2
"""Drains after the first that join its round when samples keep coming."""
FORECASTER_YIELD_S = 0.2
"""How long the forecaster waits at most in all, over one forecast's documents, for the
loop to have sent its states (a bound, so that forecasts still go out while the loop
never rests)."""

BELL_PATIENCE = 10
"""Bursts of samples that may come without the doorbell ringing before it moves."""
BELL_MOVE_S = 1.0
"""Wall time the doorbell stays on a key at least, between moves."""
BELL_GATHER_S = 0.002
"""How long a round waits at most for a bell that rang in the last burst, when a poll
found a scan before its bell rang (the rest of the scan is on its way)."""


class Doorbell:
    """Wakes the idle loop when a sample comes on one chosen key, instead of at its next
    poll (which can be IDLE_POLL_S[1] away, half of it on average).

    A second subscriber on one of the fleet's keys, with a ring of one sample (only the
    bell: the samples themselves still come through the FIFOs, in order), and a thread
    blocked in zenoh's receive, without the GIL, that counts the rings and sets an Event
    the loop sleeps on. The bell starts on the key a gateway publishing in the fleet's
    order sends last, so that a woken drain finds the scan whole; if it has not rung over
    BELL_PATIENCE bursts of samples (that boiler gone quiet, or its samples on other
    keys), it moves to a key of the latest burst, at most once in BELL_MOVE_S.

    A poll that finds a scan before its bell rang (``due``) waits for the bell, up to
    BELL_GATHER_S, so that the scan makes one round, not two: only a burst that begins as
    bursts that rang it began (the same first key in the drain's FIFO order), so that
    with several gateways out of phase, the scans of those the bell is not on do not
    wait for it; they are seen at the loop's polls, as without a bell.
    """

    def __init__(self, session: zenoh.Session, key: str) -> None:
        self._session = session
        self.rung = threading.Event()
        self.key = ""
        self.moves = self.rings = 0  # rings: written by the bell's thread only
        self._sub: Any = None
        self._thread: threading.Thread | None = None
        self._moved = -np.inf
        self._silent = 0  # bursts the bell has not rung in
        self._burst = False
        self._rings0 = 0  # rings when the last burst ended: more since, it rang in this one
        self._first = self._last = ""  # the burst's first and last keys, in FIFO order
        self._ringing: set[str] = set()  # the first keys of bursts that rang it
        self._move(key)

    def _move(self, key: str) -> None:
        self.close()
        self.key, self._moved, self._silent = key, time.monotonic(), 0
        self._ringing.clear()
        self._sub = self._session.declare_subscriber(key, zenoh.handlers.RingChannel(1))
        handler = self._sub.handler  # received on (not the subscriber, which closes it)
        self._thread = threading.Thread(
            target=self._ring, args=(handler,), name="doorbell", daemon=True
        )
        self._thread.start()
        self.moves += 1

    def _ring(self, handler: Any) -> None:
        while True:
            try:
                handler.recv()
            except zenoh.ZError:  # undeclared: the channel is closed
                return
            self.rings += 1
            self.rung.set()

    def wait(self, timeout_s: float) -> None:
        """Sleep until the bell rings or ``timeout_s`` has passed."""
        self.rung.wait(timeout_s)

    def due(self) -> bool:
        """Whether the burst being drained has not rung the bell yet and began as bursts
        that rang it: a poll came in the middle of the bell's scan, whose end the bell
        will tell."""
        return self._burst and self.rings == self._rings0 and self._first in self._ringing

    def after(self, items: Sequence[tuple[str, bytes, str]]) -> None:
        """Learn from a drain of the loop (empty: the burst before it is over)."""
        if items:
            if not self._burst:
                self._burst, self._first = True, items[0][0]
            self._last = items[-1][0]
            return
        if not self._burst:
            return
        rings = self.rings
        if rings > self._rings0:
            if len(self._ringing) >= 64:  # bounded; it learns them again
                self._ringing.clear()
            self._ringing.add(self._first)
            self._silent = 0
        else:
            self._silent += 1
        self._burst, self._rings0 = False, rings
        if self._silent >= BELL_PATIENCE and time.monotonic() - self._moved >= BELL_MOVE_S:
            self._move(self._last)

    def close(self) -> None:
        if self._sub is not None:
            self._sub.undeclare()
            self._sub = None
        if self._thread is not None:
            self._thread.join(1.0)
            self._thread = None


class Backoff:
    """The loop's sleep while polls find nothing: IDLE_POLL_S[0] after a poll that found
    samples, doubling while idle up to the cap where polling costs POLL_SHARE of a core."""

    def __init__(self) -> None:
        self.idle_s = IDLE_POLL_S[0]
        self.poll_s = 0.0  # what an empty poll costs, smoothed

    def busy(self) -> None:
        """A poll found samples: the next sleep is the shortest again."""
        self.idle_s = IDLE_POLL_S[0]

    def rest(self, bell: Doorbell, cost_s: float) -> None:
        """After an empty poll that cost ``cost_s``: sleep until the bell or the timeout."""
        self.poll_s = cost_s if self.poll_s == 0.0 else 0.9 * self.poll_s + 0.1 * cost_s
        bell.wait(self.idle_s)
        cap = min(max(self.poll_s / POLL_SHARE, IDLE_POLL_S[0]), IDLE_POLL_S[1])
        self.idle_s = min(2 * self.idle_s, cap)


class Yield:
    """The forecaster's pause: waits until ``quiet`` is set, FORECASTER_YIELD_S at most in
    all over one forecast's documents (so that they still go out while the loop never
    rests)."""

    def __init__(self, quiet: threading.Event) -> None:
        self.quiet, self.left = quiet, FORECASTER_YIELD_S

    def __call__(self) -> None:
        if self.left <= 0.0 or self.quiet.is_set():
            return
        t0 = time.monotonic()
        self.quiet.wait(self.left)
        self.left -= time.monotonic() - t0


class Forecaster:
    """Publishes the fleet's forecasts on a thread of its own, so that the loop keeps
    taking samples in while a forecast is computed (the core's forecast only reads the
    filter state, an immutable value the loop replaces). A request while one is running
    is dropped: the next cadence takes the newest estimate anyway."""

    def __init__(self, work: Callable[[], None], out: TextIO) -> None:
        self._work, self._out = work, out
        self._wake = threading.Event()
        self._stop = threading.Event()
        self._busy = threading.Lock()
        self.errors = 0
        self._thread = threading.Thread(target=self._run, name="forecaster", daemon=True)
        self._thread.start()

    def request(self) -> None:
        if not self._busy.locked():
            self._wake.set()

    def _run(self) -> None:
        while not self._stop.is_set():
            if not self._wake.wait(0.1):
                continue
            self._wake.clear()
            with self._busy:
                try:
                    self._work()
                except Exception as err:  # reported and counted; the twin goes on
                    self.errors += 1
                    log(f"forecast failed: {err!r}", self._out)

    def close(self) -> None:
        self._stop.set()
        self._thread.join(10.0)
