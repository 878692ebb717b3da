"""The fault-injection suite: every fault kind, seeded, against its ground truth.

Offline, no zenoh: twin_core.plant.onboard (plant, governors, sensors, faults) →
twin_core.twin.estimation (Kalman filter) → twin_core.twin.forecast (every few seconds) →
twin_core.twin.diagnostics → twin_core.twin.alarms, one boiler per fault in one batch, the fault
injected at ``--onset``
seconds into a steady run in port. For each fault: whether the right alarm was raised,
its detection delay after the onset, and the false alarms (activations on that boiler
that neither diagnose the fault nor follow from what it really did to the boiler). Then
a long nominal run of a fleet on a seeded voyage profile (port, manoeuvring, sea): its
false alarms and its alarm rate per 10 minutes, against the guideline of one.

    .venv/bin/python bench/diagnostics.py                # the table (≈ 1 minute)
    .venv/bin/python bench/diagnostics.py --nominal-hours 4 --boilers 8
"""

from __future__ import annotations

import argparse
import sys
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from twin_core.model.rating import SIGNALS, VARIABLE, to_engineering
from twin_core.model.scenario import builtin
from twin_core.plant.boiler import outputs
from twin_core.plant.faults import Fault, make_fault
from twin_core.plant.onboard import (
    Fleet,
    FleetState,
    build_fleet,
    fleet_step,
    initial_fleet_state,
    time_at,
    true_values,
)
from twin_core.plant.voyage import VoyageProfile, generate_voyage, steam_schedule
from twin_core.twin import alarms as al
from twin_core.twin import diagnostics as dg
from twin_core.twin import estimation as est
from twin_core.twin import forecast as fc
from twin_core.twin import step as ts

LEVEL_CONSEQUENCES = {
    "LAL_A",
    "LALL_A",
    "LAL_B",
    "LALL_B",
    "LAL_EST",
    "LALL_EST",
    "LAH",
    "LAHH",
    "PRED_LALL",
    "PRED_LAHH",
    "LT_A_RANGE",
    "LT_B_RANGE",
}


@dataclass(frozen=True)
class Case:
    """One injected fault, the alarms that diagnose it, and those it may cause."""

    kind: str
    target: str
    magnitude: float
    expected: frozenset[str]
    consequences: frozenset[str] = frozenset()

    @property
    def name(self) -> str:
        return f"{self.kind} {self.target} {self.magnitude:g}"


def _case(kind: str, target: str, magnitude: float, expected: str, *also: str) -> Case:
    return Case(kind, target, magnitude, frozenset(expected.split("|")), frozenset(also))


CASES: tuple[Case, ...] = (
    # sensor faults: magnitudes in the signal's unit (level ±500 mm, pressure 16 bar(g))
    # the feed governor acts on transmitter A: a fault of A moves the real level
    _case("bias", "level_a", 40.0, "LT_A_BIAS", *LEVEL_CONSEQUENCES),
    _case("drift", "level_a", 0.5, "LT_A_DRIFT", *LEVEL_CONSEQUENCES),
    _case("gain", "drum_pressure", 1.05, "PT_BIAS", "PAL", "PRED_PAL"),
    _case("bias", "drum_pressure", 0.5, "PT_BIAS"),
    # a pressure transmitter drifting holds the true pressure off the reading: only the
    # balances witness it, and only a calibrated twin judges them (BALANCE_DEPARTURE,
    # docs/alarms.md); on the nominal twin of these benches no alarm names it
    _case("drift", "drum_pressure", 0.005, "PT_DRIFT|BALANCE_DEPARTURE"),
    _case("noise", "level_b", 15.0, "LT_B_NOISY"),
    _case("stuck", "level_a", 0.0, "LT_A_STUCK", *LEVEL_CONSEQUENCES, "FEED_GOV_SAT", "LT_B_RANGE"),
    _case("spike", "drum_pressure", 1.0, "PT_SPIKE"),
    _case("dropout", "level_b", 0.0, "LT_B_STALE"),
    _case("nan", "drum_pressure", 0.0, "PT_BAD"),
    _case("bias", "level_b", 600.0, "LT_B_RANGE", "LT_B_BIAS", "LT_DISAGREE"),
    # process faults (fractions of the input's range, or of its flow)
    _case("steam_leak", "steam", 0.1, "STEAM_LEAK"),
    _case("leak", "feed", 0.1, "FEED_LOSS"),
    _case("feed_pump", "feed", 0.5, "FEED_LOSS", "FEED_GOV_SAT", *LEVEL_CONSEQUENCES),
    _case("feed_pump", "feed", 1.0, "FEED_LOSS", "FEED_GOV_SAT", *LEVEL_CONSEQUENCES),
    _case(
        "flame_failure",
        "fuel",
        1.0,
        "FLAME_FAILURE",
        "FUEL_LOSS",
        "FUEL_GOV_SAT",
        "PAL",
        "PRED_PAL",
        "PT_RANGE",
        *LEVEL_CONSEQUENCES,
    ),
    _case("fuel_loss", "fuel", 0.3, "FUEL_LOSS", "PRED_PAL"),
    _case("fouling", "fuel", 0.3, "FOULING", "FUEL_LOSS"),
    _case("actuator_stuck", "feed", 0.0, "FEED_VALVE_STUCK", *LEVEL_CONSEQUENCES),
    _case("actuator_stuck", "fuel", 0.0, "FUEL_VALVE_STUCK", "PAL", "PAH", "PRED_PAL", "PRED_PAH"),
    _case("actuator_bias", "fuel", 0.1, "-"),
)
"""Every fault kind of twin_core.model.fault_kinds at least once; actuator_bias moves the
valve its position sensor reads, so the twin (whose inputs are those readings) sees a
consistent boiler: it is listed to show that, with no alarm expected ("-")."""


