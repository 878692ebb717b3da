"""The fault suite extended: held-out seeds, three onsets, 0.5×/1×/2× magnitudes (issue 15).

bench/diagnostics.py runs each fault kind once, seed 1, 120 s into a steady run in port:
the seed and the onset the tests and that bench tune on. This bench runs every case of
its ``CASES`` at 0.5×, 1× and 2× of the case's listed magnitude (the deviation from 1 for
a gain), on held-out seeds, with the fault injected at three onsets per seed:

    port 120    the in_port scenario (steady demand), onset 120 s
    port 400    the same, onset 400 s (the twin 400 s into its warm-up, not 120)
    ramp        the seeded voyage of bench.diagnostics.voyage_profile (port, manoeuvring,
                sea at 0.1 of their durations), onset at the middle of the first ramp of
                the steam demand that starts in RAMP_WINDOW_S, lasts RAMP_MIN_S or more
                and moves the demand by RAMP_MIN_LOAD or more (on seeds 11-15 the ramp
                into the first sea leg: a load change, with the demand moving on after)

One ``run_batch`` per seed and onset kind holds every case × magnitude (× both port
onsets) as its own boiler; a run goes on for ``--after`` seconds or more past its onsets
(the port run to 400 s + ``--after``, so its 120 s boilers are watched 280 s longer).
A magnitude that has no sense (stuck, dropout, nan, actuator_stuck: NO_MAGNITUDE) is run
once (as 1×), and one that the kind cannot take (a fraction over 1: feed_pump 1 and
flame_failure 1 at 2×) is left out; both are printed. Where a magnitude changes what the
right diagnosis is, the variant names it (``RENAMED``).

Per case × magnitude, over its runs (seeds × onsets):

- detected: the case's expected alarm activates at or after the onset;
- named right: the first activation at or after the onset among the case's *naming
  alarms* is one of its expected alarms. The naming alarms are those of the alarm set
  with the kind of the expected alarm (``sensor``: a transmitter's fault; ``diagnostic``:
  a process or actuator fault), less the governor-saturation alarms (a state of a loop
  that the truth judges, not a cause) and less the case's listed consequences (what the
  fault really does to the boiler, e.g. LT_B_RANGE when a stuck transmitter A lets the
  level run to B's range end). A run with no naming alarm after the onset is not named
  right;
- delay: first expected activation − onset, median and max over the detected runs;
- false alarms per run: activations after the onset that bench.diagnostics._is_false
  calls false (not the diagnosis, not borne out by the truth where it can judge, not a
  listed consequence), plus activations before the onset the truth does not bear out.

Then nominal voyages (no fault) of held-out seeds (211 and 212 by default: 101-107 are
the ones bench/diagnostics.py and docs/alarms.md examined): false alarms (activations the
truth does not bear out: bench.diagnostics.not_borne_out) per boiler-hour by tag, and
chattering: an alarm of one boiler activating CHATTER_COUNT times or more within
CHATTER_WINDOW_S (twin_core.twin.alarms.performance), in the nominal voyages and in the
fault runs.

    .venv/bin/python bench/fault_table.py            # the full table (75 min, loaded machine)
    .venv/bin/python bench/fault_table.py --quick    # a smoke run, under a minute
    .venv/bin/python bench/fault_table.py --seeds 11 12 --nominal-hours 1 --boilers 4

``--population CASE`` (a case's name, e.g. "drift level_a 0.5") runs that case alone on
``--per`` boilers per factor in one batch per seed and onset (other boilers than the
table's, whose batch size draws them): how often it is named right over many boilers,
for judging a change to one detector in minutes rather than the whole table.

    .venv/bin/python bench/fault_table.py --population "drift level_a 0.5" --seeds 14 15
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from collections import Counter
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, replace
from functools import cache
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bench.diagnostics import (
    CASES,
    GOV_SAT,
    Case,
    Run,
    judge,
    not_borne_out,
    run_batch,
    suite_faults,
    voyage_profile,
)
from twin_core.model.fault_kinds import NO_MAGNITUDE, FaultError, check_magnitude
from twin_core.twin import alarms as al

FACTORS = (0.5, 1.0, 2.0)
PORT_ONSETS_S = (120.0, 400.0)
RAMP_WINDOW_S = (150.0, 600.0)
"""The ramp run's onset is sought from 150 s (the twin has learnt its healthy offsets
by 15 s and settled) to 600 s; the run lasts 600 s + ``--after`` whatever the onset."""
RAMP_MIN_S = 5.0
RAMP_MIN_LOAD = 0.1
"""A ramp of 5 s or more by 0.1 of rated steam or more: a load change, not one of
manoeuvring's 0.5-2 s moves or port's drift between 0.08 and 0.2."""
VOYAGE_SCALE = 0.1
"""bench.diagnostics.run_batch's default: the voyage's legs at a tenth of their length."""

RENAMED: dict[tuple[str, str, float], tuple[str, frozenset[str]]] = {
    ("bias", "level_b", 0.5): ("LT_B_BIAS", frozenset({"LT_DISAGREE"})),
    ("flame_failure", "fuel", 0.5): (
        "FUEL_LOSS",
        frozenset({"FUEL_GOV_SAT", "PAL", "PRED_PAL", "PT_RANGE"}),
    ),
}
"""Variants whose right diagnosis is not the case's: (expected, consequences). At half
its 600 mm, level_b's bias (300 mm) keeps B's reading inside its ±500 mm range, a bias
and not a range fault; half the flame lost is a fuel loss (FLAME_FAILURE is 70 % of the
fuel's effect missing), the same fault as fuel_loss 0.5."""


@dataclass(frozen=True)
class Variant:
    """A case at a multiple of its magnitude (``factor`` None: the kind takes none)."""

    base: Case
    factor: float | None
    case: Case

    @property
    def label(self) -> str:
        x = "-" if self.factor is None else f"{self.factor:g}×"
        return f"{self.base.kind} {self.base.target} {x}"


def scaled(case: Case, factor: float) -> Case | None:
    """``case`` at ``factor`` times its magnitude (a gain's deviation from 1); None where
    the kind cannot take it."""
    m = 1.0 + factor * (case.magnitude - 1.0) if case.kind == "gain" else factor * case.magnitude
    try:
        check_magnitude(case.kind, m)
    except FaultError:
        return None
    out = replace(case, magnitude=m)
    if (case.kind, case.target, factor) in RENAMED:
        expected, consequences = RENAMED[(case.kind, case.target, factor)]
        out = replace(out, expected=frozenset({expected}), consequences=consequences)
    return out


def variants(
    cases: Sequence[Case] = CASES, factors: Sequence[float] = FACTORS
) -> tuple[list[Variant], list[str]]:
    """Every case at every factor it can take, and what was left out (and why)."""
    out: list[Variant] = []
    skipped: list[str] = []
    for c in cases:
        if c.kind in NO_MAGNITUDE:
            out.append(Variant(c, None, c))
            continue
        for f in factors:
            s = scaled(c, f)
            if s is None:
                skipped.append(f"{c.name} at {f:g}× ({c.kind} takes a fraction in [0, 1])")
            else:
                out.append(Variant(c, f, s))
    return out, skipped


def ramp_onset(seed: int, duration_s: float) -> tuple[float, str]:
    """The ramp run's onset on seed ``seed``'s voyage (see the module's docstring), and
    the ramp it falls in, in words."""
    p = voyage_profile(seed, duration_s, VOYAGE_SCALE)
    t, load = p.times_s, p.load
    for k in range(len(t) - 1):
        t0, t1 = float(t[k]), float(t[k + 1])
        if not RAMP_WINDOW_S[0] <= t0 < RAMP_WINDOW_S[1]:
            continue
        if t1 - t0 >= RAMP_MIN_S and abs(float(load[k + 1] - load[k])) >= RAMP_MIN_LOAD:
            onset = round(0.5 * (t0 + t1), 1)
            words = (
                f"seed {seed}: {onset:g} s, in the ramp {t0:.1f}-{t1:.1f} s of the demand "
                f"{load[k]:.2f} → {load[k + 1]:.2f} of rated steam ({p.leg_at(t0)} → "
                f"{p.leg_at(t1)})"
            )
            return onset, words
    raise SystemExit(f"seed {seed}: no ramp of the steam demand fits {RAMP_WINDOW_S} s")


@dataclass(frozen=True)
class Onset:
    """Where a fault run's onset is: ``kind`` port or ramp, at ``t_s``."""

    kind: str
    t_s: float

    @property
    def label(self) -> str:
        return f"{self.kind} {self.t_s:g}"


@dataclass(frozen=True)
class Outcome:
    """One variant's run: detected, named right, delay, false alarms (t_s, tag), the
    activations after the onset, chattering (tag, count)."""

    seed: int
    onset: Onset
    detected: bool
    right: bool
    delay_s: float
    false: list[tuple[float, str]]
    after: list[tuple[float, str]]
    chatter: list[tuple[str, int]]


@cache
def alarm_kinds() -> dict[str, str]:
    """Each alarm of the seed model's set, by tag: its kind."""
    return {d.tag: d.kind for d in al.builtin_alarm_set("seed").defs}


def naming_alarms(case: Case) -> frozenset[str]:
    """The alarms that race to name ``case``'s fault (see the module's docstring)."""
    kinds = alarm_kinds()
    family = {kinds[e] for e in case.expected if e in kinds}
    return frozenset(
        tag
        for tag, kind in kinds.items()
        if kind in family and tag not in GOV_SAT and tag not in case.consequences
    )


def chattering(acts: Iterable[tuple[float, str]], end_s: float) -> list[tuple[str, int]]:
    """(tag, most activations within CHATTER_WINDOW_S) of each alarm that chatters."""
    acts = list(acts)
    perf = al.performance([t for t, _ in acts], [tag for _, tag in acts], 0.0, end_s)
    return list(perf.chattering)


def outcome(run: Run, boiler: int, case: Case, seed: int, onset: Onset) -> Outcome:
    """Boiler ``boiler``'s run judged against ``case`` (bench.diagnostics.judge, and the
    naming race)."""
    row = judge(run, boiler, case, onset.t_s)
    acts = run.activations[boiler]
    after = [(t, tag) for t, tag in acts if t >= onset.t_s]
    naming = naming_alarms(case)
    first = next((tag for _, tag in after if tag in naming), None)
    false = [
        (t, tag)
        for t, tag in acts
        if (t < onset.t_s and not run.confirmed(boiler, t, tag))
        or (t >= onset.t_s and tag in row.false)
    ]
    return Outcome(
        seed,
        onset,
        row.detected,
        first is not None and first in case.expected,
        row.delay_s,
        false,
        after,
        chattering(acts, run.t_s),
    )


def _onsets(
    kind: str, seed: int, port_s: Sequence[float], after_s: float
) -> tuple[list[Onset], float]:
    """The onsets of a run of ``kind`` (port: each of ``port_s``, in one batch; ramp:
    one) and the run's duration."""
    if kind == "ramp":
        duration = RAMP_WINDOW_S[1] + after_s
        t_s, words = ramp_onset(seed, duration)
        print(f"  ramp onset, {words}", file=sys.stderr)
        return [Onset("ramp", t_s)], duration
    return [Onset("port", t) for t in port_s], max(port_s) + after_s


def _batch(
    cases: Sequence[Case], onsets: Sequence[Onset], duration_s: float, seed: int, kind: str
) -> Run:
    """One run_batch: case i at onset k on boiler k·len(cases) + i."""
    return run_batch(
        "in_port",
        len(cases) * len(onsets),
        duration_s,
        suite_faults(list(cases) * len(onsets), [o.t_s for o in onsets for _ in cases]),
        seed=seed,
        voyage=kind == "ramp",
        voyage_scale=VOYAGE_SCALE,
    )


def fault_runs(
    vs: Sequence[Variant],
    seeds: Sequence[int],
    kinds: Sequence[str],
    after_s: float,
    port_s: Sequence[float] = PORT_ONSETS_S,
) -> tuple[list[list[Outcome]], float]:
    """Per variant, its outcomes over seeds × onsets; and the wall time of the runs. One
    run_batch per seed and onset kind: every variant at every onset of that kind is a
    boiler of it."""
    cases = [v.case for v in vs]
    out: list[list[Outcome]] = [[] for _ in vs]
    wall = 0.0
    for seed in seeds:
        for kind in kinds:
            onsets, duration = _onsets(kind, seed, port_s, after_s)
            run = _batch(cases, onsets, duration, seed, kind)
            wall += run.wall_s
            print(f"  seed {seed}, {kind}: {run.wall_s:.0f} s wall", file=sys.stderr)
            for k, onset in enumerate(onsets):
                for i, c in enumerate(cases):
                    out[i].append(outcome(run, k * len(cases) + i, c, seed, onset))
    return out, wall


def _delays(os: Sequence[Outcome]) -> str:
    d = [o.delay_s for o in os if o.detected]
    return f"{statistics.median(d):.1f} / {max(d):.1f}" if d else "-"


def table(vs: Sequence[Variant], outcomes: Sequence[Sequence[Outcome]]) -> list[str]:
    """The markdown table, one row per variant."""
    lines = [
        "| fault | × | magnitude | expected | detected | named right | delay median / max [s] "
        "| false / run | not named right (seed onset: first naming alarm) |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for v, os in zip(vs, outcomes, strict=True):
        n = len(os)
        exp = "/".join(sorted(v.case.expected))
        none = exp == "-"
        det = "n/a" if none else f"{sum(o.detected for o in os)}/{n}"
        right = "n/a" if none else f"{sum(o.right for o in os)}/{n}"
        wrong = [] if none else [_first_naming(v, o) for o in os if not o.right]
        false = sum(len(o.false) for o in os) / n
        x = "once" if v.factor is None else f"{v.factor:g}"
        lines.append(
            f"| {v.base.kind} {v.base.target} | {x} | {v.case.magnitude:g} | {exp} | {det} "
            f"| {right} | {_delays(os)} | {false:.2f} | {'; '.join(wrong)} |"
        )
    return lines


def _first_naming(v: Variant, o: Outcome) -> str:
    naming = naming_alarms(v.case)
    first = next((f"{tag} +{t - o.onset.t_s:.0f} s" for t, tag in o.after if tag in naming), "none")
    return f"s{o.seed} {o.onset.label}: {first}"


def details(vs: Sequence[Variant], outcomes: Sequence[Sequence[Outcome]]) -> list[str]:
    """What the lead needs to reproduce a miss: per run not named right, with a false
    alarm or chattering, the activations after the onset (s after it)."""
    lines: list[str] = []
    for v, os in zip(vs, outcomes, strict=True):
        for o in os:
            problems = []
            if not o.right and "-" not in v.case.expected:
                problems.append("not named right")
            if o.false:
                fa = ", ".join(f"{tag} at {t:.1f} s" for t, tag in o.false)
                problems.append(f"false: {fa}")
            if o.chatter:
                problems.append("chatters: " + ", ".join(f"{tag} ×{c}" for tag, c in o.chatter))
            if not problems:
                continue
            seq = " → ".join(f"{tag} +{t - o.onset.t_s:.1f}" for t, tag in o.after[:12])
            more = f" … (+{len(o.after) - 12})" if len(o.after) > 12 else ""
            lines.append(
                f"- {v.label} (magnitude {v.case.magnitude:g}), seed {o.seed}, "
                f"{o.onset.label} s: {'; '.join(problems)}. After the onset: {seq or 'none'}{more}"
            )
    return lines


@dataclass(frozen=True)
class Nominal:
    """The nominal voyages: boiler-hours, false alarms (seed, boiler, t_s, tag, leg),
    chattering (seed, boiler, tag, count), wall time."""

    boiler_hours: float
    false: list[tuple[int, int, float, str, str]]
    chatter: list[tuple[int, int, str, int]]
    wall_s: float


def nominal(seeds: Sequence[int], boilers: int, hours: float) -> Nominal:
    """One nominal voyage of ``boilers`` boilers per seed."""
    false: list[tuple[int, int, float, str, str]] = []
    chatter: list[tuple[int, int, str, int]] = []
    wall = 0.0
    duration = hours * 3600.0
    for seed in seeds:
        run = run_batch(
            "in_port", boilers, duration, (), seed=seed, voyage=True, voyage_scale=VOYAGE_SCALE
        )
        wall += run.wall_s
        print(f"  nominal seed {seed}: {run.wall_s:.0f} s wall", file=sys.stderr)
        profile = voyage_profile(seed, duration, VOYAGE_SCALE)
        false += [(seed, i, t, tag, profile.leg_at(t)) for i, t, tag in not_borne_out(run)]
        for i, acts in enumerate(run.activations):
            chatter += [(seed, i, tag, c) for tag, c in chattering(acts, run.t_s)]
    return Nominal(len(seeds) * boilers * hours, false, chatter, wall)


def nominal_lines(nom: Nominal) -> list[str]:
    by_tag = Counter(tag for *_, tag, _ in nom.false)
    lines = [
        f"{nom.boiler_hours:g} boiler-hours, {len(nom.false)} false alarms "
        f"({len(nom.false) / nom.boiler_hours:.3f} per boiler-hour), "
        f"{len(nom.chatter)} chattering alarms; {nom.wall_s:.0f} s wall",
        "",
        "| tag | false alarms | per boiler-hour | chattering (boilers) |",
        "|---|---|---|---|",
    ]
    chat = Counter(tag for *_, tag, _ in nom.chatter)
    if not by_tag and not chat:
        lines.append("| none | 0 | 0 | 0 |")
    for tag in sorted(set(by_tag) | set(chat)):
        lines.append(
            f"| {tag} | {by_tag[tag]} | {by_tag[tag] / nom.boiler_hours:.3f} | {chat[tag]} |"
        )
    lines += [
        f"- seed {s}, boiler {i}: {tag} at {t:.1f} s ({leg})" for s, i, t, tag, leg in nom.false
    ]
    lines += [f"- seed {s}, boiler {i}: {tag} chatters (×{c})" for s, i, tag, c in nom.chatter]
    return lines


def print_faults(
    seeds: Sequence[int],
    port_s: Sequence[float],
    ramp: bool,
    after_s: float,
    factors: Sequence[float],
) -> None:
    """Run the fault runs and print their table and the runs worth a look."""
    vs, skipped = variants(factors=factors)
    kinds = ["port", "ramp"] if ramp else ["port"]
    t0 = time.perf_counter()
    outcomes, wall = fault_runs(vs, seeds, kinds, after_s, port_s)
    where = [f"port {t:g} s" for t in port_s] + (["a ramp of the demand"] if ramp else [])
    print(
        f"fault table: seeds {', '.join(map(str, seeds))}; onsets {', '.join(where)}; "
        f"{len(vs)} variants as boilers of each run, each run on for {after_s:g} s or more "
        f"after its onset ({wall:.0f} s wall in the runs, {time.perf_counter() - t0:.0f} s "
        "in all)\n"
    )
    print("\n".join(table(vs, outcomes)))
    once = ", ".join(v.base.name for v in vs if v.factor is None)
    print(f"\nrun once (the magnitude has no sense): {once}")
    print("left out: " + ("; ".join(skipped) or "none"))
    print("\nruns not named right, with false alarms or chattering (times after the onset):")
    print("\n".join(details(vs, outcomes)) or "none")


def population(
    name: str, factors: Sequence[float], seeds: Sequence[int], per: int, after_s: float
) -> None:
    """Case ``name`` on ``per`` boilers per factor, one batch per seed and onset (port
    120 and 400 s, the seed's ramp where it has one): named right per cell, the wrong
    first names and the median delay."""
    base = next(c for c in CASES if c.name == name)
    fs = [1.0] if base.kind in NO_MAGNITUDE else list(factors)
    cases = [(f, scaled(base, f)) for f in fs]
    cases_ok = [(f, c) for f, c in cases if c is not None]
    right = Counter[float]()
    runs = Counter[float]()
    print(f"population: {name}, {per} boilers per factor, seeds {', '.join(map(str, seeds))}\n")
    print("| seed | onset | × | named right | delay median [s] | first naming alarm where not |")
    print("|---|---|---|---|---|---|")
    for seed in seeds:
        for kind in ("port", "ramp"):
            try:
                onsets, duration = _onsets(kind, seed, PORT_ONSETS_S, after_s)
            except SystemExit as e:
                print(f"| {seed} | ramp | | {e} | | |")
                continue
            batch = [c for _, c in cases_ok for _ in range(per)]
            run = _batch(batch, onsets, duration, seed, kind)
            for k, onset in enumerate(onsets):
                for j, (f, c) in enumerate(cases_ok):
                    first = k * len(batch) + j * per
                    os = [outcome(run, i, c, seed, onset) for i in range(first, first + per)]
                    right[f] += sum(o.right for o in os)
                    runs[f] += per
                    v = Variant(base, f, c)
                    wrong = [_first_naming(v, o).split(": ", 1)[1] for o in os if not o.right]
                    d = [o.delay_s for o in os if o.detected]
                    med = f"{statistics.median(d):.1f}" if d else "-"
                    print(
                        f"| {seed} | {onset.label} | {f:g} | {sum(o.right for o in os)}/{per} "
                        f"| {med} | {', '.join(wrong)} |"
                    )
    print("\n" + "; ".join(f"{f:g}×: {right[f]}/{runs[f]} named right" for f, _ in cases_ok))


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("--seeds", type=int, nargs="+", default=[11, 12, 13], help="fault runs")
    ap.add_argument("--after", type=float, default=900.0, help="seconds run after the onset")
    ap.add_argument("--factors", type=float, nargs="+", help="for --population (default 1 2)")
    ap.add_argument("--nominal-seeds", type=int, nargs="+", default=[211])
    ap.add_argument("--nominal-hours", type=float, default=1.0, help="per nominal voyage")
    ap.add_argument("--boilers", type=int, default=100, help="boilers per nominal voyage")
    ap.add_argument("--only", choices=("faults", "nominal"), help="run one part only")
    ap.add_argument("--quick", action="store_true", help="a smoke run of under a minute")
    ap.add_argument("--population", metavar="CASE", help="one case on many boilers (above)")
    ap.add_argument("--per", type=int, default=8, help="boilers per factor for --population")
    args = ap.parse_args(argv)
    if args.population is not None:
        if args.per < 1:
            ap.error(f"--per: need at least one boiler, got {args.per}")
        if args.population not in {c.name for c in CASES}:
            names = ", ".join(c.name for c in CASES)
            ap.error(f"--population: no case {args.population!r} (one of: {names})")
        factors = (1.0, 2.0) if args.factors is None else args.factors
        population(args.population, factors, args.seeds, args.per, args.after)
        return 0
    port_s: Sequence[float] = PORT_ONSETS_S
    factors: Sequence[float] = FACTORS
    ramp = True
    if args.quick:  # 1× only, one onset, one seed, a short nominal voyage
        args.seeds, args.after, port_s, factors, ramp = [11], 150.0, (120.0,), (1.0,), False
        args.nominal_seeds, args.nominal_hours, args.boilers = [211], 0.02, 2
    if args.only != "nominal":
        print_faults(args.seeds, port_s, ramp, args.after, factors)
    if args.only != "faults":
        nom = nominal(args.nominal_seeds, args.boilers, args.nominal_hours)
        print(
            f"\nnominal voyages: seeds {', '.join(map(str, args.nominal_seeds))}, "
            f"{args.boilers} boilers × {args.nominal_hours:g} h each (port / manoeuvring / sea "
            f"at {VOYAGE_SCALE:g} time scale)"
        )
        print("\n".join(nominal_lines(nom)))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
