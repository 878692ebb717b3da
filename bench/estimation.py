"""Estimation and forecast figures on seeded runs with known truth, and their cost.

    .venv/bin/python bench/estimation.py            # about a minute on 2 busy cores
    .venv/bin/python bench/estimation.py --quick    # skip the 1,000-boiler timings

The runs are the tests' (tests/twin_truth.py, same seeds), so the figures here are the
ones tests/test_estimation.py and tests/test_forecast.py assert on, with margins:

- accuracy: RMS error of the pressure and level estimates on the scenario suite (a fleet
  per model: steam-demand steps up and down, a steam leak opening, at 100 s), after 30 s,
  against one raw sample's σ (from the sensor specifications);
- consistency: NEES of the augmented state on a truth drawn from the filter's own model
  (random-walk disturbances), against the two-sided 95 % χ² bounds, checkpoints every 5 s;
  NIS per signal; the normalized error of the published pressure and level on the suite;
- leak: the estimate's error 60 s and 120 s after a leak opens;
- forecasts: RMS error 60 s ahead against persistence (the current estimate held),
  issued 5–60 s after the event; how often the 90 % band holds the truth, per lead; the
  low-low crossing of a what-if (feed water lost) against the true crossing;
- cost: one ``step()`` (predict, inputs, update) and one 600 s ``forecast()`` (1 s step,
  governors acting) for fleets of 1, 100 and 1,000 boilers, best of a few.

Nothing here asserts; timings are for reading, not for tests.
"""

from __future__ import annotations

import argparse
import functools
import math
import sys
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
from scipy.stats import chi2

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from tests import twin_truth as tt  # noqa: E402
from twin_core.model.instruments import default_rating  # noqa: E402
from twin_core.model.models import MODELS  # noqa: E402
from twin_core.model.rating import SIGNALS, to_engineering  # noqa: E402
from twin_core.twin import augmented as aug  # noqa: E402
from twin_core.twin.estimation import (  # noqa: E402
    FilterParams,
    FilterState,
    Measurements,
    filter_params,
    initial_state,
    sensor_std,
    step,
)
from twin_core.twin.forecast import InputPlan, Limit, default_governors, forecast  # noqa: E402

MODEL_NAMES = ("seed", "bell_astrom")
SETTLE_S = 30.0


def table(header: list[str], rows: list[list[str]]) -> None:
    print("| " + " | ".join(header) + " |")
    print("|" + "|".join("---" for _ in header) + "|")
    for r in rows:
        print("| " + " | ".join(r) + " |")
    print()


def per_unit_eng(name: str, var: str, signal: str) -> float:
    """Engineering units per model unit of var, for the default rating."""
    model = MODELS[name]
    zero = dict.fromkeys(model.states + model.outputs + model.inputs, np.array([0.5]))
    one = {**zero, var: zero[var] + 1.0}
    rating = default_rating(name)
    return abs(
        float(to_engineering(model, rating, one)[signal][0])
        - float(to_engineering(model, rating, zero)[signal][0])
    )


def accuracy() -> None:
    print("## Accuracy: RMS error of the estimate against one raw sample's σ\n")
    rows = []
    for name in MODEL_NAMES:
        s = tt.suite(name)
        names, mean, std = tt.estimates(s.filtered, s.fp)
        k0 = round(SETTLE_S / tt.DT_S)
        for signal, var in (("drum_pressure", tt.PRESSURE[name]), ("level_a", tt.LEVEL[name])):
            i = names.index(var)
            err = mean[k0:, :, i] - tt.truth_of(s.run, s.fp.model, var)[k0:]
            rms = float(np.sqrt(np.mean(err**2)))
            z = float(np.sqrt(np.mean((err / std[k0:, :, i]) ** 2)))
            sigma = math.sqrt(s.fp.R[0, aug.MEASURED.index(signal)])
            unit = "bar" if signal == "drum_pressure" else "mm"
            k = per_unit_eng(name, var, signal)
            rows.append(
                [
                    name,
                    signal,
                    f"{sigma * k:.3g} {unit}",
                    f"{rms * k:.3g} {unit}",
                    f"{rms / sigma:.2f}",
                    f"{z:.2f}",
                ]
            )
    table(
        ["model", "signal", "raw σ", "RMS error", "error / σ", "RMS(error / reported σ)"],
        rows,
    )


