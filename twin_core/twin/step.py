"""The twin of a fleet as a pure step: a frozen ``TwinState``, sensor samples in, a round
of the filter, diagnostics and alarms out.

    params = twin_params(n, config)           built once: filter, diagnostics, alarm table
    state = initial_state(params)
    state, update = step(state, samples, params)   offer, then advance
    state, codes = offer(state, samples, params)    twin_core.twin.stream: time order,
                                                    duplicates, lateness, gaps
    state, update = advance(state, params)    released samples → rounds of the Kalman filter
                                              (twin_core.twin.estimation), the boilers in
                                              one batched step; then each round's
                                              diagnostics and alarms (or, deferred,
                                              diagnose_pending after the states are out)
    state, tr = command(state, params, ...)   an operator's action on one alarm
    fc = forecast(state, params, ...)         twin_core.twin.forecast from the estimates

Every function returns a new state and leaves the one it was given as it was; a field it
does not change is the same object in both. ``twin_core.twin.fleet.FleetTwin`` holds one
state and calls these.

Samples are grouped into *rounds*: the k-th distinct measurement time of each boiler in a
release goes into round k, so one filter step (predict to each boiler's own time, take in
its valves, update with its measurements) serves the whole fleet, and a boiler with no
sample in a round stays where it is (a round with samples for at most ROWS_STEPPED_ALONE
of the fleet steps those boilers' rows only). A sample whose value is unusable (NaN: the
gateway flagged it bad or out of range) still counts for the sequence bookkeeping but does
not update the estimate.

A boiler is initialized at its first released samples: each state that a signal measures
directly starts from that measurement, the others from the model's default, with the
tuning's prior covariance (started again at the first usable sample of a valve or a
directly measured signal its first samples lacked: ``_complete_start``); a signal not
heard since is as old as the boiler's start. Its status is ``initializing`` until
``settle_s`` of sensor time has passed, ``degraded`` while a measured signal is stale,
``stale`` when every measured signal is.

The stream aligner (twin_core.twin.stream.StreamAligner) keeps its bookkeeping inside
itself; the state holds one as a value, and ``offer``/``advance`` take the new one its
``offered``/``released`` return (which copy only the arrays they change).

No clock and no I/O: time is the samples' own, as everywhere in the core.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, fields, replace

import numpy as np

from twin_core.model import discretize
from twin_core.model.instruments import default_rating, default_specs
from twin_core.model.models import Model, get_model
from twin_core.model.rating import SIGNALS, VARIABLE, Rating, to_model
from twin_core.model.terms import FloatArray
from twin_core.twin import alarms as al
from twin_core.twin import diagnostics as dg
from twin_core.twin import estimation as est
from twin_core.twin.augmented import INPUT_SIGNALS, MEASURED, with_step
from twin_core.twin.demand import DemandParams, DemandState
from twin_core.twin.demand import observe as observe_demand
from twin_core.twin.demand import psd as demand_psd
from twin_core.twin.estimation import FilterState, Innovations, Measurements
from twin_core.twin.forecast import GOVERNOR_STEP_S, Forecast, InputPlan, Limit, default_governors
from twin_core.twin.forecast import forecast as forecast_of
from twin_core.twin.resume import Learned, Restart, merge_rows
from twin_core.twin.stream import StreamAligner, StreamPolicy

SYSTEM_CONDITIONS: tuple[str, ...] = (
    "feed.silent_s",
    "system.journal_fault",
    "feed.jumping_streams",
)
"""Conditions the shell tells the twin (``watch``), after the diagnostics' own."""
CONDITIONS: tuple[str, ...] = (*dg.CONDITIONS, *SYSTEM_CONDITIONS)
"""Every condition value an alarm may compare: the diagnostics', then the system's."""
COMM_LOSS = "COMM_LOSS"
"""The alarm of a lost feed: while active, the boiler is stale and predicts nothing."""

STATUS = ("initializing", "ok", "degraded", "stale")

ROWS_STEPPED_ALONE = 0.5
"""A filter round with samples for at most this share of the fleet steps those boilers
only (the rest of a round's cost would go to boilers it leaves where they are)."""

Plan = Mapping[str, tuple[Sequence[float], Sequence[float]]]
"""A what-if plan: valve signal → (lead times [s], positions [%]), piecewise constant."""


@dataclass(frozen=True)
class LimitSpec:
    """An alarm limit on a signal in engineering units, for forecast crossings."""

    tag: str
    signal: str
    value: float | FloatArray  # one for the fleet, or one per boiler
    direction: str  # "below" | "above"

    def at(self, boilers: np.ndarray) -> FloatArray:
        """The limit of each of ``boilers`` (indices into the fleet)."""
        v = np.asarray(self.value, dtype=np.float64)
        out: FloatArray = np.full(len(boilers), float(v)) if v.ndim == 0 else v[boilers]
        return out


def default_limits(rating: Rating) -> tuple[LimitSpec, ...]:
    """Level and pressure limits a forecast watches (engineering units, from the rating).

    Level: low −150 mm and low-low −250 mm, first- and second-stage high +150 / +250 mm,
    as fractions of the ±span the rating gives; pressure: high at 108 % and low at 85 % of
    the nominal working pressure.
    """
    span, p = rating.level_span_mm, rating.nominal_pressure_bar_g
    return (
        LimitSpec("level_low_low", "level_a", -0.5 * span, "below"),
        LimitSpec("level_low", "level_a", -0.3 * span, "below"),
        LimitSpec("level_high", "level_a", 0.3 * span, "above"),
        LimitSpec("level_high_high", "level_a", 0.5 * span, "above"),
        LimitSpec("pressure_high", "drum_pressure", 1.08 * p, "above"),
        LimitSpec("pressure_low", "drum_pressure", 0.85 * p, "below"),
    )


