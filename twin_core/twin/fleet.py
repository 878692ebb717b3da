"""The twin of a fleet, pure: sensor samples in, estimates and forecasts out, in sensor time.

``FleetTwin`` puts together what the service runs for every boiler it serves:

    offer(sample)            twin_core.twin.stream: time order, duplicates, lateness, gaps
    advance()                released samples → rounds of the Kalman filter
                             (twin_core.twin.estimation), the boilers in one batched step;
                             then each round's diagnostics and alarms (or, deferred,
                             diagnose_pending() after the states are published)
    forecast(...)            twin_core.twin.forecast from the current estimates

Samples are grouped into *rounds*: the k-th distinct measurement time of each boiler in a
release goes into round k, so one filter step (predict to each boiler's own time, take in
its valves, update with its measurements) serves the whole fleet, and a boiler with no
sample in a round stays where it is (a round with samples for at most ROWS_STEPPED_ALONE
of the fleet steps those boilers' rows only). A sample whose value is unusable (NaN: the gateway
flagged it bad or out of range) still counts for the sequence bookkeeping but does not
update the estimate.

A boiler is initialized at its first released samples: each state that a signal measures
directly starts from that measurement, the others from the model's default, with the
tuning's prior covariance; its status is ``initializing`` until ``settle_s`` of sensor
time has passed, ``degraded`` while a measured signal is stale, ``stale`` when every
measured signal is.

No clock and no I/O: time is the samples' own, as everywhere in the core.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, replace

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
from twin_core.twin.estimation import FilterState, Innovations, Measurements
from twin_core.twin.forecast import Forecast, InputPlan, Limit, default_governors, forecast
from twin_core.twin.stream import Sample, StreamAligner, StreamPolicy, Verdict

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
class _Tick:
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

    def merged(self, later: _Tick) -> _Tick:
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
        return _Tick(
            later.t,
            pick(self.values, later.values),
            self.arrived | later.arrived,
            inn,
            later.state,
            later.age,
        )


@dataclass
class Counters:
    """Counts of what the filter did with the released samples (the aligner counts the
    verdicts), for the service's report."""

    unusable: int = 0  # accepted but without a value (flagged bad / out of range / NaN)
    applied: int = 0
    gated: int = 0
    excluded: int = 0  # samples of sensors diagnosed faulty, left out of the estimate
    rounds: int = 0
    diagnosed: int = 0  # diagnostics ticks: a round, or the two parts of a scan joined


