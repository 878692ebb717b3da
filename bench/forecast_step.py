"""What the forecast's governor step costs and changes, against the governors' own 0.1 s.

    .venv/bin/python bench/forecast_step.py           # about two minutes on 2 busy cores
    .venv/bin/python bench/forecast_step.py --quick   # the seed model only

The forecast (twin_core.twin.forecast) samples its governors and steps the plant every
``governor_step_s`` (GOVERNOR_STEP_S, 1 s), whatever step its output is asked at. Aboard
the governors sample every 0.1 s. From states of the scenario suite (tests/twin_truth.py:
steady, 10 s after a steam-demand step, and a what-if closing the feed valve), each model
is forecast 300 s ahead with governor steps 0.1 (the reference), 0.5, 1, 2, 5 and 30 s,
reported every 5 s. For each: the largest difference of the pressure and level means from
the reference, in units of the reference's 90 % half-band; the largest ratio of the bands'
widths; and the cost of one forecast of the suite's fleet (the reference's cost in the
same run as the baseline). A governor step of 30 s is what a forecast asked at a 30 s
step ran at before the forecast had its own step (issue 15).

Nothing here asserts; timings are for reading, not for tests.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from tests import twin_truth as tt  # noqa: E402
from twin_core.model.models import MODELS  # noqa: E402
from twin_core.twin.estimation import FilterState  # noqa: E402
from twin_core.twin.forecast import Forecast, InputPlan, default_governors, forecast  # noqa: E402

STEPS = (0.1, 0.5, 1.0, 2.0, 5.0, 30.0)
HORIZON_S, OUT_S = 300.0, 5.0


def _cases(name: str) -> dict[str, tuple[FilterState, InputPlan | None]]:
    s = tt.suite(name)
    model = MODELS[name]
    steady = s.filtered.states[round(90 / tt.DT_S)]
    busy = s.filtered.states[round(110 / tt.DT_S)]
    feed = model.inputs[s.fp.am.roles.feed]
    trip = InputPlan(np.array([0.0]), {feed: np.zeros(1)})
    return {"steady": (steady, None), "after step": (busy, None), "feed trip": (steady, trip)}


def _run(name: str, st: FilterState, plan: InputPlan | None, h: float) -> tuple[Forecast, float]:
    fp = tt.suite(name).fp
    gov = default_governors(st, fp)
    t0 = time.perf_counter()
    fc = forecast(st, fp, gov, horizon_s=HORIZON_S, step_s=OUT_S, plan=plan, governor_step_s=h)
    return fc, time.perf_counter() - t0


def report(name: str) -> None:
    variables = (tt.PRESSURE[name], tt.LEVEL[name])
    print(f"\n{name}: 300 s ahead, reported every 5 s; differences from the 0.1 s governors")
    print(
        f"{'case':<11} {'step':>5} "
        + " ".join(f"{v + ' Δ/half-band':>20}" for v in variables)
        + f" {'band ratio':>10} {'cost':>9}"
    )
    for case, (st, plan) in _cases(name).items():
        ref, ref_cost = _run(name, st, plan, STEPS[0])
        for h in STEPS:
            fc, cost = (ref, ref_cost) if h == STEPS[0] else _run(name, st, plan, h)
            cells = []
            for v in variables:
                m = fc[v][0]
                m0, sd0 = ref[v]
                half = ref.z * np.maximum(sd0[1:], 1e-12)
                cells.append(f"{np.max(np.abs(m[1:] - m0[1:]) / half):>20.3f}")
            ratio = max(
                float(
                    np.max(np.maximum(fc[v][1][1:] / ref[v][1][1:], ref[v][1][1:] / fc[v][1][1:]))
                )
                for v in variables
            )
            print(
                f"{case:<11} {h:>5g} " + " ".join(cells) + f" {ratio:>10.3f} {cost * 1e3:>7.0f} ms"
            )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="the seed model only")
    args = ap.parse_args()
    for name in ("seed",) if args.quick else ("seed", "bell_astrom"):
        report(name)


if __name__ == "__main__":
    main()
