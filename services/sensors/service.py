"""``boiler-twin sensors``: a fleet of simulated boilers publishing their sensors on zenoh.

The shell around twin_core.plant.onboard: it builds the fleet from the settings, steps it in
sensor time (``speed`` × wall time), publishes the samples due at each step, takes fault
commands from the bus, publishes the ground truth of every fault, and stops cleanly on
SIGINT / SIGTERM or after ``duration_s`` of sensor time. ``main(config, settings)`` is
the typed entry; boiler_twin/cli.py parses the command line into its arguments.

Keys (services.bus.keys): ``{prefix}/{vessel}/{boiler}/sensor/{signal}`` (SensorSample)
or ``.../batch/sensor`` (SensorBatch), ``.../sim/fault`` (FaultCommand in: a subscriber
for puts, a queryable that answers a get with the accepted command or the reason it was
rejected), ``.../sim/truth`` (FaultTruth out, whenever a fault's definition or activity
changes; also a queryable answering with every known fault's truth), and
``.../sensor/alive``, a liveliness token per boiler fed, undeclared at a clean stop (and
gone by itself when the process dies), for the twin to tell a dead feed in wall time.
Every sample carries the gateway's ``source`` (``--source``, default
``sensors@{host}``) and a new random ``epoch`` at each start, so that the twin takes a
restarted simulator for a new stream at once.
"""

from __future__ import annotations

import json
import secrets
import signal
import socket
import sys
import threading
import time
from collections.abc import Callable, Iterator, Sequence
from contextlib import ExitStack, contextmanager, nullcontext
from dataclasses import asdict, dataclass, field
from types import FrameType
from typing import Any, TextIO

import numpy as np
import zenoh

from services.bus import BoilerId, DecodeError, KeySpace, encode
from services.bus.hearing import DeafWatch
from services.bus.schemas import FaultTruth
from services.bus.zenoh_config import (
    JSON,
    announce_if_open,
    connect_endpoints,
    put_json,
    session_mode,
    wait_for_connection,
)
from services.manifest import Group
from services.sensors.commands import FaultIntake
from services.sensors.plans import PlanPublisher, voyage_plans
from services.sensors.publishing import SampleSink, Wire, ZenohBatchSink, ZenohSampleSink
from services.sensors.settings import SensorSettings
from services.store.truths import TruthStore
from services.store.writer import RunInfo, new_run_id
from twin_core.model import scenario as scenarios
from twin_core.model.scenario import Scenario
from twin_core.plant.faults import Fault
from twin_core.plant.onboard import (
    Fleet,
    FleetState,
    build_fleet,
    fleet_step,
    initial_fleet_state,
    scenario_faults,
    time_at,
)
from twin_core.plant.voyage import generate_voyage, steam_schedule

SETTLE_S = 0.5
"""Wait after the first connection before the first put (stack-notes: sooner, the
first samples miss a subscriber that is not yet known)."""
CONNECT_TIMEOUT_S = 10.0
CLOSE_LINGER_S = 3.0
"""Wait after the last put of a run that reached its duration, before undeclaring and
closing: closed at once, the session dropped what a slow subscriber had not taken yet
(the last ~0.7 s of a 17-boiler run at speed 20, to a subscriber decoding with the
codec: tests/test_sensors_stream.py; 1 s of lingering was not enough there)."""
UNBOUNDED_VOYAGE_S = 7 * 24 * 3600.0
"""Voyage generated for a run without a duration (times voyage_scale); then it holds."""


def _log(message: str, out: TextIO | None = None) -> None:
    """One line, written whole (the groups' threads log side by side)."""
    stream = sys.stderr if out is None else out
    stream.write(f"sensors: {message}\n")
    stream.flush()


# -- building the fleet from the settings --------------------------------------------


@dataclass(frozen=True)
class Setup:
    """What a run needs before it starts: the fleet, its first state, the random
    generator of the sensor noise and the faults known at the start."""

    scenario: Scenario
    fleet: Fleet
    state: FleetState
    noise_rng: np.random.Generator
    faults: tuple[Fault, ...]
    boilers: tuple[BoilerId, ...]