@dataclass(frozen=True)
class TwinConfig:
    """What the twin of a fleet is configured with; every field has a sensible default."""

    model: str = "seed"
    dt_s: float = 0.1  # the discretization cached for the filter's usual step
    lateness_s: float = 0.2
    stale_after_s: float = 2.0
    max_future_s: float = 60.0
    settle_s: float = 5.0
    horizon_s: float = 600.0
    forecast_step_s: float = 5.0
    band: float = 0.9
    limits: tuple[LimitSpec, ...] | None = None  # None: the alarm set's, else defaults
    alarms: bool = True  # diagnostics and alarms (twin_core.twin.diagnostics, .alarms)
    rating: Rating | None = None  # None: the model's default rating
    # overrides of the model's nominal set: a value for every boiler, or one per boiler
    coeffs: tuple[tuple[str, float | tuple[float, ...]], ...] = ()
    # the coefficients were fitted to the boilers (twin_core.model.calibrate): the
    # diagnostics start from them (twin_core.twin.diagnostics.params); one or per boiler
    calibrated: bool | tuple[bool, ...] = False
    alarm_set: al.AlarmSet | None = None  # None: the model's builtin alarm set
    # the forecast's bands carry the steam demand's movement, learned per boiler
    # (twin_core.twin.demand); False: the demand holds over the horizon
    forecast_demand: bool = True
    demand: DemandParams = field(default_factory=DemandParams)

    def __post_init__(self) -> None:
        for name in ("dt_s", "horizon_s", "forecast_step_s", "settle_s"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0) or (v == 0 and name != "settle_s"):
                raise ValueError(f"twin config {name} must be a positive number, got {v}")
        if not 0.0 < self.band < 1.0:
            raise ValueError(f"twin config band must be in (0, 1), got {self.band}")
        get_model(self.model)


@dataclass(frozen=True)
class Update:
    """What one ``advance`` changed: the boilers whose estimate moved, and what it saw."""

    boilers: np.ndarray  # indices of boilers updated by at least one sample
    rounds: int
    innovations: tuple[Innovations, ...]
    samples: int
    transitions: tuple[al.Transition, ...] = ()


@dataclass(frozen=True)
class Counters:
    """Counts of what the filter did with the released samples (the aligner counts the
    verdicts), for the service's report."""

    unusable: int = 0  # accepted but without a value (flagged bad / out of range / NaN)
    applied: int = 0
    gated: int = 0
    excluded: int = 0  # samples of sensors diagnosed faulty, left out of the estimate
    rounds: int = 0
    diagnosed: int = 0  # diagnostics ticks: a round, or the two parts of a scan joined


@dataclass(frozen=True)
class Samples:
    """Arriving sensor samples as arrays, in arrival order (value NaN: received but
    unusable); ``signal`` indexes twin_core.model.rating.SIGNALS."""

    boiler: np.ndarray
    signal: np.ndarray
    t_s: FloatArray
    seq: np.ndarray
    value: FloatArray
    source: np.ndarray | None = None  # the gateway's (stream.StreamAligner.source_code)
    epoch: np.ndarray | None = None  # the gateway's boot


@dataclass(frozen=True)
class Tick:
    """What the diagnostics of one filter round take, kept as it was after the round."""

    t: float  # the fleet's time: the round's latest sample
    values: FloatArray  # (b, signals) engineering units, NaN: none or unusable
    arrived: np.ndarray  # (b, signals)
    inn: Innovations
    state: FilterState
    age: FloatArray  # (b, signals) sensor-time age of each signal's last sample

    def joins(self, t_s: FloatArray, boiler: np.ndarray) -> bool:
        """Whether a round of these samples can be diagnosed with this one: all of this
        round's time, on boilers it did not touch (one scan of the fleet that came in
        two drains)."""
        return bool((t_s == self.t).all() and not self.arrived[boiler].any())

    def merged(self, later: Tick) -> Tick:
        """This round and a later one that ``joins`` it, as the one round both would
        have made had their samples come together: each boiler's rows from the round
        that touched it, the state and ages after the later one."""
        rows = np.asarray(later.arrived.any(axis=1))[:, None]  # every array picked is (b, k)

        def pick(a: np.ndarray, b: np.ndarray) -> np.ndarray:
            return np.where(rows, b, a)

        mine, theirs = self.inn, later.inn
        inn = Innovations(
            mine.signals,
            pick(mine.nu, theirs.nu),
            pick(mine.S, theirs.S),
            pick(mine.nis, theirs.nis),
            pick(mine.present, theirs.present),
            pick(mine.accepted, theirs.accepted),
            pick(mine.reacquired, theirs.reacquired),
        )
        return Tick(
            later.t,
            pick(self.values, later.values),
            self.arrived | later.arrived,
            inn,
            later.state,
            later.age,
        )


