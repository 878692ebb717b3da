"""Snapshots of what the twin has learned, in its journal, and its resume at a restart.

The core gives the arrays (twin_core.twin.resume: ``learned_of``, ``to_arrays``,
``from_arrays``, ``fingerprint``); this shell stores them as one npz body in the
journal's ``snapshot`` row (services/journal/store.py) every ``snapshot_every_s`` of wall
time and at a clean stop, and at start arms the twin with the snapshot it finds:

- a journal with neither alarm states nor a snapshot: a first start, nothing to resume;
- a snapshot of this configuration (the fingerprint of the boilers' names, the model,
  its parameters and the alarm set): each boiler resumes from it at its first samples if
  they come from the same stream within ``resume_max_gap_s`` of sensor time, else starts
  afresh with a warm-up of ``restart_warmup_s`` (twin_core.twin.resume);
- none, or one refused (another configuration, another layout, an unreadable body): one
  log line saying why, and every boiler starts afresh with the warm-up.

A stream is known by its source's name (the aligner's codes are this process's own):
the body keeps the names of the codes it holds, and a restarted twin interns them again.
A snapshot that cannot be written (a full disk) is one log line, and the next one tries
again; the twin goes on.
"""

from __future__ import annotations

import io
import threading
import time
import zipfile
from collections.abc import Callable, Mapping, Sequence
from typing import TextIO

import numpy as np

from services.journal.store import Journal
from services.twin.report import log
from twin_core.twin import resume as rs
from twin_core.twin.fleet import FleetTwin

NAMES = "stream.source_names"
"""The body's array of source names, indexed by the codes of the ``source`` array."""


def encode(learned: rs.Learned, names: Mapping[int, str]) -> bytes:
    """The npz body of a snapshot: every array of ``learned``, and the source names of
    its codes (``names``: code → name, the intake's)."""
    arrays = rs.to_arrays(learned)
    top = int(max(names, default=0))
    arrays[NAMES] = np.array([names.get(k, "") for k in range(top + 1)], dtype=np.str_)
    buf = io.BytesIO()
    np.savez(buf, allow_pickle=False, **arrays)
    return buf.getvalue()


def decode(body: bytes, like: rs.Learned, source_code: Callable[[str], int]) -> rs.Learned:
    """The Learned of a body, its sources interned again by ``source_code`` (the
    restarted twin's aligner); SnapshotError with the reason if it cannot be."""
    try:
        with np.load(io.BytesIO(body), allow_pickle=False) as z:
            arrays = {k: z[k] for k in z.files}
    except (OSError, ValueError, zipfile.BadZipFile, EOFError) as exc:
        raise rs.SnapshotError(f"unreadable body ({exc})") from None
    names = arrays.pop(NAMES, None)
    source = arrays.get("source")
    if names is None or source is None or source.dtype.kind != "i":
        raise rs.SnapshotError("no stream sources in it")
    codes = np.array([source_code(str(n)) for n in names.tolist()] + [-1], dtype=np.int64)
    known = (source >= 0) & (source < len(names))
    arrays["source"] = np.where(known, codes[np.where(known, source, -1)], -1)
    return rs.from_arrays(arrays, like)


class Snapshots:
    """The twin's snapshots in its journal: ``arm`` once at start, then ``due`` and
    ``save`` from the loop (written on a thread of its own), ``close`` at the end."""

    def __init__(
        self,
        twin: FleetTwin,
        journal: Journal,
        names: Sequence[str],
        every_s: float,
        out: TextIO,
    ) -> None:
        self.twin, self.journal, self.every_s, self.out = twin, journal, every_s, out
        self.key = rs.fingerprint(twin.params, names)
        self.last = time.monotonic()
        self.failing: str | None = None
        self.saved = 0
        self._cv = threading.Condition()
        self._slot: tuple[rs.Learned, dict[int, str], float] | None = None
        self._stopping = False
        self._thread: threading.Thread | None = None

    def arm(self, restored: int, max_gap_s: float, warmup_s: float) -> None:
        """Arm the twin with the journal's snapshot if this is a restart (the journal
        held ``restored`` alarm states, or a snapshot); one log line saying how."""
        snap = self.journal.snapshot()
        if not restored and snap is None:
            return
        afresh = f"every boiler starts afresh, its detectors warming up for {warmup_s:g} s"
        learned = None
        if snap is None:
            log(f"restart without a snapshot in the journal: {afresh}", self.out)
        elif snap.fingerprint != self.key:
            why = "taken for another fleet (boilers, model, parameters or alarm set differ)"
            log(f"snapshot refused: {why}: {afresh}", self.out)
        else:
            try:
                learned = decode(snap.body, self.twin.learned(), self.twin.aligner.source_code)
            except rs.SnapshotError as exc:
                log(f"snapshot refused: {exc}: {afresh}", self.out)
        self.twin.arm(learned, max_gap_s, warmup_s)
        if learned is not None and snap is not None:
            age = max(0.0, time.time() - snap.wall_s)
            log(
                f"snapshot of sensor time {snap.t_s:.1f} s, taken {age:.0f} s ago: each "
                f"boiler resumes at its first samples on the same stream within "
                f"{max_gap_s:g} s of it, else starts afresh warming up for {warmup_s:g} s",
                self.out,
            )

    def due(self, now: float) -> bool:
        return now - self.last >= self.every_s

    def save(self, names: Mapping[int, str], t_s: float, now: float) -> None:
        """Take the twin's learned state as it is now (sensor time ``t_s``, wall clock
        ``now``, monotonic) for the writer thread, which encodes and writes it: at 1,000
        boilers a body of 1.4 MB, 50 ms to encode and 25-95 ms to write with a sync, too
        long for the loop. The state's arrays are never changed in place, so the thread
        reads them as they were; a newer snapshot replaces one not yet written."""
        self.last = now
        item = (self.twin.learned(), dict(names), t_s)
        with self._cv:
            self._slot = item
            self._cv.notify()
        if self._thread is None:
            self._thread = threading.Thread(target=self._run, name="snapshots", daemon=True)
            self._thread.start()

    def close(self, names: Mapping[int, str] | None = None, t_s: float = 0.0) -> None:
        """Stop the writer thread (what it holds is written first); with ``names``, a
        clean stop: the last snapshot, written now."""
        with self._cv:
            self._stopping = True
            self._cv.notify()
        if self._thread is not None:
            self._thread.join()
        if names is not None:
            self._write(self.twin.learned(), dict(names), t_s)

    def _run(self) -> None:
        while True:
            with self._cv:
                while self._slot is None and not self._stopping:
                    self._cv.wait()
                item, self._slot = self._slot, None
            if item is None:
                return
            self._write(*item)

    def _write(self, learned: rs.Learned, names: Mapping[int, str], t_s: float) -> None:
        """Encode and write; a failed write is logged once, and so is its recovery."""
        body = encode(learned, names)
        err = self.journal.save_snapshot(self.key, t_s if np.isfinite(t_s) else 0.0, body)
        if err is not None and self.failing is None:
            log(f"{err}; the twin goes on, the next snapshot tries again", self.out)
        elif err is None and self.failing is not None:
            log("snapshots written again", self.out)
        self.failing = err
        self.saved += err is None