CONFIRM_S = 180.0
"""A predictive alarm is confirmed when the true boiler crosses its limit within this
long after it was raised: the alarm's 120 s lead, plus a minute for the forecast's error."""

GOV_SAT = {"FUEL_GOV_SAT": "fuel_valve", "FEED_GOV_SAT": "feed_valve"}
"""The governor-saturation alarms and the governed valve (a key of dg.GOVERNED) each names."""

GOV_SAT_S = 1.0
"""A governor-saturation alarm says its valve is saturated: it is borne out when the true
valve was saturated in this last second before it was raised. (Its detector holds a
saturation until the variable is 3 σ of its sensor's noise back inside the band, so
near the band's edge it can start its 10 s on-delay a few seconds before the truth.)"""


@dataclass
class Run:
    """Transitions of a batch run, the figures of each boiler, when the true boiler
    was beyond each forecast limit (``beyond[k, i, j]``: at ``t_s0 + k·dt_s``, boiler i,
    limit ``dg.FORECAST_LIMITS[j]``) and when its governed valves were truly saturated
    (``saturated[k, i, j]``: valve ``list(dg.GOVERNED)[j]``, see ``saturated``)."""

    t_s: float
    activations: list[list[tuple[float, str]]] = field(default_factory=list)
    transitions: int = 0
    wall_s: float = 0.0
    beyond: np.ndarray = field(default_factory=lambda: np.zeros((0, 0, 0), bool))
    saturated: np.ndarray = field(default_factory=lambda: np.zeros((0, 0, 0), bool))
    t_s0: float = 0.0
    dt_s: float = 0.1

    @staticmethod
    def judges(tag: str) -> bool:
        """Whether the truth this run records can bear an alarm out (``confirmed``)."""
        return tag in GOV_SAT or (
            tag.startswith("PRED_") and tag.removeprefix("PRED_") in dg.FORECAST_LIMITS
        )

    def confirmed(self, boiler: int, t_s: float, tag: str) -> bool:
        """Whether an alarm the truth can judge, raised at ``t_s``, is borne out: a
        predictive alarm (PRED_X) by the truth beyond X's limit within CONFIRM_S after
        it; a governor-saturation alarm (GOV_SAT) by its true valve saturated in the
        GOV_SAT_S before it."""
        if tag in GOV_SAT:
            j = list(dg.GOVERNED).index(GOV_SAT[tag])
            k1 = min(round((t_s - self.t_s0) / self.dt_s) + 1, self.saturated.shape[0])
            k0 = max(0, k1 - round(GOV_SAT_S / self.dt_s))
            return bool(self.saturated[k0:k1, boiler, j].any())
        name = tag.removeprefix("PRED_")
        if not tag.startswith("PRED_") or name not in dg.FORECAST_LIMITS:
            return False
        j = dg.FORECAST_LIMITS.index(name)
        k0 = max(0, round((t_s - self.t_s0) / self.dt_s))
        k1 = round((t_s + CONFIRM_S - self.t_s0) / self.dt_s) + 1
        return bool(self.beyond[k0:k1, boiler, j].any())


