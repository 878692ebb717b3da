"""Calibrated diagnostics: the twin on a boiler's fitted model against the nominal one (issue 17).

    .venv/bin/python bench/calibrated_twin.py             # 20 boilers, 1 h + 1 h, about 15 min
    .venv/bin/python bench/calibrated_twin.py --quick     # 10 boilers, 30 min + 30 min

A fleet of ``--boilers`` boilers (bench.diagnostics.run_batch's: ``in_port`` with a voyage
of leg durations scaled by ``--voyage-scale``; every boiler's true coefficients ±5 % off
nominal, drawn by ``--seed``) sails two voyages of ``--hours`` each, of different steam
demands (voyage seeds ``seed + 1000`` and ``seed + 2000``):

1. the first is logged as its sensors give it (10 Hz pressure and levels, 2 Hz valves)
   and calibrated (twin_core.model.calibrate, every boiler at once);
2. on the second the twin runs three times, as the service would: on the nominal
   coefficients; on each boiler's calibrated ones (``calibrated``: its diagnostics
   start from them, twin_core.twin.diagnostics.params); and on the true ones (the bound
   a perfect calibration gives). Printed per twin: false alarms per boiler-hour by tag
   (activations the truth does not bear out: bench.diagnostics.not_borne_out) and the
   largest ``process.unexplained_pct`` and ``process.leak_pct`` a healthy boiler showed;
3. faults on the second voyage, each on its own boiler, from ``ONSETS`` (a fault present
   from the twin's start among them, which a nominal twin takes for the boiler's own
   offset): detected and named first, and the delay, per twin.

Seeds 9301 on are used nowhere else. Nothing asserts; it prints tables.
"""

from __future__ import annotations

import argparse
import sys
import time
from collections import Counter
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from bench.calibrate import logged  # noqa: E402
from bench.diagnostics import (  # noqa: E402
    CASES,
    Case,
    Run,
    not_borne_out,
    run_batch,
    suite_faults,
    voyage_profile,
)
from twin_core.model import calibrate as cal  # noqa: E402
from twin_core.model.instruments import default_rating  # noqa: E402
from twin_core.model.models import get_model  # noqa: E402
from twin_core.model.scenario import builtin  # noqa: E402
from twin_core.plant.onboard import build_fleet, initial_fleet_state  # noqa: E402
from twin_core.plant.voyage import steam_schedule  # noqa: E402
from twin_core.twin import diagnostics as dg  # noqa: E402
from twin_core.twin.diagnostics.common import COLUMN  # noqa: E402

SCENARIO = "in_port"
ONSETS = (0.0, 300.0)
"""Fault onsets on the second voyage [s]: present from the twin's start, and later."""
FAULTS: tuple[Case, ...] = tuple(
    c for c in CASES if c.kind in ("steam_leak", "leak", "fuel_loss", "fouling")
) + tuple(c for c in CASES if c.kind == "drift" and c.target == "drum_pressure")
"""The process faults whose diagnosis rests on the balances' healthy offset, and the
drifting pressure transmitter that only the balances can witness."""


def record(boilers: int, seconds: float, seed: int, voyage_seed: int, scale: float) -> cal.Voyage:
    """The fleet of ``run_batch(seed=seed)`` (the same true coefficients) on the voyage of
    ``voyage_seed``, logged as its sensors give it, on the calibration's grid."""
    sc = builtin(SCENARIO)
    steam = steam_schedule(voyage_profile(voyage_seed, seconds, scale), sc.model)
    fleet = build_fleet(sc, boilers, np.random.default_rng(seed), steam=steam)
    noise = np.random.default_rng(voyage_seed + 1)
    cat = logged(fleet, initial_fleet_state(fleet), noise, (), seconds)
    names = tuple(f"b{i + 1}" for i in range(boilers))
    return cal.grid(fleet.model, fleet.rating, names, cat["b"], cat["j"], cat["t"], cat["v"])


def truth(boilers: int, seed: int) -> dict[str, np.ndarray]:
    """The true coefficients (b,) of ``run_batch(seed=seed)``'s fleet."""
    fleet = build_fleet(builtin(SCENARIO), boilers, np.random.default_rng(seed))
    return {k: np.asarray(v).copy() for k, v in fleet.plant.params.items()}


def fitted(result: cal.Calibration, boilers: int) -> dict[str, np.ndarray]:
    """Each boiler's determined coefficients, the nominal value for the others (b,)."""
    nominal = get_model("seed").param_set().values
    out = {k: np.full(boilers, float(v)) for k, v in nominal.items()}
    for i, fit in enumerate(result.fits):
        for k, v in fit.params.items():
            out[k][i] = v
    return out


PEAKS = ("process.unexplained_pct", "process.leak_pct")
"""The condition values whose largest on a healthy boiler (past the warm-up) is printed."""
WARM_S = 900.0
"""The fouling detector's warm-up and the estimate's convergence: peaks are taken after."""