def build(settings: SensorSettings, group: Group | None = None) -> Setup:
    """The fleet of the settings (``group``: those of a manifest's boilers, with their
    rating and coefficients); ValueError (naming the field or file) if it cannot be."""
    scenario = scenarios.resolve(settings.scenario_name)
    if settings.model is not None and scenario.model != settings.model:
        raise ValueError(
            f"--scenario {settings.scenario_name} runs {scenario.model}, not --model "
            f"{settings.model}"
        )
    if group is not None:
        if scenario.model != group.model:
            raise ValueError(
                f"{group.label}: scenario {scenario.name!r} runs {scenario.model}, "
                f"not {group.model}"
            )
        params = group.boiler_params(0)  # a simulator's group has one set (sensor_groups)
        scenario = scenario.model_copy(update={"params": {**scenario.params, **params}})
    params_seq, noise_seq, voyage_seq = np.random.SeedSequence(settings.seed).spawn(3)
    steam = None
    if settings.demand_source == "voyage":
        horizon = settings.duration_s or UNBOUNDED_VOYAGE_S * settings.voyage_scale
        profile = generate_voyage(
            np.random.default_rng(voyage_seq), horizon, scale=settings.voyage_scale
        )
        steam = steam_schedule(profile, scenario.model)
    fleet = build_fleet(
        scenario,
        settings.boilers,
        np.random.default_rng(params_seq),
        spread=settings.spread,
        dt_s=settings.dt_s,
        steam=steam,
        rating=None if group is None else group.rating,
    )
    # faults from the command line after the scenario's: a known (boiler, id) is replaced
    named = [
        spec if spec.fault_id else spec.model_copy(update={"fault_id": f"cli{i}-{spec.kind}"})
        for i, spec in enumerate(settings.faults, start=1)
    ]
    extra = scenario_faults(
        scenario.model_copy(update={"faults": named}), settings.boilers, fleet.signals
    )
    faults = tuple({(f.boiler, f.fault_id): f for f in fleet.faults + extra}.values())
    names = settings.boiler_names() if group is None else group.boilers
    boilers = tuple(BoilerId(settings.vessel, name) for name in names)
    return Setup(
        scenario,
        fleet,
        initial_fleet_state(fleet),
        np.random.default_rng(noise_seq),
        faults,
        boilers,
    )


# -- the summary ----------------------------------------------------------------------


@dataclass
class Summary:
    """What a run did; printed when it stops."""

    stopped_by: str = "duration"
    boilers: int = 0
    sensor_time_s: float = 0.0
    wall_s: float = 0.0
    cpu_s: float = 0.0  # CPU time of the process over the loop, zenoh's threads included
    speed: float = 1.0
    max_lag_s: float = 0.0
    messages: int = 0
    samples: dict[str, int] = field(default_factory=dict)
    faults: list[dict[str, Any]] = field(default_factory=list)
    truths_published: int = 0
    commands_accepted: int = 0
    commands_rejected: dict[str, int] = field(default_factory=dict)
    problems: list[str] = field(default_factory=list)

    @property
    def achieved_speed(self) -> float:
        return self.sensor_time_s / self.wall_s if self.wall_s > 0 else 0.0

    def to_json(self) -> dict[str, Any]:
        return {**asdict(self), "achieved_speed": round(self.achieved_speed, 3)}

    def to_text(self) -> str:
        lines = [
            f"sensors: stopped by {self.stopped_by} at sensor time {self.sensor_time_s:.1f} s "
            f"after {self.wall_s:.1f} s (speed {self.speed:g}, achieved "
            f"{self.achieved_speed:.2f}, max lag {self.max_lag_s:.3f} s, CPU "
            f"{self.cpu_s / self.wall_s if self.wall_s > 0 else 0.0:.0%} of a core)",
            f"  {self.boilers} boilers, {sum(self.samples.values())} samples "
            f"in {self.messages} messages",
        ]
        lines += [f"  {name:<14} {n}" for name, n in self.samples.items()]
        rejected = sum(self.commands_rejected.values())
        lines.append(
            f"  faults: {len(self.faults)} known, "
            f"{sum(1 for f in self.faults if f['active'])} active at the end; "
            f"{self.truths_published} truths published; commands accepted "
            f"{self.commands_accepted}, rejected {rejected}"
            + (f" {self.commands_rejected}" if rejected else "")
        )
        lines += [f"  problem: {p}" for p in self.problems]
        for f in self.faults:
            end = "" if f["end_s"] is None else f"–{f['end_s']:g}"
            lines.append(
                f"    {f['boiler']} {f['fault_id']}: {f['kind']} {f['target']} "
                f"{f['start_s']:g}{end} s, magnitude {f['magnitude']:g}"
                + (" (active)" if f["active"] else "")
            )
        return "\n".join(lines)