@dataclass(frozen=True)
class TwinParams:
    """What the twin of a fleet of ``n`` boilers is built from once (``twin_params``):
    the filter's, the diagnostics' and the alarms' parameters, the forecast limits."""

    config: TwinConfig
    n: int
    model: Model
    rating: Rating
    sensor_std: Mapping[str, float]  # noise and quantization, engineering units
    fp: est.FilterParams
    fp_forecast: est.FilterParams  # fp discretized at the forecast's governor step
    policy: StreamPolicy
    table: al.AlarmTable
    dp: dg.DiagnosticParams
    limits: tuple[LimitSpec, ...]  # engineering units, as configured
    model_limits: tuple[Limit, ...]  # the same in model units, per boiler
    alarm_cols: np.ndarray  # column of each of table.signals in CONDITIONS
    measured_cols: np.ndarray  # column of each MEASURED signal in SIGNALS
    direct: Mapping[int, int]  # state index → the signal that measures it directly
    inputs: Mapping[int, int]  # input index → its valve signal
    # the filter parameters of the boilers last asked for by ``rows_params`` (a round and
    # the states it publishes ask for the same ones): a memo, not state
    _rows_memo: list[tuple[bytes, est.FilterParams]] = field(
        default_factory=list, compare=False, repr=False
    )

    def rows_params(self, rows: np.ndarray) -> est.FilterParams:
        """The filter parameters of the boilers ``rows``, remembered for the next ask."""
        key = rows.tobytes()
        memo = self._rows_memo[:1]
        if not memo or memo[0][0] != key:
            memo = [(key, _subset_params(self.fp, rows))]
            self._rows_memo[:] = memo
        return memo[0][1]


def twin_params(n_boilers: int, config: TwinConfig | None = None) -> TwinParams:
    """The parameters of the twin of ``n_boilers`` boilers configured by ``config``."""
    if n_boilers < 1:
        raise ValueError(f"a twin serves at least one boiler, got {n_boilers}")
    cfg = config or TwinConfig()
    model = get_model(cfg.model)
    rating = cfg.rating or default_rating(model.name)
    specs = {s.signal: s for s in default_specs(rating)}
    sensor_std = est.sensor_std(rating)
    for name, v in (*cfg.coeffs, ("calibrated", cfg.calibrated)):
        if isinstance(v, tuple) and len(v) != n_boilers:
            raise ValueError(f"{name}: {len(v)} values for {n_boilers} boilers")
    fp = est.filter_params(
        model,
        batch=n_boilers,
        coeffs={k: np.array(v) for k, v in cfg.coeffs} or None,
        ratings=rating,
        sensor_std=sensor_std,
        dt_s=cfg.dt_s,
    )
    alarm_set = cfg.alarm_set or al.builtin_alarm_set(model.name)
    table = al.alarm_table(alarm_set, n_boilers, CONDITIONS)
    if cfg.limits is not None:
        limits = cfg.limits
    elif cfg.alarms:
        limits = _alarm_limits(table)
    else:
        limits = default_limits(rating)
    var = VARIABLE[model.name]
    return TwinParams(
        config=cfg,
        n=n_boilers,
        model=model,
        rating=rating,
        sensor_std=sensor_std,
        fp=fp,
        fp_forecast=replace(fp, am=with_step(fp.am, GOVERNOR_STEP_S)),
        policy=StreamPolicy(cfg.lateness_s, cfg.stale_after_s, cfg.max_future_s),
        table=table,
        dp=dg.diagnostic_params(fp, tuple(specs.values()), rating, calibrated=cfg.calibrated),
        limits=limits,
        model_limits=tuple(_model_limit(model, rating, n_boilers, lim) for lim in limits),
        alarm_cols=np.array([CONDITIONS.index(c) for c in table.signals], dtype=np.int64),
        measured_cols=np.array([SIGNALS.index(s) for s in MEASURED], dtype=np.int64),
        # states that one signal measures directly start from it
        direct={
            model.states.index(var[s]): SIGNALS.index(s)
            for s in ("drum_pressure", "level_a")
            if var[s] in model.states
        },
        inputs={model.inputs.index(var[s]): SIGNALS.index(s) for s in INPUT_SIGNALS},
    )


@dataclass(frozen=True)
class TwinState:
    """Everything the twin of a fleet knows, arrays over the boilers (b, …).

    aligner: the samples' time order and quality (held as a value: the functions here
    change a copy); filter: the estimate; initialized (b,) and since_s (b,) the sensor
    time of each boiler's first sample (NaN: none yet); diagnostics: the detectors'
    memory; bank: every alarm; exclude (b, signals): sensors diagnosed faulty, left out
    of the estimate; crossing_abs (b, len(dg.FORECAST_LIMITS)): when the last forecast
    crosses each limit (sensor time, NaN: it does not); pending: a round whose
    diagnostics were deferred; counters; system: what the shell saw of the feed and
    the journal at its last ``watch`` (wall-clock facts the samples cannot tell); held and
    secured: the last judgement's condition values, which a ``watch`` judges again with
    the new system values; restart: what a restarted twin resumes from
    (twin_core.twin.resume); demand: how each boiler's steam demand has moved
    (twin_core.twin.demand), for the forecast's bands.
    """

    aligner: StreamAligner
    filter: FilterState
    initialized: np.ndarray
    since_s: FloatArray
    diagnostics: dg.DiagnosticState
    bank: al.AlarmBank
    exclude: np.ndarray
    crossing_abs: FloatArray
    pending: Tick | None
    counters: Counters
    system: FloatArray  # (b, len(SYSTEM_CONDITIONS)) the shell's last watch, NaN: none yet
    held: FloatArray  # (b, len(CONDITIONS)) the condition values of the last judgement
    secured: np.ndarray  # (b,) whether each boiler was secured at the last judgement
    restart: Restart
    demand: DemandState


FIELDS = tuple(f.name for f in fields(TwinState))