def voyage_profile(seed: int, duration_s: float, scale: float = 0.1) -> VoyageProfile:
    """The steam demand ``run_batch(..., seed=seed, voyage=True)`` gives its fleet, so a
    caller can place a fault onset on it (its own generator, ``seed + 7``, apart from the
    fleet's and the sensors' noise)."""
    return generate_voyage(np.random.default_rng(seed + 7), duration_s, scale=scale)


def run_batch(
    scenario: str,
    batch: int,
    duration_s: float,
    faults: Sequence[Fault],
    *,
    seed: int,
    voyage: bool = False,
    voyage_scale: float = 0.1,
    forecast_every_s: float = 5.0,
    horizon_s: float = 300.0,
    on_tick: Callable[[float, dg.Output], None] | None = None,
    voyage_seed: int | None = None,
    coeffs: Mapping[str, np.ndarray] | None = None,
    calibrated: bool = False,
) -> Run:
    """Run the pipeline on ``batch`` boilers for ``duration_s``; activations per boiler.
    ``on_tick(t, output)`` sees the diagnostics of every tick. ``seed`` draws the boilers
    and the noise, ``voyage_seed`` (default ``seed``) the voyage; ``coeffs`` (b,) are the
    twin's coefficients (default nominal), ``calibrated`` says they were fitted."""
    rng = np.random.default_rng(seed)
    sc = builtin(scenario)
    steam = None
    if voyage:
        vs = seed if voyage_seed is None else voyage_seed
        steam = steam_schedule(voyage_profile(vs, duration_s, voyage_scale), sc.model)
    fleet = build_fleet(sc, batch, rng, steam=steam)
    fs0 = initial_fleet_state(fleet)
    fp = est.filter_params(
        fleet.model, batch=batch, coeffs=coeffs, dt_s=fleet.dt_s, ratings=fleet.rating
    )
    fs = est.initial_state(fp, fleet.t0_s, fleet.x0, fs0.valve)
    table = al.alarm_table(al.builtin_alarm_set(fleet.model.name), batch, ts.CONDITIONS)
    bank = al.initial_bank(table, fleet.t0_s)
    dp = dg.diagnostic_params(fp, fleet.bank.specs, fleet.rating, calibrated=calibrated)
    ds = dg.initial_state(dp, fleet.t0_s)
    limits = dg.forecast_limits(table, fleet.model, fleet.rating)
    noise = np.random.default_rng(seed + 1)
    last_seen = np.full((batch, len(SIGNALS)), fleet.t0_s)
    exclude = np.zeros((batch, len(SIGNALS)), dtype=bool)
    cross_abs = np.full((batch, len(dg.FORECAST_LIMITS)), np.nan)
    next_fc = fleet.t0_s
    ticks = round(duration_s / fleet.dt_s)
    run = Run(0.0, [[] for _ in range(batch)], t_s0=fleet.t0_s, dt_s=fleet.dt_s)
    run.beyond = np.zeros((ticks, batch, len(limits)), bool)
    run.saturated = np.zeros((ticks, batch, len(dg.GOVERNED)), bool)
    govs = governors(fleet, dp)
    cols = [ts.CONDITIONS.index(n) for n in table.signals]
    state = fs0
    start = time.perf_counter()
    for k in range(ticks):
        t = time_at(fleet, state.step)
        run.beyond[k] = _beyond(fleet, state, limits)  # the truth at t, before the step
        run.saturated[k] = saturated(fleet, state, govs)
        state, smp = fleet_step(fleet, state, noise, faults)
        value = np.where(smp.emitted, smp.value, np.nan)
        last_seen = np.where(smp.emitted, t, last_seen)
        use = smp.emitted & dg.measurable(dp, smp.value) & ~exclude
        meas = est.Measurements.from_engineering(fp, np.where(use, smp.value, 0.0), use)
        fs, inn = est.step(fs, meas, fp, t)
        if t >= next_fc - 1e-9:
            f = fc.forecast(
                fs, fp, fc.default_governors(fs, fp), horizon_s=horizon_s, step_s=2.0, limits=limits
            )
            cross_abs = dg.crossing_times(f.crossings, fs.t_s, 0.0)
            next_fc = t + forecast_every_s
        x = dg.tick_inputs(
            t,
            fp,
            fs,
            inn,
            value,
            smp.emitted,
            t - last_seen,
            out_of_range=smp.out_of_range,
            crossing_s=np.maximum(cross_abs - t, 0.0),
        )
        ds, out = dg.step(ds, x, dp)
        exclude = out.exclude
        if on_tick is not None:
            on_tick(t, out)
        bank, trs = al.evaluate(table, bank, ts.offline_values(out.values)[:, cols], t, out.secured)
        run.transitions += len(trs)
        for tr in trs:
            if tr.is_activation:
                run.activations[tr.boiler].append((tr.t_s, tr.alarm))
    run.wall_s = time.perf_counter() - start
    run.t_s = time_at(fleet, state.step)
    return run