# -- faults and their truth -----------------------------------------------------------


class FaultBook:
    """The faults known to the run, keyed by (boiler, fault_id); a later fault with a
    known key replaces it. Reports each fault's truth when its definition or its
    activity changes."""

    def __init__(self, boilers: Sequence[BoilerId]) -> None:
        self.boilers = tuple(boilers)
        self._faults: dict[tuple[int, str], Fault] = {}
        self._active: dict[tuple[int, str], bool] = {}
        self._lock = threading.Lock()  # the truth queryable reads from zenoh's threads
        self.faults: tuple[Fault, ...] = ()

    def truth(self, f: Fault, t_s: float, active: bool) -> FaultTruth:
        return FaultTruth(
            fault_id=f.fault_id,
            kind=f.kind,
            target=f.target,
            start_s=f.start_s,
            end_s=f.end_s,
            magnitude=f.magnitude,
            t_s=t_s,
            active=active,
        )

    def add(self, faults: Sequence[Fault], t_s: float) -> list[tuple[int, FaultTruth]]:
        """Register or replace faults; the truths to publish."""
        out = []
        with self._lock:
            for f in faults:
                key = (f.boiler, f.fault_id)
                active = f.active(t_s)
                self._faults[key] = f
                self._active[key] = active
                out.append((f.boiler, self.truth(f, t_s, active)))
            self.faults = tuple(self._faults.values())
        return out

    def changes(self, t_s: float) -> list[tuple[int, FaultTruth]]:
        """The truths of the faults that started or ended since the last call."""
        out = []
        with self._lock:
            for key, f in self._faults.items():
                active = f.active(t_s)
                if active != self._active[key]:
                    self._active[key] = active
                    out.append((f.boiler, self.truth(f, t_s, active)))
        return out

    def current(self, t_s: float) -> list[tuple[int, FaultTruth]]:
        with self._lock:
            return [
                (f.boiler, self.truth(f, t_s, self._active[k])) for k, f in self._faults.items()
            ]

    def summary(self) -> list[dict[str, Any]]:
        with self._lock:
            return [
                {
                    "boiler": self.boilers[f.boiler].boiler,
                    "fault_id": f.fault_id,
                    "kind": f.kind,
                    "target": f.target,
                    "start_s": f.start_s,
                    "end_s": f.end_s,
                    "magnitude": f.magnitude,
                    "active": self._active[k],
                }
                for k, f in self._faults.items()
            ]


# -- signals --------------------------------------------------------------------------