def consistency() -> None:
    print("## Consistency on a truth drawn from the filter's model\n")
    rows = []
    for name in MODEL_NAMES:
        run, f, ns = tt.matched(name)
        b = run.x.shape[1]
        ks = np.arange(round(10.0 / tt.DT_S), len(run.t_s), round(5.0 / tt.DT_S))
        avg = tt.nees(f, run)[ks].mean(axis=1)
        lo, hi = chi2.ppf([0.025, 0.975], b * ns) / b
        inside = float(np.mean((avg >= lo) & (avg <= hi)))
        nis = np.stack([i.nis for i in f.innovations])[round(10.0 / tt.DT_S) :]
        nis_mean = [float(np.nanmean(nis[:, :, k])) for k in range(len(aug.MEASURED))]
        rows.append(
            [
                name,
                f"{b}",
                f"{ns}",
                f"{avg.mean():.2f}",
                f"{lo:.2f}–{hi:.2f}",
                f"{inside:.0%}",
                " / ".join(f"{v:.2f}" for v in nis_mean),
            ]
        )
    table(
        [
            "model",
            "boilers",
            "dim",
            "mean NEES",
            "95 % bounds (per checkpoint)",
            "checkpoints inside",
            "mean NIS p / la / lb / flow",
        ],
        rows,
    )


def leak() -> None:
    print("## Steam leak estimate (leak opens at 100 s)\n")
    rows = []
    for name in MODEL_NAMES:
        s = tt.suite(name)
        names, mean, std = tt.estimates(s.filtered, s.fp)
        i = names.index("d_leak")
        leaking = s.members("leak")
        lo, hi = tt.SUITE_SIZES[name][1]
        for after in (30.0, 60.0, 120.0):
            k = round((tt.EVENT_S + after) / tt.DT_S)
            err = mean[k, leaking, i] - s.leak[leaking]
            healthy = np.abs(mean[k, ~leaking, i] / std[k, ~leaking, i])
            rows.append(
                [
                    name,
                    f"{lo}–{hi}",
                    f"+{after:.0f} s",
                    f"{np.sqrt(np.mean(err**2)):.4f}",
                    f"{np.abs(err).max():.4f}",
                    f"{std[k, leaking, i].mean():.4f}",
                    f"{healthy.max():.2f}",
                ]
            )
    table(
        [
            "model",
            "true leak",
            "after",
            "RMS error",
            "max error",
            "reported σ",
            "healthy max |leak|/σ",
        ],
        rows,
    )


def forecasts() -> None:
    print("## Forecasts: 60 s ahead against persistence, and the 90 % band\n")
    rows = []
    for name in MODEL_NAMES:
        after = tt.suite_forecasts(name)
        steady = tt.suite_forecasts(name, tt.STEADY_S)
        for var in (tt.PRESSURE[name], tt.LEVEL[name]):
            rms = float(np.sqrt(np.mean(after[f"{var}:err"] ** 2)))
            persist = float(np.sqrt(np.mean(after[f"{var}:persist"] ** 2)))
            z = after[f"{var}:z"]  # (issue × boiler, lead)
            cover = np.abs(z) <= 1.6449
            rows.append(
                [
                    name,
                    var,
                    f"{rms:.3g}",
                    f"{persist:.3g}",
                    f"{rms / persist:.2f}",
                    f"{cover.mean():.3f} ({cover.size})",
                    " / ".join(f"{cover[:, k - 1].mean():.2f}" for k in (1, 10, 30, 60)),
                    f"{np.mean(np.abs(steady[f'{var}:z']) <= 1.6449):.3f}",
                ]
            )
    table(
        [
            "model",
            "variable",
            "RMS error 60 s (model units)",
            "persistence",
            "ratio",
            "band holds (n)",
            "at 1 / 10 / 30 / 60 s",
            "band holds, steady",
        ],
        rows,
    )
    print("What-if, feed water lost: when the level reaches low-low\n")
    rows = []
    for name in MODEL_NAMES:
        run, f, fp, t0 = tt.feed_trip(name)
        model = MODELS[name]
        k0 = round(t0 / tt.DT_S)
        st = f.states[k0]
        plan = InputPlan(np.array([0.0]), {model.inputs[fp.am.roles.feed]: np.zeros(1)})
        limit = Limit("low_low_level", tt.LEVEL[name], tt.LOW_LOW[name], "below")
        fc = forecast(st, fp, default_governors(st, fp), horizon_s=45.0, plan=plan, limits=[limit])
        (c,) = fc.crossings
        truth = tt.truth_of(run, model, tt.LEVEL[name])[k0:]
        true_s = np.argmax(truth <= tt.LOW_LOW[name], axis=0) * tt.DT_S
        inside = (true_s >= c.early_s - tt.DT_S) & (true_s <= c.late_s + tt.DT_S)
        rows.append(
            [
                name,
                f"{true_s.min():.1f}–{true_s.max():.1f} s",
                f"{np.abs(c.mean_s - true_s).mean():.2f} s",
                f"{(c.late_s - c.early_s).mean():.2f} s",
                f"{inside.mean():.0%}",
                f'"{c.describe(0)}"',
            ]
        )
    table(
        ["model", "true crossing", "mean error", "band width", "inside band", "boiler 0 reads"],
        rows,
    )