def _beyond(fleet: Fleet, state: FleetState, limits: Sequence[fc.Limit]) -> np.ndarray:
    """(b, limits): whether each true boiler is beyond each forecast limit."""
    model, plant = fleet.model, state.plant
    out = np.zeros((fleet.batch, len(limits)), bool)
    y = outputs(fleet.plant, plant) if model.outputs else None
    for j, lim in enumerate(limits):
        if lim.variable in model.states:
            v = plant.x[:, model.states.index(lim.variable)]
        else:
            assert y is not None, f"{lim.variable} is neither a state nor an output"
            v = y[:, model.outputs.index(lim.variable)]
        out[:, j] = v < lim.value if lim.direction == "below" else v > lim.value
    return out


@dataclass(frozen=True)
class Governor:
    """A governed valve as the truth judges its saturation, in engineering units: the
    sensor columns of the valve and of the variable its governor holds, the governor's
    limits and set point (b,), and the detector's margin and band (b,) around them."""

    valve: int
    variable: int
    lo: np.ndarray
    hi: np.ndarray
    setpoint: np.ndarray
    margin: float
    band: np.ndarray


def governors(fleet: Fleet, dp: dg.DiagnosticParams) -> list[Governor | None]:
    """Per valve of dg.GOVERNED, its governor aboard (None where no governor sets it)."""
    model, signals, b = fleet.model, fleet.signals, fleet.batch
    measures = VARIABLE[model.name]
    zero = {n: np.zeros(b) for n in (*model.states, *model.inputs, *model.outputs)}

    def eng(signal: str, value: np.ndarray) -> np.ndarray:
        return np.asarray(
            to_engineering(model, fleet.rating, {**zero, measures[signal]: value})[signal]
        )

    out: list[Governor | None] = []
    for valve, held in dg.GOVERNED.items():
        col = model.inputs.index(measures[valve])
        if col not in fleet.governed:
            out.append(None)
            continue
        g = fleet.governed.index(col)
        variable = signals[fleet.governor_signal[g]]
        band = dp.pressure_band if held == "drum_pressure" else np.full(b, dp.level_band_mm)
        out.append(
            Governor(
                valve=signals.index(valve),
                variable=fleet.governor_signal[g],
                lo=eng(valve, fleet.pid.lo[:, g]),
                hi=eng(valve, fleet.pid.hi[:, g]),
                setpoint=eng(variable, fleet.pid.setpoint[:, g]),
                margin=dp.saturation_margin_pct,
                band=band,
            )
        )
    return out


def saturated(fleet: Fleet, state: FleetState, govs: Sequence[Governor | None]) -> np.ndarray:
    """(b, len(dg.GOVERNED)): the truth of ``saturated_s``: each true governed valve at its
    governor's limit (within the detector's margin) with the true variable it governs off
    the governor's set point, beyond the detector's band, the way that valve cannot help."""
    true = true_values(fleet, state.plant, state.valve)
    out = np.zeros((fleet.batch, len(govs)), bool)
    for j, gov in enumerate(govs):
        if gov is None:
            continue
        pos, off = true[:, gov.valve], true[:, gov.variable] - gov.setpoint
        hi_hit, lo_hit = pos >= gov.hi - gov.margin, pos <= gov.lo + gov.margin
        out[:, j] = (hi_hit & (off < -gov.band)) | (lo_hit & (off > gov.band))
    return out


