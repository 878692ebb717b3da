"""The twin's loop: drains the sensor FIFOs, offers the samples to the core, advances the
estimates and publishes, paced by the doorbell, until it is told to stop.

Zenoh's callback threads only queue what arrives (in zenoh's own FIFOs, without Python);
this loop, on one thread, does the rest. The forecaster and the what-if batcher run on
threads of their own; ``lock`` serializes the alarms, which the loop and alarm commands
both change.
"""

from __future__ import annotations

import gc
import sys
import threading
import time
from collections.abc import Callable
from contextlib import ExitStack, nullcontext
from typing import Any, TextIO

import numpy as np
import zenoh

from dashboards.live import RunInfo, TwinRecorder
from services.bus import BoilerId, KeySpace
from services.bus.hearing import DeafWatch
from services.bus.zenoh_config import announce_if_open, connect_endpoints, session_mode
from services.journal.store import Journal
from services.manifest import Group, group_config
from services.sensors.service import stop_on_signals
from services.store import new_run_id
from services.twin.intake import Intake, Item, drain, drain_limit
from services.twin.pacing import (
    BELL_GATHER_S,
    TOP_UPS,
    Backoff,
    Doorbell,
    Forecaster,
    Yield,
)
from services.twin.plans import Plans
from services.twin.publishing import (
    AlarmPublisher,
    Publisher,
    publish_feed_changes,
    publish_forecasts,
    publish_states,
    to_event,
)
from services.twin.queries import Queries, WhatIfBatcher
from services.twin.report import Summary, fleet_clock, log, status_line
from services.twin.settings import TwinSettings
from services.twin.snapshots import Snapshots
from services.twin.storage import open_twin_store
from services.twin.watchdog import FeedWatch, MissedWatch
from twin_core.model.rating import SIGNALS
from twin_core.twin.fleet import FleetTwin, TwinConfig
from twin_core.twin.stream import EVENTS

FIFO_CAPACITY = 1_000
"""Messages zenoh holds per boiler and key for the twin before it holds the sender back."""


def twin_config(settings: TwinSettings, group: Group | None) -> TwinConfig:
    """The core's config of a twin of ``group`` (None: the settings' model, nominal)."""
    return TwinConfig(
        model=settings.model if group is None else group.model,
        lateness_s=settings.lateness_s,
        stale_after_s=settings.stale_after_s,
        max_future_s=settings.max_future_s,
        horizon_s=settings.horizon_s,
        forecast_step_s=settings.forecast_step_s,
        **({} if group is None else group_config(group)),
    )


