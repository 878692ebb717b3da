"""``boiler-twin recorder``: a fleet's states, forecasts and alarm events, kept on disk where
the recorder runs (ashore, most often), with nothing lost over a link that fails.

The recorder subscribes with zenoh's recovering subscribers (services.bus.durable) to the
twins' states, forecasts and alarm events of every vessel (or one): after a cut of the
ship-to-shore link it receives, once the link heals, what was published meanwhile, in each
publisher's order and once, from the publishers' caches; what a cache no longer held is
counted as missed (never silent). It follows the twins' liveliness tokens too: a vessel
whose twins all vanished is out of contact.

The record, one directory (``--out``):

- ``{vessel}/{kind}.ndjson`` for kind ``states``, ``forecasts``, ``alarms``: one line per
  message in the order received, ``{"key": …, "received_unix_s": …, "doc": …}``, where
  ``doc`` is the message as the twin published it (the bus schemas, docs/zenoh.md);
- ``contact.ndjson``: ``{"vessel", "boiler", "alive", "at_unix_s"}`` at each change of a
  twin's liveliness token;
- with ``--store DIR``, the same states, forecasts and alarm events in a voyage store
  too (services/store/bus.py, docs/store.md): the fleet's store, ashore.

A message that is not JSON, or not ``application/json``, is counted by its reason and not
written; so is a publisher's message that came twice (by its source's sequence number:
a history query can race the live message when a publisher is found). Lines wait in
memory while the disk refuses them (full, read-only) and are written when it takes them
again; past ``max_buffered`` the oldest are dropped, counted.
"""

from __future__ import annotations

import json
import sys
import threading
import time
from collections import Counter, deque
from collections.abc import Callable
from contextlib import ExitStack, suppress
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, TextIO, cast

import orjson
import zenoh

from services.bus.codec import DecodeError
from services.bus.durable import declare_recovering_subscriber
from services.bus.keys import KeyExprError, KeySpace
from services.bus.zenoh_config import check_encoding
from services.recorder.settings import Kind, RecorderSettings
from services.sensors.service import stop_on_signals
from services.store.bus import BusStore
from services.store.writer import RunInfo, new_run_id

__all__ = ["Recorder", "Summary", "main", "print_summary"]


def log(message: str, out: TextIO = sys.stderr) -> None:
    print(f"recorder: {message}", file=out, flush=True)


@dataclass
class Summary:
    """What a run kept and what it could not, printed at the end."""

    stopped_by: str = "stop"
    wall_s: float = 0.0
    received: dict[str, int] = field(default_factory=dict)  # per kind
    rejected: dict[str, int] = field(default_factory=dict)  # per reason
    missed: dict[str, int] = field(default_factory=dict)  # per kind: gone from a cache
    written: int = 0  # lines on disk
    write_errors: int = 0
    dropped: int = 0  # lines that overflowed the buffer while the disk refused them
    contact_changes: int = 0
    problems: list[str] = field(default_factory=list)

    def to_text(self) -> str:
        kinds = ", ".join(f"{k} {n}" for k, n in sorted(self.received.items())) or "nothing"
        lines = [
            f"recorder: stopped by {self.stopped_by} after {self.wall_s:.1f} s: received "
            f"{kinds}; {self.written} lines written, missed {self.missed or 'nothing'}, "
            f"{self.contact_changes} contact changes",
        ]
        if self.rejected:
            lines.append(f"  rejected {sum(self.rejected.values())}: {self.rejected}")
        if self.write_errors or self.dropped:
            lines.append(f"  disk: {self.write_errors} failed writes, {self.dropped} lines dropped")
        lines += [f"  problem: {p}" for p in self.problems]
        return "\n".join(lines)


def print_summary(summary: Summary, *, as_json: bool = False, out: TextIO = sys.stdout) -> None:
    print(json.dumps(asdict(summary)) if as_json else summary.to_text(), file=out, flush=True)