def initial_state(params: TwinParams) -> TwinState:
    """No boiler heard from: every estimate at the model's default, every alarm normal."""
    p, n, model = params, params.n, params.model
    x0 = np.tile([model.default_initial[s] for s in model.states], (n, 1))
    u0 = np.tile([model.operating_u.get(u, 0.5) for u in model.inputs], (n, 1))
    return TwinState(
        aligner=StreamAligner(n, len(SIGNALS), p.policy),
        filter=est.initial_state(p.fp, 0.0, x0, u0),
        initialized=np.zeros(n, dtype=bool),
        since_s=np.full(n, np.nan),
        diagnostics=dg.initial_state(p.dp, 0.0),
        bank=al.initial_bank(p.table, 0.0),
        exclude=np.zeros((n, len(SIGNALS)), dtype=bool),
        crossing_abs=np.full((n, len(dg.FORECAST_LIMITS)), np.nan),
        pending=None,
        counters=Counters(),
        system=np.full((n, len(SYSTEM_CONDITIONS)), np.nan),
        held=np.full((n, len(CONDITIONS)), np.nan),
        secured=np.zeros(n, dtype=bool),
        restart=Restart.none(n, len(SIGNALS)),
        demand=DemandState.empty(n),
    )


# -- samples in ----------------------------------------------------------------------------


def offer(state: TwinState, samples: Samples, params: TwinParams) -> tuple[TwinState, np.ndarray]:
    """Take arriving samples, in arrival order; their verdict codes (stream.CODES)."""
    s = samples
    aligner, codes = state.aligner.offered(
        s.boiler, s.signal, s.t_s, s.seq, s.value, s.source, s.epoch
    )
    return replace(state, aligner=aligner), codes


def step(
    state: TwinState, samples: Samples, params: TwinParams, *, defer_diagnostics: bool = False
) -> tuple[TwinState, Update]:
    """Offer the samples, then ``advance``: what the lateness window releases, applied."""
    state, _ = offer(state, samples, params)
    return advance(state, params, defer_diagnostics=defer_diagnostics)


def advance(
    state: TwinState, params: TwinParams, *, defer_diagnostics: bool = False
) -> tuple[TwinState, Update]:
    """Apply every sample the lateness window releases, in rounds of the filter.

    defer_diagnostics: leave the last round's diagnostics and alarms for
    ``diagnose_pending`` (a service publishes the new estimates first); the next
    ``advance`` runs them first if nobody did, so every round is diagnosed, in order,
    before the next round's samples are applied. One exception: a next round all at
    the waiting round's time, on boilers it did not touch (the rest of a scan of the
    fleet), is diagnosed together with it, as the one round both would have been had
    their samples come in one drain.
    """
    aligner, rel = state.aligner.released()
    state = replace(state, aligner=aligner)
    t, b, j, v = rel.t_s, rel.boiler, rel.signal, rel.value
    pending = state.pending
    # the rest of a scan whose first part's diagnostics wait joins them; otherwise
    # the waiting round is diagnosed before these samples are applied
    joining = defer_diagnostics and pending is not None and len(rel) > 0 and pending.joins(t, b)
    earlier: tuple[al.Transition, ...] = ()
    if not joining:
        state, earlier = diagnose_pending(state, params)
    if not len(rel):
        return state, Update(np.zeros(0, dtype=np.int64), 0, (), 0, earlier)
    if t.min() == t.max():  # the usual release: one time, one round
        rnd = np.zeros(len(t), dtype=np.int64)
    else:
        # round of each sample: the rank of its time among its boiler's distinct times
        order = np.lexsort((t, b))
        t, b, j, v = t[order], b[order], j[order], v[order]
        new_group = np.ones(len(t), dtype=bool)
        new_group[1:] = (b[1:] != b[:-1]) | (t[1:] != t[:-1])
        group = np.cumsum(new_group) - 1
        first_of_boiler = np.ones(len(t), dtype=bool)
        first_of_boiler[1:] = b[1:] != b[:-1]
        boiler_start = np.maximum.accumulate(np.where(first_of_boiler, group, 0))
        rnd = group - boiler_start
    inns = []
    transitions: list[al.Transition] = list(earlier)
    last = int(rnd.max())
    for r in range(last + 1):
        sel = rnd == r
        diagnose = r < last or not defer_diagnostics
        state, inn, trs = _round(state, params, b[sel], j[sel], t[sel], v[sel], diagnose)
        inns.append(inn)
        transitions += trs
    counters = replace(state.counters, rounds=state.counters.rounds + len(inns))
    touched = np.zeros(params.n, dtype=bool)
    touched[b] = True
    update = Update(np.flatnonzero(touched), len(inns), tuple(inns), len(rel), tuple(transitions))
    return replace(state, counters=counters), update