PREDICTED = {"PRED_LALL": "LALL_EST", "PRED_LAHH": "LAHH", "PRED_PAL": "PAL", "PRED_PAH": "PAH"}


@dataclass(frozen=True)
class Row:
    """One fault's result: detected, delay, false alarms (after and before the onset),
    the predictive alarms that came before their limit (alarm, lead time [s]), and the
    predictive alarms the case does not list that the true boiler bore out."""

    case: Case
    detected: bool
    delay_s: float
    false: list[str]
    before: list[str]
    leads: list[tuple[str, float]]
    came_true: list[str] = field(default_factory=list)


def _is_false(run: Run, boiler: int, case: Case, t_s: float, tag: str) -> bool:
    """Whether an activation after the onset is a false alarm: not what diagnoses the
    fault, and not borne out by the truth where the truth can judge it (listed as a
    consequence or not), else not among the case's consequences."""
    if tag in case.expected:
        return False
    if run.judges(tag):
        return not run.confirmed(boiler, t_s, tag)
    return tag not in case.consequences


def suite_faults(cases: Sequence[Case], onsets_s: Sequence[float]) -> list[Fault]:
    """Case i's fault on boiler i of a batch of ``len(cases)``, from ``onsets_s[i]`` on."""
    return [
        make_fault(
            f"f{i}",
            c.kind,
            c.target,
            i,
            onset_s,
            None,
            c.magnitude,
            signals=SIGNALS,
            batch=len(cases),
        )
        for i, (c, onset_s) in enumerate(zip(cases, onsets_s, strict=True))
    ]


def judge(run: Run, boiler: int, case: Case, onset_s: float) -> Row:
    """One boiler's result against its case's fault, injected at ``onset_s``."""
    acts = run.activations[boiler]
    before = [tag for t, tag in acts if t < onset_s]
    after = [(t, tag) for t, tag in acts if t >= onset_s]
    hits = [t for t, tag in after if tag in case.expected]
    allowed = case.expected | case.consequences
    false = sorted({tag for t, tag in after if _is_false(run, boiler, case, t, tag)})
    came_true = sorted(
        {tag for t, tag in after if tag not in allowed and run.confirmed(boiler, t, tag)}
    )
    first: dict[str, float] = {}
    for t, tag in after:
        first.setdefault(tag, t)
    leads = [
        (pred, first[limit] - first[pred])
        for pred, limit in PREDICTED.items()
        if pred in first and limit in first
    ]
    delay = (hits[0] - onset_s) if hits else float("nan")
    return Row(case, bool(hits), delay, false, before, leads, came_true)


def fault_suite(duration_s: float, onset_s: float, seed: int) -> list[Row]:
    """Each case on its own boiler, against its ground truth."""
    run = run_batch(
        "in_port", len(CASES), duration_s, suite_faults(CASES, [onset_s] * len(CASES)), seed=seed
    )
    return [judge(run, i, c, onset_s) for i, c in enumerate(CASES)]


def not_borne_out(run: Run) -> list[tuple[int, float, str]]:
    """(boiler, t_s, tag) of every activation of a run without faults that the truth does
    not bear out: its false alarms."""
    return [
        (i, t, tag)
        for i, acts in enumerate(run.activations)
        for t, tag in acts
        if not run.confirmed(i, t, tag)
    ]