class TwinLoop:
    """The twin of a fleet over one zenoh session: built from its settings (the core, the
    intake, the journal and the recording), then ``run``.

    The attributes annotated below without a value are the session's entities, made by
    ``run`` once the session is open."""

    pub: Publisher
    alarms: AlarmPublisher
    queries: Queries
    forecaster: Forecaster
    whatifs: WhatIfBatcher
    bell: Doorbell
    subs: list[Any]
    entities: ExitStack
    session: zenoh.Session
    deaf: DeafWatch

    def __init__(
        self,
        settings: TwinSettings,
        *,
        stop: threading.Event,
        out: TextIO,
        group: Group | None = None,
        recorder: TwinRecorder | None = None,
    ) -> None:
        """``group``: the manifest's boilers this loop serves, with their rating,
        coefficients and alarm set (services.manifest); ``recorder``: one shared with
        other groups' loops, which this one does not close."""
        self.settings, self.stop, self.out = settings, stop, out
        self.caught: list[str] = []  # the signal that stopped the run, if one did
        self.alone = True  # its own session (run: a group sharing one is not)
        self.keys = KeySpace(settings.prefix)
        names = settings.boiler_names() if group is None else list(group.boilers)
        self.boilers = [BoilerId(settings.vessel, n) for n in names]
        self.names = [str(b) for b in self.boilers]
        self.twin = FleetTwin(len(self.boilers), twin_config(settings, group))
        # the forecast's compiled loop is built (or loaded from numba's cache) now, not on
        # the forecaster thread while samples come in: a first build holds the GIL for seconds
        self.twin.forecast(np.arange(1))
        self.intake = Intake(settings, self.boilers)
        self.plans = Plans(self.keys, self.boilers, out)
        self.drain_limit = drain_limit(len(self.boilers), len(SIGNALS))
        self.summary = Summary(len(self.boilers))
        self.recorded = self.boilers[: settings.record_boilers]
        self.owns_recorder = recorder is None
        self.recorder = (
            recorder
            if recorder is not None
            else TwinRecorder(
                settings.rrd,
                [str(b) for b in self.recorded],
                prefix=settings.prefix,
                run=RunInfo(
                    self.twin.model.name,
                    settings.vessel,
                    tuple(self.names),
                    run_id=settings.run_id or new_run_id(),
                ),
                viewer_url=settings.viewer,
            )
            if settings.rrd is not None or settings.viewer is not None
            else None
        )
        self.snapshots: Snapshots | None = None
        self.missed = MissedWatch(self.names, time.monotonic())
        self.restarting = False  # boilers wait to resume after a restart (``_restarted``)
        self.journal = self._open_journal()
        self.store = open_twin_store(settings, self.twin, self.boilers, group, self.out)
        self.lock = threading.Lock()
        # the forecaster's documents (Python, holding the GIL) wait while the loop takes a
        # scan in and sends its states: each put of the loop gives the GIL up, and would
        # wait for it back behind the forecaster
        self.quiet = threading.Event()
        self.quiet.set()
        self.last_state = np.full(len(self.boilers), -np.inf)  # sensor time of each's last
        self.next_forecast = -np.inf  # fleet clock at which the next forecast is due
        self.last_sample = self.last_status = self.last_watch = 0.0  # wall (monotonic) times
        self.feed = FeedWatch(self.boilers, time.monotonic(), settings.feed_grace_s)

    def _open_journal(self) -> Journal | None:
        """The journal, with the alarm states it holds restored into the twin."""
        path = self.settings.journal
        if path is None:
            return None
        s = self.settings
        journal = Journal(path, to_event=to_event, run_id=s.run_id, resume=s.resume)
        restored = journal.restored(self.names)
        self.twin.restore(restored)
        if restored:
            log(f"restored {len(restored)} alarm states from {path}", self.out)
        self.snapshots = Snapshots(self.twin, journal, self.names, s.snapshot_every_s, self.out)
        self.snapshots.arm(len(restored), s.resume_max_gap_s, s.restart_warmup_s)
        self.restarting = bool(self.twin.restart.waiting.any())
        return journal

    def run(
        self,
        config: zenoh.Config,
        ready: Callable[[str], None] | None = None,
        session: zenoh.Session | None = None,
    ) -> Summary:
        """Serve the fleet until stopped; return what was done. ``session``: one open
        already (shared by the loops of a manifest's groups), else one of ``config``."""
        sys.setswitchinterval(0.0005)  # the forecaster thread yields the GIL often
        self.alone = session is None  # a group's loop: the service says why it stopped
        started = time.monotonic()
        self.last_status = self.last_sample = started
        opened = nullcontext(session) if session is not None else zenoh.open(config)
        with opened as session, stop_on_signals(self.stop, self.caught):
            announce_if_open(config)
            self.session = session
            gateways = self.keys.sensor_alives(vessel=self.settings.vessel)
            self.deaf = DeafWatch(
                "twin",
                f"no gateway heard (no sensor sample, no liveliness token on {gateways})",
                "no gateway publishes there: start boiler-twin sensors with the same "
                "--prefix and --vessel",
                session_mode(config),
                connect_endpoints(config),
                started,
                self.settings.deaf_after_s,
            )
            self._declare(session)
            # everything built so far lives as long as the twin: out of the collector's
            # sight, so that a full collection does not walk it in the middle of a burst
            gc.collect()
            gc.freeze()
            s = self.settings
            msg = (
                f"ready: serving {len(self.boilers)} boilers of {s.vessel} "
                f"({self.twin.model.name}), listening on {self.keys.sensors(vessel=s.vessel)}"
            )
            log(msg, self.out)
            if ready is not None:
                ready(msg)
            try:
                self._serve()
            finally:
                self._close()
        return self._summarize(started)

    def _declare(self, session: zenoh.Session) -> None:
        """The session's publishers, subscribers, queryables and tokens, and the threads
        that serve them."""
        keys, boilers = self.keys, self.boilers
        s = self.settings
        self.pub = Publisher(session, keys, boilers, (s.history_states, s.history_forecasts))
        self.alarms = AlarmPublisher(
            session,
            keys,
            boilers,
            self.journal,
            self.recorder,
            self.recorded,
            s.history_alarms,
            self.twin.table.alarms.tags,
            self.store,
        )
        self.forecaster = Forecaster(self._forecast, self.out)
        self.whatifs = WhatIfBatcher(
            self.twin, self.pub.forecast_keys, self.out, self.settings.max_waiting_forecasts
        )
        self.entities = ExitStack()  # leaving it undeclares them
        # samples wait in zenoh's own FIFO (no Python on zenoh's receive thread, no GIL
        # to contend for); a full FIFO holds the sender back (BLOCK), so nothing is lost.
        # One pair per boiler, on its own keys: with a wildcard over the boilers, zenoh's
        # receive path would match every message against every declaration under the
        # fleet's tree, the twin's own tokens and publishers among them (0.9 of a core at
        # 1,000 boilers: bench/zenoh_declarations.py); each FIFO keeps its boiler's order
        self.subs = [
            self.entities.enter_context(
                session.declare_subscriber(key, zenoh.handlers.FifoChannel(FIFO_CAPACITY))
            )
            for boiler in boilers
            for key in (keys.sensors(boiler), keys.sensor_batch(boiler))
        ]
        # a gateway publishes its scan in the fleet's order, most likely: the bell starts
        # on the last boiler's batches and learns from there
        self.bell = Doorbell(session, keys.sensor_batch(boilers[-1]))
        self.entities.callback(self.bell.close)
        self.queries = Queries(
            self.twin,
            keys,
            boilers,
            self.pub,
            self.whatifs,
            self.alarms,
            self.lock,
            self.out,
            self.plans,
        )
        self.queries.declare(session, self.settings.vessel, self.entities)
        self.plans.declare(session, self.settings.vessel, self.entities)
        for boiler in boilers:
            self.entities.enter_context(session.liveliness().declare_token(keys.alive(boiler)))
        self.feed.declare(session, keys, self.settings.vessel)
        self.entities.callback(self.feed.close)

    def _forecast(self) -> None:
        """The forecaster's work: the fleet's forecasts, giving way to the loop."""
        pause = Yield(self.quiet)
        publish_forecasts(
            self.twin, self.pub, self.recorder, self.recorded, pause, self.store, self.plans
        )

    def _serve(self) -> None:
        """Rounds until stopped: drain, take in, advance and publish, diagnose."""
        backoff = Backoff()
        carry: list[Item] = []
        while not self.stop.is_set():
            polled = time.perf_counter()
            items, carry = carry or self._drain(), []
            if items:
                backoff.busy()
            else:
                backoff.rest(self.bell, time.perf_counter() - polled)
            now = time.monotonic()
            took = bool(items)
            if took:
                self._take_scan(items, now)
            self._round_out()
            self.quiet.set()
            # what came while the states went out goes first in the next loop; its round
            # may be the rest of their scan, diagnosed with them (FleetTwin.advance), so
            # their diagnostics wait for it rather than delay it
            carry = self._drain() if took else []
            if not carry:
                with self.lock:
                    self.alarms(self.twin.diagnose_pending())
                if self.store is not None:  # a replay diagnoses here too (the round's end)
                    self.store.advanced()
            stopped_by = self._between_rounds(now)
            if stopped_by:
                self.summary.stopped_by = stopped_by
                break
        if carry:  # taken from zenoh: counted and applied before the twin stops
            self._take_in(carry)
            self._round_out()
        with self.lock:
            self.alarms(self.twin.diagnose_pending())
        if self.snapshots is not None:  # a clean stop: what the twin knows last
            self.snapshots.close(self.intake.source_names, fleet_clock(self.twin))
        if not self.summary.stopped_by:
            self.summary.stopped_by = self.caught[0] if self.caught else "stop"

    def _drain(self) -> list[Item]:
        self.bell.rung.clear()  # a sample that rings it from now on is in a later drain
        items = drain(self.subs, self.drain_limit)
        self.bell.after(items)
        return items

    def _take_in(self, items: list[Item]) -> None:
        self.summary.samples += self.intake.offer(
            self.twin, items, self.recorder, self.recorded, self.feed, time.monotonic(), self.store
        )

    def _take_scan(self, items: list[Item], now: float) -> None:
        """Take ``items`` in, and what comes while they are taken in, into one round."""
        self.quiet.clear()
        self.last_sample = now
        self._take_in(items)
        # what came while these were taken in joins their round (a scan of the fleet that
        # zenoh delivers over a millisecond makes one round, not two); a poll that came
        # before the scan's bell waits for it, once
        waited = False
        for _ in range(TOP_UPS):
            if not waited and self.bell.due():
                waited = True
                self.bell.wait(BELL_GATHER_S)
            items = self._drain()
            if not items:
                break
            self._take_in(items)

    def _round_out(self) -> None:
        """A round of the filter over what has been taken in, and its states out."""
        with self.lock:
            upd = self.twin.advance(defer_diagnostics=True)
            self.alarms(upd.transitions)
            if self.store is not None:
                self.store.advanced()
        if len(upd.boilers):
            publish_states(
                self.twin,
                self.pub,
                upd.boilers,
                self.settings.state_every_s,
                self.last_state,
                self.recorder,
                self.recorded,
                self.store,
            )

    def _between_rounds(self, now: float) -> str:
        """Ask for a forecast when one is due, and print the status when it is due; why
        the run stops now ("duration", "idle"), or "" to go on."""
        s = self.settings
        clock = fleet_clock(self.twin)
        if np.isfinite(clock) and clock >= self.next_forecast and self.twin.initialized.any():
            self.forecaster.request()  # a no-op while the previous one is running
            self.next_forecast = clock + s.forecast_every_s
        if s.duration_s is not None and clock >= s.duration_s:
            return "duration"
        if s.idle_timeout_s is not None and now - self.last_sample > s.idle_timeout_s:
            return "idle"
        if now - self.last_watch >= s.watch_every_s:
            self.last_watch = now
            self._watch(now, clock)
        if self.snapshots is not None and self.snapshots.due(now):
            self.snapshots.save(self.intake.source_names, clock, now)
            self._restarted()
        if s.status_every_s and now - self.last_status >= s.status_every_s:
            self.last_status = now
            log(status_line(self.twin, self.intake, self.names, clock), self.out)
        return ""

    def _restarted(self) -> None:
        """Once every boiler has started after a restart, one line saying how."""
        r = self.twin.restart
        if not self.restarting or r.waiting.any():
            return
        self.restarting = False
        resumed, fresh = int(r.resumed.sum()), int(r.fresh.sum())
        warm = self.settings.restart_warmup_s
        log(f"restart: {resumed} boilers resumed, {fresh} afresh (warm-up {warm:g} s)", self.out)

    def _watch(self, now: float, clock: float) -> None:
        """The system alarms on the feed's and the journal's health in wall-clock time;
        a boiler whose feed is lost or back has its state published again, with its new
        status (no round would publish it while its gateway is silent)."""
        journal_fault = False
        if self.journal is not None:
            health = self.journal.health()
            if not health.ok:
                health = self.journal.flush()  # a retry; its own pace (retry_every_s)
            journal_fault = not health.ok
        silent = self.feed.silent_s(now)
        heard = self.intake.messages > 0 or bool(self.feed.token_seen.any())
        warning = self.deaf.check(self.session, heard, now)
        if warning:
            print(warning, file=self.out, flush=True)
        lost = self.missed.check(self.twin.aligner.missed.sum(axis=1), now)
        if lost:
            print(lost, file=self.out, flush=True)
        with self.lock:
            trs = self.twin.watch(silent, journal_fault, clock if np.isfinite(clock) else 0.0)
            self.alarms(trs)
        publish_feed_changes(self.twin, self.pub, trs, self.recorder, self.recorded, self.store)

    def _close(self) -> None:
        self.quiet.set()  # a forecast under way goes on without waiting for the loop
        self.forecaster.close()
        self.whatifs.close()
        self.entities.close()
        self.pub.close()
        self.alarms.close()
        if self.snapshots is not None:
            self.snapshots.close()  # the writer thread (after a clean stop: done already)
        if self.journal is not None:
            self.journal.close()
        if self.store is not None:
            self.summary.warnings += self.store.close()
        if self.recorder is not None and self.owns_recorder:
            self.recorder.close()

    def _summarize(self, started: float) -> Summary:
        summary, twin = self.summary, self.twin
        summary.wall_s = time.monotonic() - started
        summary.sensor_time_s = max(0.0, fleet_clock(twin))
        summary.messages = self.intake.messages
        summary.verdicts = {
            k: v for k, v in twin.aligner.counts.items() if k != "released" and k not in EVENTS
        }
        summary.rejected = self.intake.rejected()
        summary.missed = int(twin.aligner.missed.sum())
        summary.unusable = twin.counters.unusable
        summary.gated = twin.counters.gated
        summary.states_published = self.pub.states
        summary.forecasts_published = self.pub.forecasts
        summary.alarm_events = self.alarms.published
        summary.excluded = twin.counters.excluded
        summary.queries = self.queries.count
        summary.plans = {"accepted": self.plans.accepted, "cleared": self.plans.cleared}
        summary.plans_rejected = self.plans.rejected()
        summary.recording = str(self.settings.rrd) if self.settings.rrd is not None else None
        if self.recorder is not None and self.recorder.compaction is not None:
            summary.compaction = str(self.recorder.compaction)
        summary.warnings = [*self.deaf.warnings, *self.missed.warnings, *summary.warnings]
        if self.alone:
            log(f"stopped by {summary.stopped_by}", self.out)
        return summary