def _round(
    state: TwinState,
    params: TwinParams,
    b: np.ndarray,
    j: np.ndarray,
    t: FloatArray,
    v: FloatArray,
    diagnose: bool,
) -> tuple[TwinState, Innovations, list[al.Transition]]:
    """One round of the filter over samples (b, j, t, v), at most one time per boiler;
    then its diagnostics, or the round kept as pending."""
    n = params.n
    values = np.full((n, len(SIGNALS)), np.nan)
    values[b, j] = v
    arrived = np.zeros((n, len(SIGNALS)), dtype=bool)
    arrived[b, j] = True
    times = state.filter.t_s.copy()
    times[b] = t
    fresh = np.zeros(n, dtype=bool)
    fresh[b] = True
    fresh &= ~state.initialized
    if fresh.any():
        state = _start(state, params, fresh, times, values, b, j)
    state = _complete_start(state, params, fresh, times, values)
    # a sensor the diagnostics found faulty does not update the estimate
    usable = dg.measurable(params.dp, values)
    present = usable & ~state.exclude
    rows = np.unique(b)
    if len(rows) <= ROWS_STEPPED_ALONE * n:
        # only the boilers with samples: the others would stay where they are anyway
        fp = params.rows_params(rows)
        meas = Measurements.from_engineering(fp, values[rows], present[rows])
        sub, inn_rows = est.step(state.filter.rows(rows), meas, fp, times[rows])
        filt = state.filter.with_rows(rows, sub)
        inn = Innovations.scatter(n, rows, inn_rows)
    else:
        meas = Measurements.from_engineering(params.fp, values, present)
        filt, inn = est.step(state.filter, meas, params.fp, times)
    c = state.counters
    counters = replace(
        c,
        unusable=c.unusable + int(np.count_nonzero(arrived & ~usable)),
        applied=c.applied + int(np.count_nonzero(inn.present)),
        gated=c.gated + int(np.count_nonzero(inn.present & ~inn.accepted)),
        excluded=c.excluded + int(np.count_nonzero(usable & state.exclude)),
    )
    # the demand learns from steam-valve samples only: a boiler's held valve before its
    # first sample is the model's placeholder, and a jump from it is no demand
    steam = params.fp.am.roles.steam
    sampled = rows[present[rows, params.inputs[steam]]]
    demand = observe_demand(
        state.demand,
        params.config.demand,
        sampled,
        times[sampled],
        filt.u[sampled, steam],
        params.fp.input_var[sampled, steam],
    )
    state = replace(state, filter=filt, counters=counters, demand=demand)
    if not params.config.alarms:
        return state, inn, []
    at = float(t.max())
    # a signal not heard since its boiler started is as old as the boiler's start
    age = np.maximum(at - np.fmax(_last_heard(state), state.since_s[:, None]), 0.0)
    tick = Tick(at, values, arrived, inn, filt, age)
    if not diagnose:
        pending = tick if state.pending is None else state.pending.merged(tick)
        return replace(state, pending=pending), inn, []
    state, trs = _diagnose(state, params, tick)
    return state, inn, trs


def diagnose_pending(
    state: TwinState, params: TwinParams
) -> tuple[TwinState, tuple[al.Transition, ...]]:
    """The diagnostics and alarms of a round that ``advance`` deferred, if any (the
    state itself, unchanged, if none)."""
    tick = state.pending
    if tick is None:
        return state, ()
    state, trs = _diagnose(replace(state, pending=None), params, tick)
    return state, tuple(trs)


def _diagnose(
    state: TwinState, params: TwinParams, tick: Tick
) -> tuple[TwinState, list[al.Transition]]:
    """Diagnostics and alarms at fleet time t after a round of the filter."""
    t, values, arrived, inn, age = tick.t, tick.values, tick.arrived, tick.inn, tick.age
    x = dg.tick_inputs(
        t,
        params.fp,
        tick.state,
        inn,
        values,
        arrived,
        age,
        crossing_s=np.maximum(state.crossing_abs - t, 0.0),
    )
    ds, out = dg.step(state.diagnostics, x, params.dp)
    # a boiler not heard from yet is not judged: its alarms stay as they are; nor one
    # warming up after a fresh start at a restart, but for its transmitters' readings
    judged = state.initialized & (tick.state.t_s >= state.restart.judge_from_s)
    held = np.where(judged[:, None], out.values, np.where(_DIRECT, out.values, np.nan))
    held = np.where(state.initialized[:, None], held, np.nan)
    system = _with_jumps(state, state.system)
    values = np.concatenate([held, system], axis=1)[:, params.alarm_cols]
    bank, trs = al.evaluate(params.table, state.bank, values, t, out.secured)
    counters = replace(state.counters, diagnosed=state.counters.diagnosed + 1)
    new = replace(
        state,
        diagnostics=ds,
        exclude=out.exclude,
        bank=bank,
        counters=counters,
        held=held,
        secured=out.secured,
    )
    return new, trs


def watch(
    state: TwinState, params: TwinParams, silent_s: FloatArray, journal_fault: bool, t_s: float
) -> tuple[TwinState, list[al.Transition]]:
    """The system alarms judged on what the shell sees in wall-clock time: ``silent_s``
    (b,) the seconds since each boiler's gateway was last heard (inf: its liveliness
    token is gone), ``journal_fault`` whether alarm transitions are waiting for a disk.

    The samples cannot tell these (a dead gateway stops sensor time with it), so the
    shell calls this on a wall-clock tick; every other condition is judged again at its
    last value (``held``), at ``t_s``, the fleet's latest sensor time."""
    silent = np.asarray(silent_s, dtype=np.float64)
    journal = np.full(params.n, 1.0 if journal_fault else 0.0)
    system = _with_jumps(state, np.column_stack([silent, journal, np.full(params.n, np.nan)]))
    values = np.concatenate([state.held, system], axis=1)[:, params.alarm_cols]
    bank, trs = al.evaluate(params.table, state.bank, values, t_s, state.secured)
    return replace(state, system=system, bank=bank), trs


def _with_jumps(state: TwinState, system: FloatArray) -> FloatArray:
    """``system`` with each heard boiler's count of streams that keep jumping (the
    aligner's ``jumping``: seq or time corrected again and again) in its column."""
    out = system.copy()
    jumping = state.aligner.jumping.sum(axis=1).astype(np.float64)
    out[:, SYSTEM_CONDITIONS.index("feed.jumping_streams")] = np.where(
        state.initialized, jumping, np.nan
    )
    return out


def offline_values(values: FloatArray) -> FloatArray:
    """The diagnostics' condition values (b, len(dg.CONDITIONS)) with the system's unknown
    (NaN), in the order of CONDITIONS: an offline run has no feed or journal to watch."""
    unknown = np.full((values.shape[0], len(SYSTEM_CONDITIONS)), np.nan)
    return np.concatenate([values, unknown], axis=1)