def cost(
    batches: Sequence[int] = (1, 100, 1000), ticks: int = 100
) -> list[tuple[int, float, float]]:
    """Wall time of one diagnostics step and one alarm evaluation per tick [ms], by fleet
    size, on steady inputs (the per-tick cost the twin pays besides its filter)."""
    from twin_core.model.instruments import default_specs
    from twin_core.model.models import get_model
    from twin_core.model.rating import Rating

    out = []
    for b in batches:
        fp = est.filter_params(get_model("seed"), batch=b)
        p = dg.diagnostic_params(fp, default_specs(Rating()), Rating())
        state = dg.initial_state(p)
        s = np.tile([0.0, 0.0, 0.0, 0.0, 1.0, 1.0], (b, 1))
        u = np.tile([0.6, 0.22, 0.15], (b, 1))
        n = len(SIGNALS)
        value = np.tile([16.0, 0.0, 0.0, 59.0, 22.0, 15.0, 3.0], (b, 1))
        table = al.alarm_table(al.builtin_alarm_set("seed"), b, ts.CONDITIONS)
        bank = al.initial_bank(table)
        cols = [ts.CONDITIONS.index(c) for c in table.signals]
        nan = np.full((b, n), np.nan)
        t0 = time.perf_counter()
        for k in range(ticks):
            x = dg.TickInputs(
                0.1 * k, value + 0.01 * (k % 3), np.ones((b, n), bool), np.zeros((b, n)),
                np.zeros((b, n), bool), nan, nan, nan, s, u, np.zeros(b), np.full((b, 4), np.inf),
                np.full(b, 16.0), np.full(b, 0.01), np.full(b, 2.0),
            )  # fmt: skip
            state, o = dg.step(state, x, p)
        t1 = time.perf_counter()
        for k in range(ticks):
            values = ts.offline_values(o.values)[:, cols]
            bank, _ = al.evaluate(table, bank, values, 10.0 + 0.1 * k, o.secured)
        t2 = time.perf_counter()
        out.append((b, 1e3 * (t1 - t0) / ticks, 1e3 * (t2 - t1) / ticks))
    return out


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--duration", type=float, default=900.0, help="fault runs, seconds")
    ap.add_argument("--onset", type=float, default=120.0, help="fault onset, seconds")
    ap.add_argument("--nominal-hours", type=float, default=2.0)
    ap.add_argument("--boilers", type=int, default=8, help="boilers of the nominal run")
    args = ap.parse_args(argv)

    t0 = time.perf_counter()
    rows = fault_suite(args.duration, args.onset, args.seed)
    print(
        f"fault suite: seed {args.seed}, in port, onset {args.onset:g} s, "
        f"{args.duration:g} s per run ({time.perf_counter() - t0:.0f} s wall)\n"
    )
    print(f"| {'fault':<28} | {'expected alarm':<18} | detected | {'delay':>7} | false alarms |")
    print(f"|{'-' * 30}|{'-' * 20}|----------|---------|--------------|")
    n_false = 0
    for row in rows:
        c, hit, delay, false, before = row.case, row.detected, row.delay_s, row.false, row.before
        exp = "/".join(sorted(c.expected))
        d = f"{delay:5.1f} s" if hit else "      -"
        det = "yes" if hit else ("n/a" if exp == "-" else "NO")
        fa = ", ".join(false + [f"{b} (before onset)" for b in before]) or "0"
        n_false += len(false) + len(before)
        print(f"| {c.name:<28} | {exp:<18} | {det:<8} | {d:>7} | {fa} |")
    print(f"\nfalse alarms in the fault suite: {n_false}")
    for row in rows:
        if row.came_true:
            print(
                f"  not counted, {row.case.name}: {', '.join(row.came_true)}, borne out by the "
                "true boiler"
            )
    print("predictive alarms against the limit alarms they foresee:")
    for row in rows:
        for pred, lead in row.leads:
            when = f"{lead:.0f} s before" if lead >= 0 else f"{-lead:.0f} s after"
            print(f"  {row.case.name}: {pred} raised {when} {PREDICTED[pred]}")

    t1 = time.perf_counter()
    dur = args.nominal_hours * 3600.0
    nom = run_batch("in_port", args.boilers, dur, (), seed=args.seed + 100, voyage=True)
    false_nom = not_borne_out(nom)
    came_true = [
        (i, tag) for i, a in enumerate(nom.activations) for t, tag in a if nom.confirmed(i, t, tag)
    ]
    total = len(false_nom)
    hours = args.boilers * args.nominal_hours
    per_10 = total / (hours * 6.0)
    tags = sorted({tag for _, _, tag in false_nom})
    print(
        f"\nnominal voyage: {args.boilers} boilers × {args.nominal_hours:g} h "
        f"(seed {args.seed + 100}, port / manoeuvring / sea at 0.1 time scale), "
        f"{time.perf_counter() - t1:.0f} s wall"
    )
    print(f"  false alarms: {total} ({', '.join(tags) or 'none'})")
    if came_true:
        print(f"  alarms borne out by the true boiler (not counted): {came_true}")
    print(f"  alarm rate: {per_10:.3f} per 10 minutes per boiler (guideline: ≤ 1)")
    print("\ncost per tick (diagnostics.step, alarms.evaluate):")
    for b, d_ms, a_ms in cost():
        print(f"  {b:>5} boilers: {d_ms:.2f} ms + {a_ms:.2f} ms")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
