"""Calibration benchmark: simulated fleets with known truth (docs/calibrate.md).

    .venv/bin/python bench/calibrate.py            # 100 boilers, 2 h + 2 h; about 3 minutes
    .venv/bin/python bench/calibrate.py --quick    # 20 boilers, 30 min + 30 min
    .venv/bin/python bench/calibrate.py --boilers 50 --hours 1 --seed 9701 --voyage-scale 0.25
    .venv/bin/python bench/calibrate.py --model bell_astrom --boilers 50 --hours 1 --seed 9801 \
        --voyage-scale 0.25 [--tolerance 0.15]

The simulator (services/sensors/service.py ``build``: every boiler's true coefficients
±5 % off nominal, the ``spread`` setting; a voyage's steam demand; 10 Hz pressure and
levels, 2 Hz valves and steam flow, noise and quantization as the sensors have them)
runs one voyage of ``2·hours`` (seed 9101, used nowhere else); the first half is
calibrated, the second half is the later voyage the fit is judged on. ``--model
bell_astrom``: a fleet of the ``steam_valve_step`` scenario's boiler-turbine (its
governors) on a voyage's steam demand, fitted by twin_core.model.calibrate_bell. Printed:

1. speed: wall and CPU seconds of ``calibrate`` over the first half, against the
   nominal model's prediction error computed in the same run (the baseline's cost);
2. per coefficient: how many boilers determine it, the median and 90th percentile of
   |error| against the truth (in % of nominal), the median 95 % half-width, and the
   coverage of the 95 % intervals (truth inside, over the boilers that determine it);
3. the 60 s prediction error (RMS of pressure in bar and level in mm, 60 s after a
   window's start from its measured state) of the calibrated against the nominal model
   on the later half.
"""

from __future__ import annotations

import argparse
import csv
import os
import sys
import time
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Literal

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from services.sensors.service import build  # noqa: E402
from services.sensors.settings import SensorSettings  # noqa: E402
from twin_core.model import calibrate as cal  # noqa: E402
from twin_core.model import calibrate_bell as cal_bell  # noqa: E402
from twin_core.model.instruments import default_rating, with_overrides  # noqa: E402
from twin_core.model.models import get_model  # noqa: E402
from twin_core.model.rating import SIGNALS, UNITS, Rating  # noqa: E402
from twin_core.plant.faults import Fault  # noqa: E402
from twin_core.plant.onboard import Fleet, FleetState, fleet_step  # noqa: E402
from twin_core.plant.sensors import initial_sensor_state, make_bank  # noqa: E402

SEED = 9101
BELL_SCENARIO = "steam_valve_step"
"""The bell_astrom fleet's scenario: its governors and start (its demand: the voyage)."""
FITS = {
    "seed": (cal.grid, cal.calibrate, cal.prediction_error),
    "bell_astrom": (cal_bell.grid, cal_bell.calibrate, cal_bell.prediction_error),
}


@dataclass(frozen=True)
class Recorded:
    """A simulated voyage's samples as columns, and the boilers' true coefficients."""

    names: tuple[str, ...]
    boiler: np.ndarray
    signal: np.ndarray
    t_s: np.ndarray
    value: np.ndarray
    truth: dict[str, np.ndarray]  # coefficient → (b,)
    rating: Rating

    def between(self, t0_s: float, t1_s: float) -> Recorded:
        sel = (self.t_s >= t0_s) & (self.t_s < t1_s)
        return Recorded(
            self.names, self.boiler[sel], self.signal[sel], self.t_s[sel], self.value[sel],
            self.truth, self.rating,
        )  # fmt: skip


def voyage_samples(
    boilers: int,
    seconds: float,
    seed: int,
    voyage_scale: float = 1.0,
    valve_hz: float = 0.0,
    demand: Literal["scenario", "voyage"] | None = None,
    model: str = "seed",
) -> Recorded:
    """A simulated fleet's voyage (as bench/replay.py's ``voyage_csv`` takes it: the
    readings ``boiler-twin sensors`` makes), values rounded as a logger writes them;
    ``valve_hz``: the valves logged at this rate instead of their 2 Hz."""
    scenario = {"seed": None, "bell_astrom": BELL_SCENARIO}[model]
    if scenario is not None and demand is None:
        demand = "voyage"
    settings = SensorSettings(
        boilers=boilers, seed=seed, voyage_scale=voyage_scale, demand=demand, scenario=scenario
    )
    setup = build(settings)
    fleet, plant, noise = setup.fleet, setup.state, setup.noise_rng
    if valve_hz:
        rates = {s: {"rate_hz": valve_hz} for s in ("fuel_valve", "feed_valve", "steam_valve")}
        bank = make_bank(with_overrides(fleet.bank.specs, rates))
        fleet = replace(fleet, bank=bank)
        plant = replace(plant, sensors=initial_sensor_state(bank, boilers, fleet.t0_s))
    cols = logged(fleet, plant, noise, setup.faults, seconds)
    return Recorded(
        tuple(f"b{i + 1}" for i in range(boilers)),
        cols["b"],
        cols["j"],
        np.round(cols["t"], 6),
        np.round(cols["v"], 4),
        {k: np.asarray(v).copy() for k, v in fleet.plant.params.items()},
        fleet.rating,
    )


