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


MISSED_EVERY_S = 10.0
"""Wall seconds between two warnings of samples missed, at most."""


class MissedWatch:
    """Warns, at most every ``every_s`` wall seconds, when boilers' samples went missing
    (sequence gaps the aligner counted since the last warning): what a link that drops
    data, or a twin so far behind that its transport dropped them, leaves. The estimate
    bridges a gap on the model alone; the store has a hole there."""

    def __init__(self, names: list[str], started: float, every_s: float = MISSED_EVERY_S):
        self.names, self.every_s = names, every_s
        self.seen = np.zeros(len(names), dtype=np.int64)
        self.last = started - every_s
        self.warnings: list[str] = []

    def check(self, missed: np.ndarray, now: float) -> str | None:
        """``missed`` (b,): each boiler's samples missed so far; the warning when due."""
        if now - self.last < self.every_s:
            return None
        new = np.asarray(missed, dtype=np.int64) - self.seen
        if not (new > 0).any():
            return None
        self.seen, self.last = np.asarray(missed, dtype=np.int64).copy(), now
        worst = np.argsort(-new)[:3]
        named = ", ".join(f"{self.names[i]} {int(new[i]):,}" for i in worst if new[i] > 0)
        line = (
            f"twin: warning: {int(new.sum()):,} samples missed (sequence gaps) since the "
            f"last look, {named}{' …' if (new > 0).sum() > 3 else ''}: a link that drops "
            "data or a twin too far behind its feed; the estimate bridges them on the model "
            "alone and the store has holes there"
        )
        self.warnings.append(line)
        return line