class FleetTwin:
    """The estimate of every boiler of a fleet, advanced by its samples."""

    def __init__(self, n_boilers: int, config: TwinConfig | None = None) -> None:
        if n_boilers < 1:
            raise ValueError(f"a twin serves at least one boiler, got {n_boilers}")
        self.config = cfg = config or TwinConfig()
        self.model: Model = get_model(cfg.model)
        self.rating = default_rating(self.model.name)
        specs = {s.signal: s for s in default_specs(self.rating)}
        self.sensor_std = sensor_std = est.sensor_std(self.rating)  # noise and quantization
        self.n = n_boilers
        self.fp = est.filter_params(
            self.model,
            batch=n_boilers,
            ratings=self.rating,
            sensor_std=sensor_std,
            dt_s=cfg.dt_s,
        )
        self.aligner = StreamAligner(
            n_boilers,
            len(SIGNALS),
            StreamPolicy(cfg.lateness_s, cfg.stale_after_s, cfg.max_future_s),
        )
        self.initialized = np.zeros(n_boilers, dtype=bool)
        self.since_s = np.full(n_boilers, np.nan)  # sensor time of each boiler's first sample
        x0 = np.tile([self.model.default_initial[s] for s in self.model.states], (n_boilers, 1))
        u0 = np.tile(
            [self.model.operating_u.get(u, 0.5) for u in self.model.inputs], (n_boilers, 1)
        )
        self.state: FilterState = est.initial_state(self.fp, 0.0, x0, u0)
        self.counters = Counters()
        self._fp_forecast = replace(self.fp, am=with_step(self.fp.am, cfg.forecast_step_s))
        self.alarms_on = cfg.alarms
        self.table = al.alarm_table(al.builtin_alarm_set(self.model.name), n_boilers, dg.CONDITIONS)
        self.bank = al.initial_bank(self.table, 0.0)
        self.dp = dg.diagnostic_params(self.fp, tuple(specs.values()), self.rating)
        self.ds = dg.initial_state(self.dp, 0.0)
        self._alarm_cols = [dg.CONDITIONS.index(c) for c in self.table.signals]
        self.exclude = np.zeros((n_boilers, len(SIGNALS)), dtype=bool)
        self._pending: _Tick | None = None  # a round whose diagnostics were deferred
        self._rows_fp: tuple[bytes, est.FilterParams] | None = None  # see _params_of
        self.crossing_abs = np.full((n_boilers, len(dg.FORECAST_LIMITS)), np.nan)
        if cfg.limits is not None:
            self.limits = cfg.limits
        elif cfg.alarms:
            self.limits = self._alarm_limits()
        else:
            self.limits = default_limits(self.rating)
        self._limits = tuple(self._model_limit(lim) for lim in self.limits)
        self._measured_cols = [SIGNALS.index(s) for s in MEASURED]
        var = VARIABLE[self.model.name]
        # states that one signal measures directly start from it
        self._direct = {
            self.model.states.index(var[s]): SIGNALS.index(s)
            for s in ("drum_pressure", "level_a")
            if var[s] in self.model.states
        }
        self._inputs = {self.model.inputs.index(var[s]): SIGNALS.index(s) for s in INPUT_SIGNALS}

    # -- samples in ------------------------------------------------------------------------

    def offer(self, boiler: int, signal: int, t_s: float, seq: int, value: float) -> Verdict:
        """Take one arriving sample (value NaN: received but unusable)."""
        return self.aligner.offer(Sample(t_s, boiler, signal, seq, value))

    def offer_many(
        self,
        boiler: np.ndarray,
        signal: np.ndarray,
        t_s: FloatArray,
        seq: np.ndarray,
        value: FloatArray,
        source: np.ndarray | None = None,
        epoch: np.ndarray | None = None,
    ) -> np.ndarray:
        """Take arriving samples as arrays, in arrival order; verdict codes (stream.CODES).
        ``source`` (codes of ``aligner.source_code``) and ``epoch``: the gateway's."""
        return self.aligner.offer_many(boiler, signal, t_s, seq, value, source, epoch)

    def advance(self, *, defer_diagnostics: bool = False) -> Update:
        """Apply every sample the lateness window releases, in rounds of the filter.

        defer_diagnostics: leave the last round's diagnostics and alarms for
        ``diagnose_pending`` (a service publishes the new estimates first); the next
        ``advance`` runs them first if nobody did, so every round is diagnosed, in order,
        before the next round's samples are applied. One exception: a next round all at
        the waiting round's time, on boilers it did not touch (the rest of a scan of the
        fleet), is diagnosed together with it, as the one round both would have been had
        their samples come in one drain.
        """
        rel = self.aligner.release_arrays()
        t, b, j, v = rel.t_s, rel.boiler, rel.signal, rel.value
        pending = self._pending
        # the rest of a scan whose first part's diagnostics wait joins them; otherwise
        # the waiting round is diagnosed before these samples are applied
        joining = defer_diagnostics and pending is not None and len(rel) > 0 and pending.joins(t, b)
        earlier = () if joining else self.diagnose_pending()
        if not len(rel):
            return Update(np.zeros(0, dtype=np.int64), 0, (), 0, earlier)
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
            inn, trs = self._round(
                b[sel], j[sel], t[sel], v[sel], r < last or not defer_diagnostics
            )
            inns.append(inn)
            transitions += trs
        self.counters.rounds += len(inns)
        touched = np.zeros(self.n, dtype=bool)
        touched[b] = True
        return Update(np.flatnonzero(touched), len(inns), tuple(inns), len(rel), tuple(transitions))

    def _round(
        self, b: np.ndarray, j: np.ndarray, t: FloatArray, v: FloatArray, diagnose: bool
    ) -> tuple[Innovations, list[al.Transition]]:
        n = self.n
        values = np.full((n, len(SIGNALS)), np.nan)
        values[b, j] = v
        arrived = np.zeros((n, len(SIGNALS)), dtype=bool)
        arrived[b, j] = True
        # a sensor the diagnostics found faulty does not update the estimate
        present = np.isfinite(values) & ~self.exclude
        self.counters.unusable += int(np.count_nonzero(~np.isfinite(v)))
        times = self.state.t_s.copy()
        times[b] = t
        fresh = np.zeros(n, dtype=bool)
        fresh[b] = True
        fresh &= ~self.initialized
        if fresh.any():
            self._initialize(fresh, times, values, present)
        rows = np.unique(b)
        if len(rows) <= ROWS_STEPPED_ALONE * n:
            # only the boilers with samples: the others would stay where they are anyway
            fp = self._params_of(rows)
            meas = Measurements.from_engineering(fp, values[rows], present[rows])
            sub, inn_rows = est.step(self.state.rows(rows), meas, fp, times[rows])
            self.state = self.state.with_rows(rows, sub)
            inn = Innovations.scatter(n, rows, inn_rows)
        else:
            meas = Measurements.from_engineering(self.fp, values, present)
            self.state, inn = est.step(self.state, meas, self.fp, times)
        self.counters.applied += int(np.count_nonzero(inn.present))
        self.counters.gated += int(np.count_nonzero(inn.present & ~inn.accepted))
        self.counters.excluded += int(np.count_nonzero(np.isfinite(values) & self.exclude))
        if not self.alarms_on:
            return inn, []
        at = float(t.max())
        tick = _Tick(
            at, values, arrived, inn, self.state, np.maximum(at - self.aligner.last_t, 0.0)
        )
        if not diagnose:
            self._pending = tick if self._pending is None else self._pending.merged(tick)
            return inn, []
        return inn, self._diagnose(tick)

    def diagnose_pending(self) -> tuple[al.Transition, ...]:
        """The diagnostics and alarms of a round that ``advance`` deferred, if any."""
        tick, self._pending = self._pending, None
        return tuple(self._diagnose(tick)) if tick is not None else ()

    def _diagnose(self, tick: _Tick) -> list[al.Transition]:
        """Diagnostics and alarms at fleet time t after a round of the filter."""
        t, values, arrived, inn, age = tick.t, tick.values, tick.arrived, tick.inn, tick.age
        x = dg.tick_inputs(
            t,
            self.fp,
            tick.state,
            inn,
            values,
            arrived,
            age,
            crossing_s=np.maximum(self.crossing_abs - t, 0.0),
        )
        self.ds, out = dg.step(self.ds, x, self.dp)
        self.counters.diagnosed += 1
        self.exclude = out.exclude
        values = out.values[:, self._alarm_cols]
        # a boiler not heard from yet is not judged: its alarms stay as they are
        values = np.where(self.initialized[:, None], values, np.nan)
        self.bank, trs = al.evaluate(self.table, self.bank, values, t, out.secured)
        return trs

    def command(
        self,
        boiler: int,
        alarm: str,
        action: str,
        user: str,
        comment: str | None = None,
        shelve_s: float | None = None,
    ) -> al.Transition:
        """An operator's action on one alarm at the boiler's time; AlarmError if refused."""
        t = float(self.state.t_s[boiler]) if self.initialized[boiler] else 0.0
        self.bank, tr = al.command(
            self.table, self.bank, boiler, alarm, action, user, t, comment, shelve_s
        )
        return tr

    def restore(self, rows: Sequence[al.Restored]) -> None:
        """Alarm states from a journal (the last transition of each alarm)."""
        self.bank = al.restore(self.table, rows, 0.0)

    def set_crossings(self, fc: Forecast, boilers: np.ndarray) -> None:
        """Take a forecast's limit crossings for the predictive alarms."""
        if not self.alarms_on:
            return
        cross = dg.crossing_times(fc.crossings, fc.t0_s, 0.0)
        table = self.crossing_abs.copy()
        table[boilers] = cross
        self.crossing_abs = table

    def _alarm_limits(self) -> tuple[LimitSpec, ...]:
        """The forecast limits at the set points of the process alarms they anticipate."""
        out = []
        for name in dg.FORECAST_LIMITS:
            k = self.table.alarms.index(dg.LIMIT_ALARM[name])
            d = self.table.defs[k]
            signal = "level_a" if d.signal.startswith("level") else d.signal
            below = d.comparison in ("<", "<=")
            sp = self.table.setpoint[:, k].copy()
            out.append(LimitSpec(name, signal, sp, "below" if below else "above"))
        return tuple(out)

    def _initialize(
        self, fresh: np.ndarray, times: FloatArray, values: FloatArray, present: np.ndarray
    ) -> None:
        model_values = self.fp.gain * values + self.fp.offset
        x = np.tile([self.model.default_initial[s] for s in self.model.states], (self.n, 1))
        for i, col in self._direct.items():
            x[:, i] = np.where(present[:, col], model_values[:, col], x[:, i])
        u = self.state.u.copy()
        for i, col in self._inputs.items():
            u[:, i] = np.where(present[:, col], model_values[:, col], u[:, i])
        init = est.initial_state(self.fp, times, x, u)
        self.state = FilterState.where(fresh, init, self.state)
        self.initialized |= fresh
        self.since_s = np.where(fresh, times, self.since_s)

    # -- what the twin knows -------------------------------------------------------------

    def status(self) -> list[str]:
        """Each boiler's status, from its samples' ages and how long it has been watched."""
        return self.quality()[0]

    def ages(self) -> FloatArray:
        """Sensor-time age (b, signals) of each signal's last applied sample."""
        return self.quality()[1]

    def quality(self) -> tuple[list[str], FloatArray]:
        """``status()`` and ``ages()`` from one look at the samples' ages."""
        age, stale = self.aligner.quality(self.state.t_s)
        m = stale[:, self._measured_cols]
        settled = self.state.t_s - self.since_s >= self.config.settle_s
        code = np.where(m.all(axis=1), 3, np.where(stale.any(axis=1), 2, 1))
        code = np.where(self.initialized & settled, code, 0)
        return [STATUS[c] for c in code.tolist()], age

    def estimate(self, rows: np.ndarray | None = None) -> est.Estimate:
        """The estimate of every boiler, or of the boilers ``rows`` (in that order)."""
        if rows is None:
            return est.estimate(self.state, self.fp)
        return est.estimate(self.state.rows(rows), self._params_of(rows))

    def _params_of(self, rows: np.ndarray) -> est.FilterParams:
        """The filter parameters of the boilers ``rows``; the last ones asked for are kept
        (a round and the states it publishes ask for the same boilers)."""
        key = rows.tobytes()
        if self._rows_fp is None or self._rows_fp[0] != key:
            self._rows_fp = (key, _subset_params(self.fp, rows))
        return self._rows_fp[1]

    def engineering(
        self, e: est.Estimate, rows: np.ndarray | None = None
    ) -> dict[str, tuple[FloatArray, FloatArray]]:
        """Drum pressure, level and steam flow (mean, std) in engineering units (b,), of
        an estimate of every boiler or of the boilers ``rows``."""
        take = slice(None) if rows is None else rows
        out = {}
        var = VARIABLE[self.model.name]
        for sig in ("drum_pressure", "level_a", "steam_flow"):
            name = var[sig]
            if name not in e.names:
                continue
            k = SIGNALS.index(sig)
            gain, offset = self.fp.gain[take, k], self.fp.offset[take, k]
            m, s = e[name]
            out["drum_level" if sig == "level_a" else sig] = ((m - offset) / gain, s / np.abs(gain))
        return out

    def forecast(
        self,
        boilers: Sequence[int] | np.ndarray | None = None,
        *,
        horizon_s: float | None = None,
        step_s: float | None = None,
        plan: Plan | None = None,
        plans: Sequence[Plan] | None = None,
    ) -> Forecast:
        """Forecast the given boilers (default all) from their current estimates.

        plan: valve signal → (lead times [s], positions [%]), piecewise constant; the other
        governed valves stay under their governors. plans: one plan per row of
        ``boilers`` instead (a boiler may appear in several rows), all naming the same
        valves: several what-ifs computed together.
        """
        cfg = self.config
        horizon = cfg.horizon_s if horizon_s is None else horizon_s
        step = min(cfg.forecast_step_s if step_s is None else step_s, horizon)
        idx = np.arange(self.n) if boilers is None else np.asarray(boilers, dtype=np.int64)
        base = self._fp_forecast if step == self._fp_forecast.am.dt_s else self.fp
        fp = _subset_params(base, idx)
        st = self.state.rows(idx)
        rows = list(plans) if plans is not None else [plan] * len(idx) if plan else []
        if rows and len(rows) != len(idx):
            raise ValueError(f"plans: {len(rows)} given for {len(idx)} rows")
        input_plan = self._input_plan(fp, rows) if rows else None
        limits = [_subset_limit(lim, idx) for lim in self._limits]
        return forecast(
            st,
            fp,
            default_governors(st, fp),
            horizon_s=horizon,
            step_s=step,
            plan=input_plan,
            limits=limits,
            band=cfg.band,
        )

    def _input_plan(self, fp: est.FilterParams, rows: Sequence[Plan]) -> InputPlan:
        """One InputPlan (T, rows) in model units from a plan per row."""
        signals = sorted(rows[0])
        if any(sorted(r) != signals for r in rows):
            raise ValueError("plans: every row must plan the same valves")
        var = VARIABLE[self.model.name]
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

    def _model_limit(self, spec: LimitSpec) -> Limit:
        var = VARIABLE[self.model.name][spec.signal]
        value = to_model(self.model, self.rating, spec.signal, spec.at(np.arange(self.n)))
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