def comm_lost(state: TwinState, params: TwinParams) -> np.ndarray:
    """(b,) the boilers whose feed is lost (their COMM_LOSS alarm is active)."""
    tags = params.table.alarms.tags
    if COMM_LOSS not in tags:
        return np.zeros(params.n, dtype=bool)
    lost: np.ndarray = state.bank.active[:, tags.index(COMM_LOSS)]
    return lost


_DIRECT = np.isin(np.array(dg.CONDITIONS), ("level_a", "level_b", "drum_pressure"))
"""The condition values that are a transmitter's own reading: judged in a warm-up too."""


_VALVES = np.array([SIGNALS.index(s) for s in INPUT_SIGNALS])


def forecastable(state: TwinState) -> np.ndarray:
    """(b,) the boilers whose forecast means something: started, and every valve heard
    (before a valve's first sample the filter holds the model's placeholder, 50 %, and a
    forecast from it would be the placeholder's future, its crossings false)."""
    heard = np.isfinite(_last_heard(state)[:, _VALVES]).all(axis=1)
    out: np.ndarray = state.initialized & heard
    return out


def _last_heard(state: TwinState) -> FloatArray:
    """(b, signals) the sensor time of each signal's last sample, the samples before a
    restart moved on by the twin's downtime (twin_core.twin.resume)."""
    out: FloatArray = np.fmax(state.aligner.last_t, state.restart.heard_s)
    return out


def _start(
    state: TwinState,
    params: TwinParams,
    fresh: np.ndarray,
    times: FloatArray,
    values: FloatArray,
    b: np.ndarray,
    j: np.ndarray,
) -> TwinState:
    """The ``fresh`` boilers started at their first samples (b, j) at ``times``: resumed
    from a snapshot after a restart where it fits (twin_core.twin.resume), else
    initialized from the samples."""
    al = state.aligner
    n = params.n
    # each boiler's stream: the one all of its samples here come from (−1: they disagree)
    owner, epoch = np.full(n, -1, dtype=np.int64), np.full(n, -1, dtype=np.int64)
    owner[b], epoch[b] = al.owner[b, j], al.epoch[b, j]
    split = np.zeros(n, dtype=bool)
    split[b] = (al.owner[b, j] != owner[b]) | (al.epoch[b, j] != epoch[b])
    owner[split] = -1
    lr = state.restart.learned
    restart, resume = state.restart.start(fresh, times, owner, epoch)
    if not restart.waiting.any():  # every boiler started: the snapshot is done with
        restart = replace(restart, learned=None)
    state = replace(state, restart=restart)
    if lr is not None and resume.any():
        # the twin's downtime is no evidence of a sensor frozen: its last change moves on
        # by the gap, as its last sample does (Restart.start)
        gap = np.where(resume, times - lr.filter.t_s, 0.0)[:, None]
        sensors = lr.diagnostics.sensors
        sensors = replace(sensors, changed_at_s=sensors.changed_at_s + gap)
        learned = replace(lr.diagnostics, sensors=sensors)
        state = replace(
            state,
            filter=merge_rows(resume, lr.filter, state.filter),
            diagnostics=merge_rows(resume, learned, state.diagnostics),
            exclude=merge_rows(resume, lr.exclude, state.exclude),
            initialized=state.initialized | resume,
            since_s=merge_rows(resume, lr.since_s, state.since_s),
        )
        present = dg.measurable(params.dp, values) & ~state.exclude
        state = _initialize(state, params, resume, times, values, present, resumed=True)
    init = fresh & ~resume
    if init.any():
        present = dg.measurable(params.dp, values) & ~state.exclude
        state = _initialize(state, params, init, times, values, present)
    return state


def _complete_start(
    state: TwinState, params: TwinParams, fresh: np.ndarray, times: FloatArray, values: FloatArray
) -> TwinState:
    """Boilers started from samples that lacked a signal the start takes (a valve, or a
    transmitter measuring a state directly), started again at the first usable sample
    of it. A twin started in mid-voyage may first hear a boiler on a scan of its fast
    signals only (the valves come every fifth scan), or on part of a scan: the valve
    positions or the state began at the model's defaults, far off, and the filter,
    wrong for the scans until the late sample, reads as a step of the pressure
    (PT_BIAS on every boiler at a cold start). Only within ``settle_s`` of the boiler's
    start, which stays where it was (a valve bad for an hour and then repaired does not
    throw away what the filter learned); a boiler resumed from a snapshot, or one that
    has had a usable sample of each, is left as it is. The diagnostics tell which
    signals have had one: without them (``alarms`` off) nothing is started again."""
    if not params.config.alarms:
        return state
    never = np.isnan(state.diagnostics.sensors.last)  # no usable sample diagnosed yet
    late = np.zeros(params.n, dtype=bool)
    for col in (*params.direct.values(), *params.inputs.values()):
        late |= never[:, col] & np.isfinite(values[:, col])
    late &= state.initialized & ~fresh & ~state.restart.resumed
    late &= times - state.since_s < params.config.settle_s
    if not late.any():
        return state
    present = dg.measurable(params.dp, values) & ~state.exclude
    since = state.since_s
    return replace(_initialize(state, params, late, times, values, present), since_s=since)