@contextmanager
def stop_on_signals(stop: threading.Event, caught: list[str]) -> Iterator[None]:
    """SIGINT and SIGTERM set ``stop`` (main thread only; elsewhere nothing changes)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def handler(signum: int, frame: FrameType | None) -> None:
        caught.append(signal.Signals(signum).name)
        stop.set()

    previous = {s: signal.signal(s, handler) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield
    finally:
        for s, h in previous.items():
            signal.signal(s, h)


# -- the run --------------------------------------------------------------------------


@contextmanager
def _open(config: zenoh.Config, problems: list[str]) -> Iterator[zenoh.Session]:
    """A zenoh session, closed on leaving; a close that fails (zenoh gives up after a
    while when a peer stopped reading, e.g. a stalled subscriber under congestion
    control BLOCK) is reported in ``problems`` rather than raised, so the run still
    ends with its summary."""
    session = zenoh.open(config)
    announce_if_open(config)
    try:
        yield session
    finally:
        try:
            session.close()  # type: ignore[no-untyped-call]  # untyped in zenoh 1.10
        except zenoh.ZError as err:
            problems.append(f"closing the zenoh session: {err}")
            _log(f"closing the zenoh session: {err}")


@dataclass(frozen=True)
class Identity:
    """Who the gateway is: its name and the boot id of this start (53 random bits, so
    that every JSON reader holds it exactly), carried in every sample."""

    source: str
    epoch: int

    @classmethod
    def new(cls, settings: SensorSettings) -> Identity:
        source = settings.source or f"sensors@{socket.gethostname()}"[:128].replace(" ", "_")
        return cls(source, secrets.randbits(53) or 1)


class _Handlers:
    """The callbacks of the fault subscriber and of the fault and truth queryables;
    they run on zenoh's threads. ``now_s`` is the loop's sensor time."""

    def __init__(self, keys: KeySpace, setup: Setup, book: FaultBook, intake: FaultIntake):
        self.keys, self.setup, self.book, self.intake = keys, setup, book, intake
        self.now_s = setup.fleet.t0_s

    def command(self, sample: zenoh.Sample) -> None:
        key = str(sample.key_expr)
        result = self.intake.submit(key, sample.encoding, sample.payload.to_bytes())
        if isinstance(result, DecodeError):
            _log(f"rejected fault command on {key}: {result}")

    # each query is finalized on leaving its ``with``: left to the garbage collector, the
    # querier was seen waiting out its timeout for the end of the replies
    def command_query(self, query: zenoh.Query) -> None:
        with query:
            key = str(query.key_expr)
            payload = query.payload
            encoding = query.encoding if payload is not None else None
            data = None if payload is None else payload.to_bytes()
            result = self.intake.submit(key, encoding, data)
            try:
                if isinstance(result, DecodeError):
                    _log(f"rejected fault command (get) on {key}: {result}")
                    body = {"reason": result.reason.value, "field": result.field}
                    body["message"] = result.message
                    query.reply_err(json.dumps(body), encoding=JSON)
                else:
                    query.reply(key, encode(result), encoding=JSON)
            except Exception as err:  # zenoh's thread must survive a failed reply
                _log(f"fault command (get) on {key}: reply failed: {err!r}")

    def truth_query(self, query: zenoh.Query) -> None:
        with query:
            try:
                selector = zenoh.KeyExpr(str(query.key_expr))
                for boiler, truth in self.book.current(self.now_s):
                    key = self.keys.truth(self.setup.boilers[boiler])
                    if selector.intersects(zenoh.KeyExpr(key)):
                        query.reply(key, encode(truth), encoding=JSON)
            except Exception as err:
                _log(f"truth query: internal error {err!r}")


def _declare(
    session: zenoh.Session,
    settings: SensorSettings,
    keys: KeySpace,
    setup: Setup,
    h: _Handlers,
    own_keys: bool = False,
) -> ExitStack:
    """The fault subscriber, the queryables and one liveliness token per boiler fed;
    closing the stack undeclares them (a process that dies loses its tokens by itself).
    ``own_keys``: fault commands on each boiler's own key, not the vessel's wildcard (a
    manifest's group, beside others of the same vessel that would refuse its boilers)."""
    entities = ExitStack()
    fault_sels = (
        [keys.fault(b) for b in setup.boilers]
        if own_keys
        else [keys.faults(vessel=settings.vessel)]
    )
    for fault_sel in fault_sels:
        entities.enter_context(session.declare_subscriber(fault_sel, h.command))
        entities.enter_context(session.declare_queryable(fault_sel, h.command_query))
    entities.enter_context(
        session.declare_queryable(keys.truths(vessel=settings.vessel), h.truth_query)
    )
    liveliness = session.liveliness()
    for boiler in setup.boilers:
        token = liveliness.declare_token(keys.sensor_alive(boiler))
        entities.callback(token.undeclare)
    return entities


def _sinks(
    session: zenoh.Session, settings: SensorSettings, keys: KeySpace, setup: Setup, wire: Wire
) -> list[SampleSink]:
    sinks: list[SampleSink] = []
    if settings.publish in ("samples", "both"):
        sinks.append(ZenohSampleSink(session, keys, setup.boilers, wire, history=settings.history))
    if settings.publish in ("batches", "both"):
        sinks.append(ZenohBatchSink(session, keys, setup.boilers, wire, history=settings.history))
    return sinks


class _Hearing:
    """Whether any subscriber matches the sinks' publishers, looked at once a second
    until one does; the warning (once) when none did within ``deaf_after_s``."""

    def __init__(
        self,
        session: zenoh.Session,
        config: zenoh.Config,
        settings: SensorSettings,
        keys: KeySpace,
        sinks: Sequence[SampleSink],
        summary: Summary,
    ) -> None:
        self.session, self.sinks, self.summary = session, sinks, summary
        self.next_look = 0.0
        self.watch = DeafWatch(
            "sensors",
            f"no subscriber matches the publishers on {keys.sensors(vessel=settings.vessel)}",
            "no twin or other subscriber listens there: start boiler-twin twin with the "
            "same --prefix and --vessel",
            session_mode(config),
            connect_endpoints(config),
            time.monotonic(),
            settings.deaf_after_s,
        )

    def __call__(self, now: float) -> None:
        if self.watch.heard or now < self.next_look:
            return
        self.next_look = now + 1.0
        heard = any(sink.matched() for sink in self.sinks)
        warning = self.watch.check(self.session, heard, now)
        if warning:
            print(warning, file=sys.stderr, flush=True)
            self.summary.problems.append(warning)


class _Truths:
    """Publishes fault truths as the book reports them, keeps them in the store (if
    any), and logs each."""

    def __init__(
        self,
        session: zenoh.Session,
        keys: KeySpace,
        setup: Setup,
        summary: Summary,
        store: TruthStore | None = None,
    ):
        self.session, self.keys, self.setup, self.summary = session, keys, setup, summary
        self.store = store

    def __call__(self, truths: list[tuple[int, FaultTruth]]) -> None:
        if self.store is not None:
            self.store(truths)
        for boiler, truth in truths:
            put_json(self.session, self.keys.truth(self.setup.boilers[boiler]), truth)
            self.summary.truths_published += 1
            state = "active" if truth.active else "inactive"
            _log(
                f"truth {self.setup.boilers[boiler]} {truth.fault_id} {truth.kind} "
                f"{truth.target} {state} at {truth.t_s:g} s"
            )


def _truth_store(settings: SensorSettings, setup: Setup) -> TruthStore | None:
    """The store of the fault truths (``--store``), or None."""
    if settings.store is None:
        return None
    run = RunInfo(
        run=settings.run_id or new_run_id(),
        role="sensors",
        model=setup.scenario.model,
        settings=settings.model_dump(mode="json"),
        params={"scenario": setup.scenario.model_dump(mode="json")},
    )
    return TruthStore(settings.store, run, setup.boilers)


def _plan_publisher(
    session: zenoh.Session, settings: SensorSettings, keys: KeySpace, setup: Setup
) -> PlanPublisher | None:
    """With ``--publish-plan``: the voyage's own schedule as each boiler's plan, over the
    run's duration (without one, the voyage's length), logged once."""
    if not settings.publish_plan:
        return None
    fleet = setup.fleet
    start = fleet.t0_s
    end = start + (settings.duration_s or UNBOUNDED_VOYAGE_S * settings.voyage_scale)
    source = f"simulator: its own steam schedule (seed {settings.seed})"
    plans = voyage_plans(fleet, setup.state, start, end, source)
    points = max(len(p.t_s) for p in plans)
    _log(f"voyage plan of {len(plans)} boilers, up to {points} points to {end:g} s")
    return PlanPublisher(session, keys, setup.boilers, plans)


def _loop(
    settings: SensorSettings,
    setup: Setup,
    sinks: Sequence[SampleSink],
    truths: _Truths,
    h: _Handlers,
    stop: threading.Event,
    per_signal: np.ndarray,
    hearing: _Hearing,
    plans: Callable[[float], None] | None = None,
) -> None:
    """Step the fleet and publish until ``stop`` or the duration; fills the summary.
    ``plans``: the voyage plans' publisher (``--publish-plan``), told the wall time."""
    fleet, book, intake, summary = setup.fleet, h.book, h.intake, truths.summary
    state = setup.state
    wall0, cpu0 = time.monotonic(), time.process_time()
    next_status = wall0 + settings.status_every_s
    steps = (
        None
        if settings.duration_s is None
        else int(np.ceil(settings.duration_s / fleet.dt_s - 1e-9))
    )
    while not stop.is_set() and (steps is None or state.step < steps):
        t_s = time_at(fleet, state.step)
        h.now_s = t_s
        new = intake.drain()
        if new:
            truths(book.add(new, t_s))
        state, samples = fleet_step(fleet, state, setup.noise_rng, book.faults)
        truths(book.changes(t_s))
        for sink in sinks:
            summary.messages += sink.publish(samples)
        per_signal += samples.per_signal()
        # pace: sensor time runs `speed` times faster than wall time
        due = wall0 + (time_at(fleet, state.step) - fleet.t0_s) / settings.speed
        now = time.monotonic()
        if due > now:
            if stop.wait(due - now):
                break
        else:
            summary.max_lag_s = max(summary.max_lag_s, now - due)
        hearing(now)
        if plans is not None:
            plans(now)
        if settings.status_every_s > 0 and now >= next_status:
            next_status = now + settings.status_every_s
            _log(
                f"sensor time {time_at(fleet, state.step):.1f} s, "
                f"{int(per_signal.sum())} samples, lag {max(0.0, now - due):.3f} s"
            )
    summary.sensor_time_s = time_at(fleet, state.step) - fleet.t0_s
    # the loop's wall time: undeclaring thousands of publishers and closing the
    # session after it took longer than a second here, and is not publishing
    summary.wall_s = time.monotonic() - wall0
    summary.cpu_s = time.process_time() - cpu0


def main(
    config: zenoh.Config,
    settings: SensorSettings,
    *,
    stop: threading.Event | None = None,
    ready: Callable[[str], None] | None = None,
    group: Group | None = None,
    session: zenoh.Session | None = None,
) -> Summary:
    """Run the simulator until ``stop`` is set, a signal comes or ``duration_s`` of
    sensor time has passed; return what it did. ``ready`` is told (one line) when the
    first step is about to be published. ``group``: a manifest's boilers
    (services.sensors.groups), on ``session`` if one is given."""
    setup = build(settings, group)
    stop = stop or threading.Event()
    caught: list[str] = []
    keys = KeySpace(settings.prefix)
    fleet = setup.fleet
    identity = Identity.new(settings)
    wire = Wire(fleet.bank.signals, fleet.bank.units, source=identity.source, epoch=identity.epoch)
    book = FaultBook(setup.boilers)
    handlers = _Handlers(keys, setup, book, FaultIntake(keys, setup.boilers, fleet.signals))
    summary = Summary(boilers=settings.boilers, speed=settings.speed)
    per_signal = np.zeros(len(fleet.signals), dtype=np.int64)
    wall0 = time.monotonic()
    shared = session is not None  # with other groups' fleets, on their vessel's keys
    opened = nullcontext(session) if session is not None else _open(config, summary.problems)
    with stop_on_signals(stop, caught), opened as session:
        sinks = _sinks(session, settings, keys, setup, wire)
        entities = _declare(session, settings, keys, setup, handlers, own_keys=shared)
        truths = _Truths(session, keys, setup, summary, _truth_store(settings, setup))
        try:
            if connect_endpoints(config):
                if not wait_for_connection(session, timeout_s=CONNECT_TIMEOUT_S):
                    _log(f"no peer or router after {CONNECT_TIMEOUT_S:g} s; publishing anyway")
                time.sleep(SETTLE_S)
            truths(book.add(setup.faults, time_at(fleet, 0)))
            message = (
                f"ready: {settings.boilers} boilers of {settings.vessel} "
                f"({setup.scenario.model}, demand from {settings.demand_source}), "
                f"publishing {settings.publish} on {keys.sensors(vessel=settings.vessel)} "
                f"at speed {settings.speed:g} as {identity.source} epoch {identity.epoch}"
            )
            _log(message, sys.stdout)
            if ready is not None:
                ready(message)
            hearing = _Hearing(session, config, settings, keys, sinks, summary)
            plans = _plan_publisher(session, settings, keys, setup)
            _loop(settings, setup, sinks, truths, handlers, stop, per_signal, hearing, plans)
            if not stop.is_set():  # the run ended by itself: let the queues drain
                time.sleep(CLOSE_LINGER_S)
        finally:
            for sink in sinks:
                sink.close()
            entities.close()
            if truths.store is not None:
                summary.problems += truths.store.close()
    summary.wall_s = summary.wall_s or time.monotonic() - wall0
    summary.stopped_by = caught[0] if caught else ("stop" if stop.is_set() else "duration")
    summary.samples = {s: int(n) for s, n in zip(fleet.signals, per_signal, strict=True)}
    summary.faults = book.summary()
    summary.commands_accepted = handlers.intake.accepted
    summary.commands_rejected = handlers.intake.rejects.snapshot()
    return summary


def print_summary(summary: Summary, *, as_json: bool = False, out: TextIO = sys.stdout) -> None:
    if as_json:
        print(json.dumps(summary.to_json()), file=out, flush=True)
    else:
        print(summary.to_text(), file=out, flush=True)