def best_of(fn: Callable[[], object], repeat: int) -> float:
    best = math.inf
    for _ in range(repeat):
        t = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t)
    return best


def time_steps(
    st: FilterState, meas: Measurements, fp: FilterParams, repeat: int
) -> tuple[float, FilterState]:
    """The best time of one step() over ``repeat`` steps at 10 Hz, after 5 to warm up."""
    best, t_s = math.inf, float(st.t_s.max())
    for k in range(repeat + 5):
        t_s += tt.DT_S
        start = time.perf_counter()
        st, _ = step(st, meas, fp, t_s)
        if k >= 5:
            best = min(best, time.perf_counter() - start)
    return best, st


def timings(fleets: tuple[int, ...]) -> None:
    print(
        "## Cost on this machine (best of a few; one core; the updates, and the seed "
        "model's forecast, in compiled kernels)\n"
    )
    rows = []
    for name in MODEL_NAMES:
        model = MODELS[name]
        for b in fleets:
            fp = filter_params(model, batch=b)
            op = tt.operating_point(model, b, np.random.default_rng(0))
            st = initial_state(fp, 0.0, op["x0"], op["u0"])
            # a full set of samples, every signal present, at the operating point
            values = tt.engineering_at(model, op)
            meas = Measurements.from_engineering(fp, values, np.ones_like(values, dtype=bool))
            t_step, st = time_steps(st, meas, fp, 20 if b < 1000 else 8)
            gov = default_governors(st, fp)
            t_fc = best_of(
                functools.partial(forecast, st, fp, gov, horizon_s=600.0), 3 if b < 1000 else 2
            )
            rows.append(
                [
                    name,
                    f"{b:,}",
                    f"{t_step * 1e3:.2f} ms",
                    f"{t_step / b * 1e6:.1f} µs",
                    f"{100 * t_step * 10:.1f} %",
                    f"{t_fc * 1e3:.0f} ms",
                    f"{t_fc / b * 1e3:.2f} ms",
                ]
            )
    table(
        [
            "model",
            "boilers",
            "step()",
            "per boiler",
            "core share at 10 Hz",
            "forecast() 600 s",
            "per boiler",
        ],
        rows,
    )


def noise_defaults() -> None:
    print("## Measurement σ from the sensor specifications (engineering units)\n")
    rows = []
    for name in MODEL_NAMES:
        sd = sensor_std(default_rating(name))
        rows.append([name, *(f"{sd[s]:.3g}" for s in SIGNALS)])
    table(["model (default rating)", *SIGNALS], rows)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--quick", action="store_true", help="skip the 1,000-boiler timings")
    args = parser.parse_args()
    t0 = time.perf_counter()
    noise_defaults()
    accuracy()
    consistency()
    leak()
    forecasts()
    timings((1, 100) if args.quick else (1, 100, 1000))
    print(f"(whole run {time.perf_counter() - t0:.0f} s)")


if __name__ == "__main__":
    main()