def logged(
    fleet: Fleet,
    plant: FleetState,
    noise: np.random.Generator,
    faults: Sequence[Fault],
    seconds: float,
) -> dict[str, np.ndarray]:
    """``seconds`` of the fleet's samples as a logger keeps them: columns ``t`` [s],
    ``b`` (boiler), ``j`` (signal index in SIGNALS), ``v`` (value), ``seq``."""
    cols: dict[str, list[np.ndarray]] = {k: [] for k in ("t", "b", "j", "v", "seq")}
    for _ in range(round(seconds / fleet.dt_s)):
        plant, s = fleet_step(fleet, plant, noise, faults)
        b, j = np.nonzero(s.emitted)
        cols["t"].append(np.full(len(b), s.t_s))
        cols["b"].append(b)
        cols["j"].append(j)
        cols["v"].append(s.value[b, j])
        cols["seq"].append(s.seq[b, j])
    return {k: np.concatenate(v) for k, v in cols.items()}


def write_csv(rec: Recorded, path: Path, vessel: str = "aurora") -> int:
    """The voyage as a data logger's CSV (docs/replay.md); the number of rows."""
    with path.open("w", newline="") as f:
        out = csv.writer(f)
        out.writerow(["t_s", "vessel", "boiler", "signal", "value", "unit"])
        for b, j, t, v in zip(rec.boiler, rec.signal, rec.t_s, rec.value, strict=True):
            signal = SIGNALS[j]
            out.writerow([f"{t:.6g}", vessel, rec.names[b], signal, f"{v:.6g}", UNITS[signal]])
    return int(rec.t_s.size)


def to_voyage(rec: Recorded, model: str = "seed") -> cal.Voyage:
    grid = FITS[model][0]
    return grid(get_model(model), rec.rating, rec.names, rec.boiler, rec.signal, rec.t_s, rec.value)


def cached(path: Path | None, make: Callable[[], Recorded], model: str = "seed") -> Recorded:
    """The voyage from ``path`` if it holds one, else made (and kept there)."""
    if path is not None and path.exists():
        z = np.load(path)
        truth = {k[6:]: z[k] for k in z.files if k.startswith("truth_")}
        return Recorded(
            tuple(str(n) for n in z["names"]), z["boiler"], z["signal"], z["t_s"], z["value"],
            truth, default_rating(model),
        )  # fmt: skip
    rec = make()
    if path is not None:
        np.savez(
            path, names=np.array(rec.names), boiler=rec.boiler, signal=rec.signal, t_s=rec.t_s,
            value=rec.value, **{f"truth_{k}": v for k, v in rec.truth.items()},
        )  # fmt: skip
    return rec