class _Window:
    """The last ``size`` sequence numbers seen of one publisher."""

    def __init__(self, size: int = 4096) -> None:
        self._order: deque[int] = deque()
        self._set: set[int] = set()
        self._size = size

    def add(self, sn: int) -> bool:
        """False if ``sn`` was seen already; else remember it."""
        if sn in self._set:
            return False
        self._set.add(sn)
        self._order.append(sn)
        if len(self._order) > self._size:
            self._set.discard(self._order.popleft())
        return True


class Recorder:
    """The subscribers, the lines waiting for the disk, and the writer that takes them."""

    def __init__(self, settings: RecorderSettings, out: TextIO = sys.stderr) -> None:
        self.settings, self.out = settings, out
        self.keys = KeySpace(settings.prefix)
        self.summary = Summary()
        self._lock = threading.Lock()
        self._lines: deque[tuple[Path, bytes]] = deque()
        self._received: Counter[str] = Counter()
        self._rejected: Counter[str] = Counter()
        self._missed: Counter[str] = Counter()
        self._files: dict[Path, Any] = {}
        self._seen: dict[str, _Window] = {}
        self.store = (
            None
            if settings.store is None
            else BusStore(
                settings.store,
                RunInfo(
                    run=new_run_id(), role="recorder", settings=settings.model_dump(mode="json")
                ),
            )
        )

    # -- on zenoh's threads -------------------------------------------------------------

    def _once(self, sample: zenoh.Sample) -> bool:
        """Whether this sample is new: a publisher's sample that came twice (a history
        query racing the live sample when a publisher is found) is counted, not kept."""
        info = sample.source_info
        if info is None:
            return True
        with self._lock:
            seen = self._seen.setdefault(str(info.source_id), _Window())
            return seen.add(int(info.source_sn))

    def _take(self, kind: Kind, sample: zenoh.Sample) -> None:
        if not self._once(sample):
            self._reject("duplicate")
            return
        key = str(sample.key_expr)
        try:
            parsed = self.keys.parse(key)
            check_encoding(sample.encoding)
            payload = sample.payload.to_bytes()
            doc = orjson.loads(payload)  # a document, or counted
        except KeyExprError:
            self._reject("bad_key")
            return
        except DecodeError as exc:
            self._reject(exc.reason.value)
            return
        except orjson.JSONDecodeError:
            self._reject("not_json")
            return
        now = time.time()
        head = orjson.dumps({"key": key, "received_unix_s": round(now, 6)})
        line = head[:-1] + b',"doc":' + payload + b"}\n"
        self._push(self.settings.out / parsed.vessel / f"{kind}.ndjson", line, kind)
        if self.store is not None:
            self.store.take(kind, parsed.vessel, parsed.boiler, doc, now)

    def _taker(self, kind: Kind) -> Callable[[zenoh.Sample], None]:
        return lambda sample: self._take(kind, sample)

    def _contact(self, sample: zenoh.Sample) -> None:
        try:
            parsed = self.keys.parse(str(sample.key_expr))
        except KeyExprError:
            self._reject("bad_key")
            return
        doc = {
            "vessel": parsed.vessel,
            "boiler": parsed.boiler,
            "alive": sample.kind == zenoh.SampleKind.PUT,
            "at_unix_s": round(time.time(), 6),
        }
        self._push(self.settings.out / "contact.ndjson", orjson.dumps(doc) + b"\n", "contact")

    def _misser(self, kind: Kind) -> Callable[[str, int], None]:
        def missed(source: str, n: int) -> None:
            with self._lock:
                self._missed[kind] += n

        return missed

    def _reject(self, reason: str) -> None:
        with self._lock:
            self._rejected[reason] += 1

    def _push(self, path: Path, line: bytes, kind: str) -> None:
        with self._lock:
            self._received[kind] += 1
            self._lines.append((path, line))
            over = len(self._lines) - self.settings.max_buffered
            for _ in range(max(over, 0)):
                self._lines.popleft()
                self.summary.dropped += 1

    # -- the writer ---------------------------------------------------------------------

    def flush(self) -> None:
        """Write every waiting line; on a refusal keep them (and the rest) for the next."""
        if self.store is not None:
            self.store.flush()
        with self._lock:
            batch = list(self._lines)
        if not batch:
            return
        done = 0
        try:
            for path, line in batch:
                self._file(path).write(line)
                done += 1
            for f in self._files.values():
                f.flush()
        except OSError as exc:
            self.summary.write_errors += 1
            if self.summary.write_errors == 1 or self.summary.write_errors % 100 == 0:
                log(f"cannot write the record ({exc}); lines wait in memory", self.out)
            self._close_files()  # a half-written buffer is rewritten whole from the lines
            done = 0
        with self._lock:
            for _ in range(min(done, len(self._lines))):
                self._lines.popleft()
            self.summary.written += done

    def _file(self, path: Path) -> Any:
        f = self._files.get(path)
        if f is None:
            path.parent.mkdir(parents=True, exist_ok=True)
            f = self._files[path] = path.open("ab")
        return f

    def _close_files(self) -> None:
        for f in self._files.values():
            with suppress(OSError):
                f.close()
        self._files.clear()

    # -- the run ------------------------------------------------------------------------

    def declare(self, session: zenoh.Session, entities: ExitStack) -> None:
        s, keys = self.settings, self.keys
        selectors = {
            "states": keys.states(vessel=s.vessel),
            "forecasts": keys.forecasts(vessel=s.vessel),
            "alarms": keys.alarms(vessel=s.vessel),
        }
        for kind in s.kinds:
            sub = declare_recovering_subscriber(
                session,
                selectors[kind],
                self._taker(cast(Kind, kind)),
                on_miss=self._misser(cast(Kind, kind)),
            )
            entities.callback(sub.undeclare)
        token_sub = session.liveliness().declare_subscriber(
            keys.alives(vessel=s.vessel), self._contact, history=True
        )
        entities.callback(token_sub.undeclare)

    def run(self, config: zenoh.Config, stop: threading.Event, ready: Any = None) -> Summary:
        s = self.settings
        started = last_status = time.monotonic()
        caught: list[str] = []
        with zenoh.open(config) as session, ExitStack() as entities, stop_on_signals(stop, caught):
            self.declare(session, entities)
            what = ", ".join(s.kinds)
            msg = f"ready: recording {what} of {s.vessel or 'every vessel'} into {s.out}"
            log(msg, self.out)
            if ready is not None:
                ready(msg)
            while not stop.wait(s.flush_every_s):
                self.flush()
                now = time.monotonic()
                if s.duration_s is not None and now - started >= s.duration_s:
                    self.summary.stopped_by = "duration"
                    break
                if s.status_every_s and now - last_status >= s.status_every_s:
                    last_status = now
                    log(self._status(), self.out)
        self.flush()
        self._close_files()
        if self.store is not None:
            self.summary.problems += self.store.close()
        if caught:
            self.summary.stopped_by = caught[0]
        return self._summarize(started)

    def _status(self) -> str:
        with self._lock:
            got = dict(self._received)
            waiting, missed = len(self._lines), dict(self._missed)
        return f"received {got}, {waiting} lines waiting, {missed} missed"

    def _summarize(self, started: float) -> Summary:
        with self._lock:
            self.summary.received = dict(self._received)
            self.summary.rejected = dict(self._rejected)
            self.summary.missed = dict(self._missed)
            self.summary.contact_changes = self._received.get("contact", 0)
            waiting = len(self._lines)
        if waiting:
            self.summary.problems.append(f"{waiting} lines could not be written at the end")
        self.summary.wall_s = time.monotonic() - started
        return self.summary


def main(
    config: zenoh.Config,
    settings: RecorderSettings,
    *,
    stop: threading.Event | None = None,
    ready: Any = None,
    out: TextIO = sys.stderr,
) -> Summary:
    """Record until stopped (SIGINT/SIGTERM, ``stop``, or ``duration_s``)."""
    return Recorder(settings, out).run(config, stop or threading.Event(), ready)