def _initialize(
    state: TwinState,
    params: TwinParams,
    fresh: np.ndarray,
    times: FloatArray,
    values: FloatArray,
    present: np.ndarray,
    *,
    resumed: bool = False,
) -> TwinState:
    """The ``fresh`` boilers started at their first samples (see the module docstring).
    ``resumed``: boilers resumed from a snapshot, whose filter state is the snapshot's:
    their states start from the samples all the same (the filter's prediction over the
    twin's downtime, with the valves held while the plant's governors acted, may be far
    off: 350 mm of level over 38 s in a process test), their disturbance estimates and
    the disturbances' covariance are kept, and so is their start."""
    fp, model = params.fp, params.model
    model_values = fp.gain * values + fp.offset
    x = np.tile([model.default_initial[s] for s in model.states], (params.n, 1))
    for i, col in params.direct.items():
        x[:, i] = np.where(present[:, col], model_values[:, col], x[:, i])
    u = state.filter.u.copy()
    for i, col in params.inputs.items():
        u[:, i] = np.where(present[:, col], model_values[:, col], u[:, i])
    if resumed:
        n = fp.am.n
        P0 = np.tile(np.diag(np.square(fp.tuning.prior_std)), (params.n, 1, 1))
        P0[:, n:, n:] = state.filter.P[:, n:, n:]
        init = est.initial_state(fp, times, x, u, disturbances=state.filter.s[:, n:], P0=P0)
        return replace(state, filter=FilterState.where(fresh, init, state.filter))
    init = est.initial_state(fp, times, x, u)
    return replace(
        state,
        filter=FilterState.where(fresh, init, state.filter),
        initialized=state.initialized | fresh,
        since_s=np.where(fresh, times, state.since_s),
    )


# -- alarms --------------------------------------------------------------------------------


def command(
    state: TwinState,
    params: TwinParams,
    boiler: int,
    alarm: str,
    action: str,
    user: str,
    comment: str | None = None,
    shelve_s: float | None = None,
) -> tuple[TwinState, al.Transition]:
    """An operator's action on one alarm at the boiler's time; AlarmError if refused."""
    t = float(state.filter.t_s[boiler]) if state.initialized[boiler] else 0.0
    bank, tr = al.command(
        params.table, state.bank, boiler, alarm, action, user, t, comment, shelve_s
    )
    return replace(state, bank=bank), tr


def restore(state: TwinState, params: TwinParams, rows: Sequence[al.Restored]) -> TwinState:
    """Alarm states from a journal (the last transition of each alarm)."""
    return replace(state, bank=al.restore(params.table, rows, 0.0))


def learned_of(state: TwinState) -> Learned:
    """What the twin has learned of each boiler, for a snapshot (twin_core.twin.resume);
    a boiler still waiting after a restart keeps what its snapshot held."""
    al = state.aligner
    latest = np.argmax(al.last_t, axis=1)  # each boiler's stream: its latest sample's
    rows = np.arange(len(latest))
    now = Learned(
        filter=state.filter,
        diagnostics=state.diagnostics,
        exclude=state.exclude,
        initialized=state.initialized,
        since_s=state.since_s,
        last_t=_last_heard(state),
        source=al.owner[rows, latest].copy(),
        epoch=al.epoch[rows, latest].copy(),
    )
    r = state.restart
    return now if r.learned is None else merge_rows(r.waiting, r.learned, now)


def arm(state: TwinState, learned: Learned | None, max_gap_s: float, warmup_s: float) -> TwinState:
    """A restarted twin: each boiler, at its first samples, resumed from ``learned`` (a
    snapshot's, None: none) or started afresh with a warm-up (twin_core.twin.resume)."""
    return replace(state, restart=state.restart.armed(learned, max_gap_s, warmup_s))


def set_crossings(
    state: TwinState, params: TwinParams, fc: Forecast, boilers: np.ndarray
) -> TwinState:
    """Take a forecast's limit crossings for the predictive alarms."""
    if not params.config.alarms:
        return state
    cross = dg.crossing_times(fc.crossings, fc.t0_s, 0.0)
    # a forecast from a boiler whose feed is lost starts from old data: it predicts nothing
    cross = np.where(comm_lost(state, params)[boilers, None], np.nan, cross)
    table = state.crossing_abs.copy()
    table[boilers] = cross
    return replace(state, crossing_abs=table)


def _alarm_limits(table: al.AlarmTable) -> tuple[LimitSpec, ...]:
    """The forecast limits at the set points of the process alarms they anticipate."""
    out = []
    for name in dg.FORECAST_LIMITS:
        k = table.alarms.index(dg.LIMIT_ALARM[name])
        d = table.defs[k]
        signal = "level_a" if d.signal.startswith("level") else d.signal
        below = d.comparison in ("<", "<=")
        sp = table.setpoint[:, k].copy()
        out.append(LimitSpec(name, signal, sp, "below" if below else "above"))
    return tuple(out)


# -- what the twin knows -------------------------------------------------------------------


def quality(state: TwinState, params: TwinParams) -> tuple[list[str], FloatArray]:
    """Each boiler's status, from its samples' ages and how long it has been watched, and
    the sensor-time age (b, signals) of each signal's last applied sample."""
    filt = state.filter
    age = filt.t_s[:, None] - _last_heard(state)
    stale = ~(age <= params.policy.stale_after_s)  # never seen: infinite age, stale
    m = stale[:, params.measured_cols]
    settled = filt.t_s - state.since_s >= params.config.settle_s
    code = np.where(m.all(axis=1), 3, np.where(stale.any(axis=1), 2, 1))
    code = np.where(state.initialized & settled, code, 0)
    # a boiler whose gateway is silent in wall-clock time is stale, whatever its samples say
    code = np.where(comm_lost(state, params), 3, code)
    return [STATUS[c] for c in code.tolist()], age


def estimate(state: TwinState, params: TwinParams, rows: np.ndarray | None = None) -> est.Estimate:
    """The estimate of every boiler, or of the boilers ``rows`` (in that order)."""
    if rows is None:
        return est.estimate(state.filter, params.fp)
    return est.estimate(state.filter.rows(rows), params.rows_params(rows))