@contextmanager
def timed(out: dict[str, float]) -> Iterator[None]:
    wall, cpu = time.perf_counter(), time.process_time()
    yield
    out["wall_s"] = time.perf_counter() - wall
    out["cpu_s"] = time.process_time() - cpu


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true")
    parser.add_argument("--boilers", type=int)
    parser.add_argument("--hours", type=float)
    parser.add_argument("--valve-hz", type=float, default=0.0, help="valves logged at this rate")
    parser.add_argument("--cache", type=Path, help="keep the simulated voyage in this .npz")
    parser.add_argument("--seed", type=int, default=SEED, help=f"the fleet's seed ({SEED})")
    parser.add_argument("--voyage-scale", type=float, default=1.0, help="the legs' durations ×")
    parser.add_argument("--model", choices=sorted(FITS), default="seed")
    parser.add_argument(
        "--tolerance", type=float, default=cal.Options().tolerance,
        help="determined: a 95 %% half-width within this fraction of nominal",
    )  # fmt: skip
    args = parser.parse_args()
    boilers = args.boilers or (20 if args.quick else 100)
    hours = args.hours or (0.5 if args.quick else 2.0)
    half = hours * 3600.0
    model = get_model(args.model)
    _, fit, predicted = FITS[model.name]
    started = time.perf_counter()
    rec = cached(
        args.cache,
        lambda: voyage_samples(
            boilers, 2 * half, args.seed, voyage_scale=args.voyage_scale,
            valve_hz=args.valve_hz, model=model.name,
        ),
        model.name,
    )  # fmt: skip
    logged = f"valves at {args.valve_hz:g} Hz" if args.valve_hz else "valves at 2 Hz"
    print(
        f"# Calibration of {model.name}: {boilers} boilers, {logged}, {hours:g} h voyage "
        f"(+ {hours:g} h later), seed {args.seed}, voyage scale {args.voyage_scale:g}; "
        f"simulated in {time.perf_counter() - started:.0f} s; "
        f"{os.cpu_count()} cores; tolerance {args.tolerance:g}\n"
    )
    fit_voyage = to_voyage(rec.between(0.0, half), model.name)
    later = to_voyage(rec.between(half, 2 * half), model.name)
    base: dict[str, float] = {}
    with timed(base):
        nominal_err = predicted(later, model, rec.rating, {}, 60.0)
    cost: dict[str, float] = {}
    options = cal.Options(tolerance=args.tolerance)
    with timed(cost):
        result = fit(fit_voyage, model, rec.rating, options=options)
    print("## Speed\n")
    print("| step | wall s | CPU s |\n|---|---:|---:|")
    print(f"| nominal prediction error (baseline) | {base['wall_s']:.1f} | {base['cpu_s']:.1f} |")
    print(f"| calibrate | {cost['wall_s']:.1f} | {cost['cpu_s']:.1f} |\n")
    coverage_table(result, rec.truth)
    fitted = [f.params for f in result.fits]
    offsets = [f.estimate(cal.OFFSET).value if f.estimate(cal.OFFSET).determined else 0.0
               for f in result.fits]  # fmt: skip
    cal_err = predicted(later, model, rec.rating, fitted, 60.0, offsets)
    print("\n## 60 s prediction error on the later voyage (RMS over windows and boilers)\n")
    print("| model | pressure bar | level mm |\n|---|---:|---:|")
    for name, e in (("nominal", nominal_err), ("calibrated", cal_err)):
        print(f"| {name} | {e['drum_pressure_bar']:.4f} | {e['level_mm']:.2f} |")
    ratio_p = cal_err["drum_pressure_bar"] / nominal_err["drum_pressure_bar"]
    ratio_l = cal_err["level_mm"] / nominal_err["level_mm"]
    print(f"| calibrated / nominal | {ratio_p:.2f} | {ratio_l:.2f} |")
    return 0


def coverage_table(result: cal.Calibration, truth: dict[str, np.ndarray]) -> None:
    print("## Coefficients against the truth\n")
    print("| coefficient | determined | median abs error % | p90 % | median 95 % half-width % "
          "| coverage of 95 % |")  # fmt: skip
    print("|---|---:|---:|---:|---:|---:|")
    for name in truth:
        est = [f.estimate(name) for f in result.fits]
        det = np.array([e.determined for e in est])
        nom = np.array([e.nominal for e in est])
        val = np.array([e.value for e in est])
        hw = np.array([e.half_width for e in est])
        err = np.abs(val - truth[name]) / np.abs(nom) * 100
        inside = np.abs(val - truth[name]) <= hw
        if det.any():
            print(
                f"| {name} | {det.sum()}/{det.size} | {np.median(err[det]):.2f} "
                f"| {np.percentile(err[det], 90):.2f} "
                f"| {np.median(hw[det] / np.abs(nom[det])) * 100:.2f} "
                f"| {inside[det].mean():.2f} |"
            )
        else:
            print(f"| {name} | 0/{det.size} | | | | |")
    off = [f.estimate(cal.OFFSET) for f in result.fits]
    det = np.array([e.determined for e in off])
    if det.any():
        val = np.array([e.value for e in off])[det]
        hw = np.array([e.half_width for e in off])[det]
        print(
            f"| {cal.OFFSET} (truth 0) | {det.sum()}/{det.size} | {np.median(np.abs(val)):.4f} bar "
            f"| {np.percentile(np.abs(val), 90):.4f} bar | {np.median(hw):.4f} bar "
            f"| {(np.abs(val) <= hw).mean():.2f} |"
        )


if __name__ == "__main__":
    raise SystemExit(main())
