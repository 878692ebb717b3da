"""The feed watchdog: whether each boiler's gateway is still heard, in wall-clock time.

Sensor time stops with the sensors, so a dead gateway cannot be told from the samples:
the twin's core would go on saying ``ok`` about a frozen estimate. This watch keeps, per
boiler, the monotonic wall time of its last accepted sample and whether the gateway's
liveliness token (``{prefix}/{vessel}/{boiler}/sensor/alive``) is up, and gives the
core (``FleetTwin.watch``) the seconds each boiler has been silent: ``inf`` once a token
seen before is gone (the gateway died or left), else the time since the last sample (a
gateway that is up but sends nothing, or a link that drops data). A token gone counts
only once the twin has taken in nothing of that boiler for ``TOKEN_GRACE_S``: what a
gateway sent before it left, still queued for a twin that runs behind, is still heard.
A boiler never heard from counts from the twin's start plus ``grace_s`` (sensors that
start after the twin).
"""

from __future__ import annotations

import threading
from typing import Any

import numpy as np
import zenoh

from services.bus import BoilerId, KeySpace
from twin_core.model.terms import FloatArray
from twin_core.twin.stream import CODES, REJECTED

TOKEN_GRACE_S = 0.5
"""Wall seconds without a sample after which a vanished token means a lost feed."""

_USABLE = np.array([c not in REJECTED for c in CODES])
"""Verdict codes of samples that count as the gateway heard (not rejected)."""


class FeedWatch:
    """Per boiler: the last accepted sample's wall time and the gateway's token."""

    def __init__(self, boilers: list[BoilerId], started: float, grace_s: float) -> None:
        self.index = {str(b): i for i, b in enumerate(boilers)}
        n = len(boilers)
        self.last_heard = np.full(n, started + grace_s)
        self.token_seen = np.zeros(n, dtype=bool)
        self.token_up = np.zeros(n, dtype=bool)
        self._lock = threading.Lock()  # tokens change on zenoh's threads
        self._sub: Any = None

    def declare(self, session: zenoh.Session, keys: KeySpace, vessel: str) -> None:
        """Follow the gateways' tokens of ``vessel`` (those up now included)."""
        selector = keys.sensor_alives(vessel=vessel)
        head = len(keys.prefix) + 1
        suffix = "/sensor/alive"

        def changed(sample: zenoh.Sample) -> None:
            key = str(sample.key_expr)
            i = self.index.get(key[head : -len(suffix)]) if key.endswith(suffix) else None
            if i is None:
                return
            with self._lock:
                up = sample.kind == zenoh.SampleKind.PUT
                self.token_up[i] = up
                self.token_seen[i] |= up

        self._sub = session.liveliness().declare_subscriber(selector, changed, history=True)

    def heard(self, boilers: np.ndarray, codes: np.ndarray, now: float) -> None:
        """The boilers of samples just offered, with their verdict codes, at ``now``."""
        ok = _USABLE[codes]
        if ok.any():
            self.last_heard[boilers[ok]] = now

    def silent_s(self, now: float) -> FloatArray:
        """(b,) seconds each boiler's gateway has been silent (inf: its token is gone)."""
        silent: FloatArray = np.maximum(now - self.last_heard, 0.0)
        with self._lock:
            gone = self.token_seen & ~self.token_up & (silent > TOKEN_GRACE_S)
        return np.where(gone, np.inf, silent)

    def close(self) -> None:
        if self._sub is not None:
            self._sub.undeclare()
            self._sub = None