def nominal_run(
    boilers: int,
    seconds: float,
    seed: int,
    voyage_seed: int,
    scale: float,
    coeffs: Mapping[str, np.ndarray] | None,
    calibrated: bool,
) -> tuple[Run, dict[str, float]]:
    """A voyage without faults, and the largest of each of PEAKS past WARM_S."""
    peak = dict.fromkeys(PEAKS, 0.0)

    def on_tick(t: float, out: dg.Output) -> None:
        if t >= WARM_S:
            for n in PEAKS:
                peak[n] = max(peak[n], float(np.nanmax(np.append(out.values[:, COLUMN[n]], 0.0))))

    run = run_batch(
        SCENARIO, boilers, seconds, (), seed=seed, voyage=True, voyage_scale=scale,
        voyage_seed=voyage_seed, coeffs=coeffs, calibrated=calibrated, on_tick=on_tick,
    )  # fmt: skip
    return run, peak


def fault_cases(cases: Sequence[Case], onsets: Sequence[float]) -> list[tuple[Case, float]]:
    return [(c, o) for c in cases for o in onsets]


def first(run: Run, boiler: int, onset: float, case: Case) -> tuple[str, float | None]:
    """The first activation at or after the onset (its tag) and the expected one's delay."""
    acts = [(t, tag) for t, tag in run.activations[boiler] if t >= onset]
    named = acts[0][1] if acts else "-"
    hit = next((t for t, tag in acts if tag in case.expected), None)
    return named, (None if hit is None else hit - onset)


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("--boilers", type=int, default=20)
    ap.add_argument("--hours", type=float, default=1.0, help="each voyage's duration")
    ap.add_argument("--seed", type=int, default=9301)
    ap.add_argument("--voyage-scale", type=float, default=0.25)
    ap.add_argument("--quick", action="store_true", help="10 boilers, 30 min + 30 min")
    args = ap.parse_args(argv)
    boilers, hours = (10, 0.5) if args.quick else (args.boilers, args.hours)
    if boilers < len(FAULTS) * len(ONSETS):
        ap.error(f"--boilers: at least {len(FAULTS) * len(ONSETS)} (a fault case on each)")
    seconds, seed, scale = hours * 3600.0, args.seed, args.voyage_scale
    t0 = time.perf_counter()
    voyage = record(boilers, seconds, seed, seed + 1000, scale)
    t1 = time.perf_counter()
    result = cal.calibrate(voyage, get_model("seed"), default_rating("seed"))
    t2 = time.perf_counter()
    print(f"calibration voyage: {boilers} boilers x {hours:g} h simulated in {t1 - t0:.0f} s,"
          f" calibrated in {t2 - t1:.0f} s")  # fmt: skip
    true = truth(boilers, seed)
    fit = fitted(result, boilers)
    for k in sorted(true):
        err = 100.0 * np.abs(fit[k] / true[k] - 1.0)
        print(f"  {k:<4} fitted on {sum(k in f.params for f in result.fits)}/{boilers},"
              f" |error| median {np.median(err):.2f} % max {np.max(err):.2f} %")  # fmt: skip
    twins = {"nominal": (None, False), "calibrated": (fit, True), "true": (true, True)}
    vseed = seed + 2000
    print(f"\nnominal voyage {vseed}: {boilers} boilers x {hours:g} h "
          f"({boilers * hours:g} boiler-hours)")  # fmt: skip
    print(f"{'twin':<11} {'false/bh':>9} {'by tag':<40} " + " ".join(f"{n:>24}" for n in PEAKS))
    for name, (coeffs, calibrated) in twins.items():
        run, peak = nominal_run(boilers, seconds, seed, vseed, scale, coeffs, calibrated)
        false = Counter(tag for _, _, tag in not_borne_out(run))
        tags = ", ".join(f"{t} {n}" for t, n in false.most_common()) or "-"
        rate = sum(false.values()) / (boilers * hours)
        print(f"{name:<11} {rate:>9.2f} {tags:<40} " + " ".join(f"{peak[n]:>24.1f}" for n in PEAKS))
    cases = fault_cases(FAULTS, ONSETS)
    fault_seconds = max(ONSETS) + 1500.0
    print(f"\nfaults on voyage {vseed}, boiler i case i ({fault_seconds:.0f} s):")
    print(f"{'case':<28} {'onset':>6}  " + "  ".join(f"{n:<26}" for n in twins))
    runs = {}
    faults = suite_faults([c for c, _ in cases], [o for _, o in cases])
    for name, (coeffs, calibrated) in twins.items():
        runs[name] = run_batch(
            SCENARIO, boilers, fault_seconds, faults, seed=seed, voyage=True,
            voyage_scale=scale, voyage_seed=vseed, coeffs=coeffs, calibrated=calibrated,
        )  # fmt: skip
    for i, (case, onset) in enumerate(cases):
        cells = []
        for name in twins:
            named, delay = first(runs[name], i, onset, case)
            cells.append(f"{named} {'-' if delay is None else f'{delay:.0f} s'}")
        print(f"{case.name:<28} {onset:>6.0f}  " + "  ".join(f"{c:<26}" for c in cells))
    print(f"\n{time.perf_counter() - t0:.0f} s in all")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
