"""The twin's outgoing messages: every conversion of the core's results to the bus's
documents, and the publishers that send them.

States and forecasts are built as JSON straight from the core's arrays: a fleet of a
thousand boilers publishes ten thousand states a second, and building each through
pydantic would cost more than the filter. These functions write the documents of
services/bus/schemas.py (TwinState, Forecast) with orjson from arrays, and the tests
decode every kind with the strict codec, so the two cannot drift apart. Alarm events and
statuses, fewer, go through pydantic (``to_event``, ``to_status``).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable, Iterator, Sequence
from dataclasses import replace
from typing import TYPE_CHECKING, Any

import numpy as np
import orjson
import zenoh

from services.bus import BoilerId, KeySpace, encode
from services.bus.durable import declare_cached_publisher, declare_publisher
from services.bus.schemas import UNITS, AlarmEvent, AlarmList, AlarmStatus, Forecast, TwinState
from services.bus.zenoh_config import JSON
from services.twin.plans import VOYAGE_PLAN, Plans, planned_parts
from twin_core.model.models import Model
from twin_core.model.rating import SIGNALS, Rating
from twin_core.model.rating import UNITS as SIGNAL_UNITS
from twin_core.model.terms import FloatArray
from twin_core.twin.alarms import Status, Transition, statuses
from twin_core.twin.estimation import Estimate
from twin_core.twin.fleet import FleetTwin, LimitSpec
from twin_core.twin.forecast import Forecast as CoreForecast
from twin_core.twin.forecast import engineering_bands
from twin_core.twin.step import COMM_LOSS
from twin_core.twin.step import forecast as core_forecast

if TYPE_CHECKING:  # types only: the recording (rerun) and the journal are the caller's
    from dashboards.live import TwinRecorder
    from services.journal.store import Journal
    from services.store.twin import TwinStore

FORECAST_SIGNALS: dict[str, str] = {
    "drum_pressure": "drum_pressure",
    "level_a": "drum_level",
    "steam_flow": "steam_flow",
    "fuel_valve": "fuel_valve",
    "feed_valve": "feed_valve",
    "steam_valve": "steam_valve",
}
"""Signals a forecast carries (the level once, as ``drum_level``) and their names."""


def unit_of(model: Model, name: str) -> str:
    """The bus unit of a model variable ("1" where the model's unit is not a bus unit)."""
    unit = model.units.get(name, "1")
    return unit if unit in UNITS else "1"


def state_documents(
    t_s: FloatArray,
    model: Model,
    idx: np.ndarray,
    e: Estimate,
    engineering: dict[str, tuple[FloatArray, FloatArray]],
    status: Sequence[str],
    ages: FloatArray,
) -> Iterator[bytes]:
    """One TwinState JSON document per boiler in ``idx`` (indices into the batch), each
    made when it is asked for (a publisher sends the first before the last is built)."""
    names = (*e.names, *engineering)
    units = [unit_of(model, n) for n in e.names] + [
        SIGNAL_UNITS["level_a" if k == "drum_level" else k] for k in engineering
    ]
    # the model's variables, then the engineering signals, one row per document
    mean_l = np.column_stack([e.mean[idx], *(m[idx] for m, _ in engineering.values())]).tolist()
    std_l = np.column_stack([e.std[idx], *(s[idx] for _, s in engineering.values())]).tolist()
    cov = e.cov[idx]
    cov = np.ascontiguousarray(0.5 * (cov + cov.transpose(0, 2, 1)))  # rows written by orjson
    age = ages[idx]
    with np.errstate(invalid="ignore"):
        known = (np.isfinite(age) & (age >= 0)).tolist()
    age_l = age.tolist()
    times = t_s[idx].tolist()
    cov_names = list(e.names)
    for r, i in enumerate(idx.tolist()):
        m, s = mean_l[r], std_l[r]
        doc = {
            "schema": TwinState.SCHEMA,
            "t_s": times[r],
            "model": model.name,
            "states": {
                n: {"mean": m[k], "std": s[k], "unit": units[k]} for k, n in enumerate(names)
            },
            "covariance": {"names": cov_names, "matrix": cov[r]},
            "status": status[i],
            "input_age_s": {
                SIGNALS[j]: a
                for j, (a, ok) in enumerate(zip(age_l[r], known[r], strict=True))
                if ok
            },
        }
        yield orjson.dumps(doc, option=orjson.OPT_SERIALIZE_NUMPY)


def forecast_documents(
    fc: CoreForecast,
    model: Model,
    rating: Rating,
    limits: Sequence[LimitSpec],
    boilers: np.ndarray,
    bands: dict[str, tuple[FloatArray, FloatArray, FloatArray]] | None = None,
    plan_sources: Sequence[str] | None = None,
) -> Iterator[bytes]:
    """One Forecast JSON document per boiler of ``fc`` (in its batch order: ``boilers``
    of the fleet), each made when it is asked for; ``limits`` are the engineering-unit
    limits of its crossings; ``plan_sources``: per boiler the source of the voyage plan
    the forecast followed (its assumption ``voyage_plan``)."""
    crossings = Crossings(fc, limits, boilers)
    if bands is None:
        bands = engineering_bands(fc, model, rating)
    lead = fc.lead_s
    horizon = float(lead[-1])
    b = fc.mean.shape[1]
    # rows of (b, T) C-contiguous arrays, which orjson writes as lists without a detour
    # through Python floats (OPT_SERIALIZE_NUMPY; NaN as null, like a float's)
    per_signal = {
        name: tuple(np.ascontiguousarray(a.T, dtype=np.float64) for a in bands[sig])
        for sig, name in FORECAST_SIGNALS.items()
        if sig in bands
    }
    units = {name: SIGNAL_UNITS[sig] for sig, name in FORECAST_SIGNALS.items()}
    t0 = fc.t0_s.tolist()
    # the demand's 1σ move over a minute, % of the steam valve's travel (None: held)
    walk = [None] * b if fc.demand_psd is None else (100.0 * np.sqrt(60.0 * fc.demand_psd)).tolist()
    times = np.ascontiguousarray(fc.t0_s[:, None] + lead[None, :], dtype=np.float64)
    for i in range(b):
        signals = {
            name: {"unit": units[name], "mean": m[i], "lower": lo[i], "upper": hi[i]}
            for name, (m, lo, hi) in per_signal.items()
        }
        doc = {
            "schema": Forecast.SCHEMA,
            "issued_t_s": t0[i],
            "horizon_s": horizon,
            "t_s": times[i],
            "coverage": fc.band,
            "assumption": fc.assumption,
            "demand_std_1min_pct": walk[i],
            "governor_step_s": fc.governor_step_s,
            "signals": signals,
            "crossings": crossings[i],
        }
        if plan_sources is not None:
            doc["plan_source"] = plan_sources[i]
        yield orjson.dumps(doc, option=orjson.OPT_SERIALIZE_NUMPY)


class Crossings:
    """The predicted crossings of a forecast's boilers as the Forecast document's
    ``crossings`` items, made per boiler when asked (``crossings[i]``, ``i`` in the
    forecast's batch order; ``boilers``: their indices in the fleet)."""

    def __init__(self, fc: CoreForecast, limits: Sequence[LimitSpec], boilers: np.ndarray):
        self.fc = fc
        self.spec = {lim.tag: lim for lim in limits}
        self.thresholds = {lim.tag: lim.at(boilers).tolist() for lim in limits}
        self.t0 = fc.t0_s.tolist()

    def __getitem__(self, i: int) -> list[dict[str, Any]]:
        t0, out = self.t0[i], []
        for c in self.fc.crossings:
            m_s = float(c.mean_s[i])
            if math.isnan(m_s):
                continue
            early, late = float(c.early_s[i]), float(c.late_s[i])
            lim = self.spec[c.limit.name]
            out.append(
                {
                    "signal": FORECAST_SIGNALS[lim.signal],
                    "limit": c.limit.name,
                    "threshold": self.thresholds[lim.tag][i],
                    "direction": "falling" if c.limit.direction == "below" else "rising",
                    "t_s": t0 + m_s,
                    "probability": None,
                    "earliest_t_s": None if math.isnan(early) else t0 + early,
                    "latest_t_s": None if math.isnan(late) else t0 + late,
                    "text": c.describe(i),
                }
            )
        return out


def to_event(tr: Transition) -> AlarmEvent:
    """The AlarmEvent message of a core transition."""
    return AlarmEvent(
        alarm=tr.alarm,
        state=tr.state,  # type: ignore[arg-type]
        previous=tr.previous,  # type: ignore[arg-type]
        priority=tr.priority,  # type: ignore[arg-type]
        message=tr.message,
        t_s=tr.t_s,
        value=_finite(tr.value),
        limit=_finite(tr.limit),
        user=tr.user,
        comment=tr.comment,
    )


def to_status(st: Status) -> AlarmStatus:
    """The AlarmStatus (an item of an AlarmList) of a core status."""
    return AlarmStatus(
        alarm=st.alarm,
        state=st.state,  # type: ignore[arg-type]
        priority=st.priority,  # type: ignore[arg-type]
        kind=st.kind,  # type: ignore[arg-type]
        message=st.message,
        since_s=st.since_s,
        active=st.active,
        first_out=st.first_out,
        value=_finite(st.value),
        limit=_finite(st.limit),
        acked_by=st.acked_by,
        comment=st.comment,
        shelved_until_s=_finite(st.shelved_until_s),
    )


def _finite(x: float | None) -> float | None:
    return x if x is not None and math.isfinite(x) else None


def alarm_list(twin: FleetTwin, boiler: int, include_normal: bool = False) -> bytes:
    """The AlarmList of one boiler: its alarms not in normal (or all), highest first."""
    t = float(twin.state.t_s[boiler]) if twin.initialized[boiler] else 0.0
    items = [to_status(st) for st in statuses(twin.table, twin.bank, boiler, include_normal)]
    return encode(AlarmList(t_s=t, alarms=items))


class Publisher:
    """Per-boiler state and forecast publishers, and the latest documents for queries.

    ``history``: the states and the forecasts each boiler's publishers keep for
    recovering subscribers (0: plain publishers)."""

    def __init__(
        self,
        session: zenoh.Session,
        keys: KeySpace,
        boilers: list[BoilerId],
        history: tuple[int, int] = (0, 0),
    ) -> None:
        self.state_keys = [keys.state(b) for b in boilers]
        self.forecast_keys = [keys.forecast(b) for b in boilers]
        states, forecasts = history
        self.state_pubs = [declare_publisher(session, k, states) for k in self.state_keys]
        self.forecast_pubs = [declare_publisher(session, k, forecasts) for k in self.forecast_keys]
        self.latest_state: list[bytes | None] = [None] * len(boilers)
        self.latest_forecast: list[bytes | None] = [None] * len(boilers)
        self.states = self.forecasts = 0

    def states_out(self, idx: np.ndarray, docs: Iterable[bytes]) -> None:
        for i, doc in zip(idx.tolist(), docs, strict=True):
            self.latest_state[i] = doc
            self.state_pubs[i].put(doc, encoding=JSON)
        self.states += len(idx)

    def forecasts_out(
        self, idx: np.ndarray, docs: Iterable[bytes], pause: Callable[[], object] | None = None
    ) -> None:
        """``pause``: called before each document is made and sent (the forecaster waits
        there while the loop takes samples in and sends their states)."""
        it = iter(docs)
        for i in idx.tolist():
            if pause is not None:
                pause()
            doc = next(it, None)
            if doc is None:
                raise ValueError(f"{len(idx)} boilers and fewer forecast documents")
            self.latest_forecast[i] = doc
            self.forecast_pubs[i].put(doc, encoding=JSON)
        if next(it, None) is not None:
            raise ValueError(f"{len(idx)} boilers and more forecast documents")
        self.forecasts += len(idx)

    def close(self) -> None:
        for p in self.state_pubs + self.forecast_pubs:
            p.undeclare()  # type: ignore[no-untyped-call]  # untyped for plain publishers


def publish_states(
    twin: FleetTwin,
    pub: Publisher | None,
    touched: np.ndarray,
    every_s: float,
    last_state: np.ndarray,
    recorder: TwinRecorder | None,
    recorded: list[BoilerId],
    store: TwinStore | None = None,
) -> None:
    """The states of the ``touched`` boilers whose last was ``every_s`` of sensor time ago
    or more (``last_state``, updated here), published (``pub`` None: a replay, no bus),
    stored and recorded."""
    t = twin.state.t_s
    due = touched[t[touched] - last_state[touched] >= every_s]
    due = due[twin.initialized[due]]
    if not len(due):
        return
    last_state[due] = t[due]
    e = twin.estimate(due)  # row r is boiler due[r]
    eng = twin.engineering(e, due)
    status, ages = twin.quality()
    rows = np.arange(len(due))
    due_status = [status[i] for i in due]
    if pub is not None:
        docs = state_documents(t[due], twin.model, rows, e, eng, due_status, ages[due])
        pub.states_out(due, docs)
    if store is not None:
        store.states(t[due], due, twin.model.name, e, eng, due_status, twin.value.held[due])
    if recorder is not None:
        recorder.states(recorded, twin, due, e, eng, due_status)


def publish_feed_changes(
    twin: FleetTwin,
    pub: Publisher | None,
    trs: Sequence[Transition],
    recorder: TwinRecorder | None,
    recorded: list[BoilerId],
    store: TwinStore | None = None,
) -> None:
    """The states of the boilers whose COMM_LOSS changed in ``trs``, whatever their time:
    their new status (no round would publish them while their gateway is silent)."""
    changed = sorted({tr.boiler for tr in trs if tr.alarm == COMM_LOSS})
    if not changed:
        return
    idx = np.array(changed, dtype=np.int64)
    forced = np.full(twin.n, -np.inf)
    publish_states(twin, pub, idx, 0.0, forced, recorder, recorded, store)


def publish_forecasts(
    twin: FleetTwin,
    pub: Publisher | None,
    recorder: TwinRecorder | None,
    recorded: list[BoilerId],
    pause: Callable[[], object] | None = None,
    store: TwinStore | None = None,
    plans: Plans | None = None,
) -> None:
    """A forecast of every boiler started with its valves heard, its crossings handed
    to the alarms, published (``pub`` None: a replay, no bus), stored and recorded.

    ``plans``: the voyage plans the twin holds; a boiler with one that applies is
    forecast with its steam valve following it (assumption ``voyage_plan``), in a core
    call of its own after the boilers without one (one for plans whose times hold, one
    for plans that may be off in time), from the same state."""
    idx = np.flatnonzero(twin.forecastable)
    if not len(idx):
        return
    if plans is None:
        _forecast_part(twin, twin.forecast(idx), idx, pub, recorder, recorded, pause, store)
        return
    state = twin.value  # one state for the plans' lead times and the forecasts
    filt = state.filter
    steam = twin.fp.am.roles.steam
    rows, core_plans, sources, loose = plans.rows(twin, idx, filt.t_s[idx], filt.u[idx, steam])
    for part in planned_parts(idx, rows, core_plans, sources, loose):
        fc = core_forecast(
            state, twin.params, part.idx, plans=part.plans, demand_with_plan=part.loose
        )
        if part.plans is not None:
            fc = replace(fc, assumption=VOYAGE_PLAN)
        _forecast_part(twin, fc, part.idx, pub, recorder, recorded, pause, store, part.sources)


def _forecast_part(
    twin: FleetTwin,
    fc: CoreForecast,
    idx: np.ndarray,
    pub: Publisher | None,
    recorder: TwinRecorder | None,
    recorded: list[BoilerId],
    pause: Callable[[], object] | None,
    store: TwinStore | None,
    plan_sources: Sequence[str] | None = None,
) -> None:
    """One forecast of the boilers ``idx`` (sorted) out: crossings, bus, store, recording."""
    twin.set_crossings(fc, idx)
    bands = engineering_bands(fc, twin.model, twin.rating)
    if pub is not None:
        docs = forecast_documents(
            fc, twin.model, twin.rating, twin.limits, idx, bands, plan_sources
        )
        pub.forecasts_out(idx, docs, pause)
    if store is not None:
        store.forecasts(fc, bands, FORECAST_SIGNALS, idx, Crossings(fc, twin.limits, idx))
    if recorder is None:
        return
    for r, i in enumerate(idx.tolist()):
        if i >= len(recorded):
            break
        for sig in ("drum_pressure", "level_a"):
            m, lo, hi = (a[:, r] for a in bands[sig])
            name = "drum_level" if sig == "level_a" else sig
            recorder.forecast(str(recorded[i]), name, float(fc.t0_s[r]), fc.lead_s, m, lo, hi)
        for c in fc.crossings:
            if not np.isnan(c.mean_s[r]):
                recorder.crossing(str(recorded[i]), float(fc.t0_s[r]), c.describe(r))


EAGER_ALARM_BOILERS = 16
"""A twin of at most this many boilers declares every alarm key's cached publisher at
start; a larger one declares each at its first event."""


class AlarmPublisher:
    """Alarm transitions out: journaled (committed) first, then published on their keys
    (``session`` None: a replay, no bus), stored and recorded."""

    def __init__(
        self,
        session: zenoh.Session | None,
        keys: KeySpace,
        boilers: list[BoilerId],
        journal: Journal | None,
        recorder: TwinRecorder | None,
        recorded: list[BoilerId],
        history: int = 0,
        alarm_tags: Sequence[str] = (),
        store: TwinStore | None = None,
    ) -> None:
        self._session, self._keys, self._boilers = session, keys, boilers
        self._store = store
        self._names = [str(b) for b in boilers]
        self._journal, self._recorder, self._recorded = journal, recorder, recorded
        self._history = history
        # one publisher per alarm key, declared at its first event (a fleet's boilers have
        # some forty alarms each, most of which never change)
        self._pubs: dict[str, Any] = {}
        if session is not None and history > 0 and len(boilers) <= EAGER_ALARM_BOILERS:
            # a vessel's twin declares every alarm key's publisher now: a subscriber ashore
            # knows them all before any cut, and their heartbeat after one tells it what it
            # missed (a publisher first declared during a cut is found only by zenoh's
            # late-publisher detection, which missed one in about five runs here)
            for b in boilers:
                for tag in alarm_tags:
                    self._publisher(self._keys.alarm(b, tag))
        self.published = 0

    def __call__(self, trs: Sequence[Transition]) -> list[tuple[str, AlarmEvent]]:
        """Journal the transitions, then publish them; the (key, event) pairs published."""
        if not trs:
            return []
        if self._journal is not None:
            pairs = self._journal.record_all(self._names, trs)
        else:
            pairs = [(self._names[tr.boiler], to_event(tr)) for tr in trs]
        outgoing = []
        for (name, ev), tr in zip(pairs, trs, strict=True):
            key = self._keys.alarm(self._boilers[tr.boiler], ev.alarm)
            if self._session is not None:
                self._publisher(key).put(encode(ev), encoding=JSON)
            outgoing.append((key, ev))
            if self._recorder is not None and tr.boiler < len(self._recorded):
                self._recorder.alarm(
                    name, ev.t_s, ev.alarm, ev.state, ev.previous, ev.priority, ev.message
                )
        if self._store is not None:
            self._store.alarms([tr.boiler for tr in trs], [ev for _, ev in pairs])
        self.published += len(outgoing)
        return outgoing

    def _publisher(self, key: str) -> Any:
        pub = self._pubs.get(key)
        if pub is None:
            if self._session is None:
                raise RuntimeError("alarm publisher without a bus: no publishers")
            if self._history > 0:  # rare events: a heartbeat every period, not sporadic
                pub = declare_cached_publisher(
                    self._session, key, history=self._history, sporadic=False
                )
            else:
                pub = declare_publisher(self._session, key, 0)
            self._pubs[key] = pub
        return pub

    def close(self) -> None:
        for pub in self._pubs.values():
            pub.undeclare()
        self._pubs.clear()