def engineering(
    params: TwinParams, e: est.Estimate, rows: np.ndarray | None = None
) -> dict[str, tuple[FloatArray, FloatArray]]:
    """Drum pressure, level and steam flow (mean, std) in engineering units (b,), of
    an estimate of every boiler or of the boilers ``rows``."""
    take = slice(None) if rows is None else rows
    out = {}
    var = VARIABLE[params.model.name]
    for sig in ("drum_pressure", "level_a", "steam_flow"):
        name = var[sig]
        if name not in e.names:
            continue
        k = SIGNALS.index(sig)
        gain, offset = params.fp.gain[take, k], params.fp.offset[take, k]
        m, s = e[name]
        out["drum_level" if sig == "level_a" else sig] = ((m - offset) / gain, s / np.abs(gain))
    return out


def forecast(
    state: TwinState,
    params: TwinParams,
    boilers: Sequence[int] | np.ndarray | None = None,
    *,
    horizon_s: float | None = None,
    step_s: float | None = None,
    plan: Plan | None = None,
    plans: Sequence[Plan] | None = None,
    demand_with_plan: bool = False,
) -> Forecast:
    """Forecast the given boilers (default all) from their current estimates.

    plan: valve signal → (lead times [s], positions [%]), piecewise constant; the other
    governed valves stay under their governors. plans: one plan per row of
    ``boilers`` instead (a boiler may appear in several rows), all naming the same
    valves: several what-ifs computed together. demand_with_plan: the bands keep the
    demand's learned random walk where a plan sets the steam valve (a plan that may be
    off: twin_core.twin.forecast ``walk_planned``).
    """
    cfg = params.config
    horizon = cfg.horizon_s if horizon_s is None else horizon_s
    every_s = min(cfg.forecast_step_s if step_s is None else step_s, horizon)
    idx = np.arange(params.n) if boilers is None else np.asarray(boilers, dtype=np.int64)
    fp = _subset_params(params.fp_forecast, idx)
    st = state.filter.rows(idx)
    rows = list(plans) if plans is not None else [plan] * len(idx) if plan else []
    if rows and len(rows) != len(idx):
        raise ValueError(f"plans: {len(rows)} given for {len(idx)} rows")
    input_plan = _input_plan(params.model, fp, rows) if rows else None
    limits = [_subset_limit(lim, idx) for lim in params.model_limits]
    return forecast_of(
        st,
        fp,
        default_governors(st, fp),
        horizon_s=horizon,
        step_s=every_s,
        plan=input_plan,
        limits=limits,
        band=cfg.band,
        demand_psd=demand_psd(state.demand.rows(idx), cfg.demand) if cfg.forecast_demand else None,
        walk_planned=demand_with_plan,
    )


def _input_plan(model: Model, fp: est.FilterParams, rows: Sequence[Plan]) -> InputPlan:
    """One InputPlan (T, rows) in model units from a plan per row."""
    signals = sorted(rows[0])
    if any(sorted(r) != signals for r in rows):
        raise ValueError("plans: every row must plan the same valves")
    var = VARIABLE[model.name]
    leads = np.array(sorted({float(x) for r in rows for lead, _ in r.values() for x in lead}))
    values: dict[str, FloatArray] = {}
    for sig in signals:
        col = SIGNALS.index(sig)
        series = np.empty((len(leads), len(rows)))
        for k, r in enumerate(rows):
            lead, pos = r[sig]
            at = np.searchsorted(np.asarray(lead, dtype=np.float64), leads, side="right") - 1
            series[:, k] = np.asarray(pos, dtype=np.float64)[np.maximum(at, 0)]
        values[var[sig]] = fp.gain[:, col][None, :] * series + fp.offset[:, col][None, :]
    return InputPlan(leads, values)


def _model_limit(model: Model, rating: Rating, n: int, spec: LimitSpec) -> Limit:
    var = VARIABLE[model.name][spec.signal]
    value = to_model(model, rating, spec.signal, spec.at(np.arange(n)))
    if spec.direction not in ("below", "above"):
        raise ValueError(f"limit {spec.tag}: direction must be below or above")
    return Limit(spec.tag, var, value, "below" if spec.direction == "below" else "above")


def _subset_params(fp: est.FilterParams, idx: np.ndarray) -> est.FilterParams:
    """The filter parameters of some boilers only (every per-boiler array indexed)."""
    if len(idx) == fp.batch and np.array_equal(idx, np.arange(fp.batch)):
        return fp
    am = fp.am

    def take(x: FloatArray) -> FloatArray:
        return x[idx]

    cz = (
        None
        if am.cz is None
        else discretize.ContinuousZ(*(take(a) for a in (am.cz.A, am.cz.B, am.cz.J)))
    )
    cached = None
    if am.cached is not None:
        c = am.cached
        cached = discretize.DiscreteZ(take(c.Ad), take(c.Bd), take(c.J), c.dt_s)
    sub_am = replace(am, coeffs={k: take(v) for k, v in am.coeffs.items()}, cz=cz, cached=cached)
    return replace(
        fp,
        am=sub_am,
        gain=take(fp.gain),
        offset=take(fp.offset),
        R=take(fp.R),
        input_var=take(fp.input_var),
        q_u=take(fp.q_u),
        valid_lo=None if fp.valid_lo is None else take(fp.valid_lo),
        valid_hi=None if fp.valid_hi is None else take(fp.valid_hi),
    )


def _subset_limit(lim: Limit, idx: np.ndarray) -> Limit:
    value = np.asarray(lim.value, dtype=np.float64)
    return lim if value.ndim == 0 else replace(lim, value=value[idx])
