"""Forecast skill and band coverage on voyages, over every issue time, per model.

    .venv/bin/python bench/forecast_voyage.py            # both models, about 10 min
    .venv/bin/python bench/forecast_voyage.py --quick    # shorter voyages

The simulator's fleets (services.sensors.service.build: boilers ±5 % off the model, the
voyage demand of twin_core.plant.voyage, sensor noise) run through the twin's pure step
(twin_core.twin.step) as the service runs it. Every ``--every`` seconds of sensor time,
after a warm-up, the twin forecasts every boiler 60 s ahead, twice from the same state:
with the demand held (``forecast_demand=False``, the forecast before issue 15) and with the
demand's movement learned per boiler (twin_core.twin.demand); and a third time with the
steam valve's schedule over the horizon given as a plan (``plan``: the voyage plan a
forecast takes when one is known; here the simulator's own schedule, a perfect plan, so
the upper bound of what a plan gives); and a fourth time with an imperfect plan
(``rough``: the same schedule with its times off by up to ±``ROUGH_S`` s and its levels by up
to ±``ROUGH_PCT`` % of travel, one draw per boiler and voyage, uniform, seeded; clipped to
0-100 %); and a fifth time with that rough plan as the live twin reads it when the plan
says its times may be off by 60 s (``rough±60``: a ``VoyagePlan`` with ``timing_s`` 60,
through services.twin.plans.core_plan, each change spread over ±60 s, the bands keeping
the demand's learned movement). Against the truth 60 s later (noise-free pressure and
level transmitter A, engineering units):

- skill: RMS error of the mean against persistence's (the published estimate held),
  over all issue times and where the demand changed within the horizon;
- coverage: the share of outcomes inside the 90 % band, all and demand-changed.

Seeds 901-903 (seed) and 911-912 (bell_astrom) are used nowhere else: held out. Nothing
here asserts; it prints a table.

``--breakdown`` splits the same outcomes by the true demand's state at issue time
(CLASSES, from the noise-free steam valve): holding (still over the 60 s before and over
the horizon), ramping (moving at issue time), settled (a change ended within the 60 s
before, still since and over the horizon: what the filter has to take up), and ahead
(still at issue time, a change starts within the horizon: what no forecast without a
plan can foresee); per class its share of issues, of persistence's and each forecast's
squared error, and its RMS against persistence's. ``--forecasts`` runs some of FORECASTS
only (the breakdown needs held, demand and plan); ``--seeds`` other voyages than the
held-out ones (951-953 and 961-962 were first run for the breakdown, bench/README.md).
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from services.bus.schemas import VoyagePlan  # noqa: E402
from services.sensors.service import build  # noqa: E402
from services.sensors.settings import SensorSettings  # noqa: E402
from services.twin.plans import core_plan  # noqa: E402
from twin_core.model.rating import SIGNALS  # noqa: E402
from twin_core.plant.onboard import (  # noqa: E402
    Fleet,
    FleetState,
    fleet_step,
    scheduled_inputs,
    true_values,
)
from twin_core.twin import step as ts  # noqa: E402
from twin_core.twin.forecast import engineering_bands  # noqa: E402

LEAD_S = 60.0
SIGS = ("drum_pressure", "level_a")
SCENARIO = {"seed": None, "bell_astrom": "steam_valve_step"}
SEEDS = {"seed": (901, 902, 903), "bell_astrom": (911, 912)}
ROUGH_S, ROUGH_PCT = 60, 5.0
"""How far the imperfect plan is off: its times by up to ±ROUGH_S s, its levels by up to
±ROUGH_PCT % of the valve's travel."""
FORECASTS = ("held", "demand", "plan", "rough", "rough±60")


def _voyage(
    model: str, seed: int, boilers: int, hours: float, every_s: float, names: tuple[str, ...]
) -> dict[str, list]:
    settings = SensorSettings(
        boilers=boilers,
        duration_s=hours * 3600.0,
        seed=seed,
        scenario=SCENARIO[model],
        demand="voyage",
        voyage_scale=0.25,
    )
    setup = build(settings)
    fleet, fs, rng = setup.fleet, setup.state, setup.noise_rng
    config = ts.TwinConfig(model=model, horizon_s=LEAD_S, forecast_step_s=LEAD_S, alarms=False)
    held_cfg = dataclasses.replace(config, forecast_demand=False)
    p, p_held = ts.twin_params(boilers, config), ts.twin_params(boilers, held_cfg)
    state = ts.initial_state(p)
    steps = round(hours * 3600.0 / fleet.dt_s)
    lead_k, every_k, warm_k = (
        round(LEAD_S / fleet.dt_s),
        round(every_s / fleet.dt_s),
        round(600 / fleet.dt_s),
    )
    cols = [fleet.bank.signals.index(s) for s in SIGS]
    steam_col = fleet.bank.signals.index("steam_valve")
    truth, valve = np.empty((steps, boilers, len(SIGS))), np.empty((steps, boilers))
    issued: list[tuple[int, list[dict[str, tuple]], np.ndarray]] = []
    plan_s = np.arange(0.0, LEAD_S + 0.5, 1.0)
    # the imperfect plan: per boiler, its times late by `late` s (early where negative)
    # and its levels off by `off` %, seeded by the voyage's seed
    draw = np.random.default_rng([seed, 15])
    late = draw.integers(-ROUGH_S, ROUGH_S + 1, boilers)
    off = draw.uniform(-ROUGH_PCT, ROUGH_PCT, boilers)
    # the schedule from 2·ROUGH_S before to 2·ROUGH_S after the horizon: every shift of
    # the rough plan, and the rough plan over ± ROUGH_S around the horizon
    grid_s = np.arange(-2.0 * ROUGH_S, LEAD_S + 2 * ROUGH_S + 0.5, 1.0)
    ext = np.arange(-ROUGH_S, len(plan_s) + ROUGH_S)  # leads of the rough plan sent
    at = (ext[:, None] + 2 * ROUGH_S - late[None, :]).astype(np.int64)
    cols_b = np.arange(boilers)[None, :]
    col = SIGNALS.index("steam_valve")
    gain, offset = p.fp.gain[:, col], p.fp.offset[:, col]
    for k in range(steps):
        fs, s = fleet_step(fleet, fs, rng, setup.faults)
        true = true_values(fleet, fs.plant, fs.valve)
        truth[k], valve[k] = true[:, cols], true[:, steam_col]
        rows, c = np.nonzero(s.emitted)
        samples = ts.Samples(rows, c, np.full(len(rows), s.t_s), s.seq[rows, c], s.value[rows, c])
        state, _ = ts.step(state, samples, p)
        if k >= warm_k and k % every_k == 0 and k + lead_k < steps:
            around = _schedule(fleet, fs, s.t_s + grid_s, steam_col)  # (len(grid_s), b)
            ahead = around[2 * ROUGH_S : 2 * ROUGH_S + len(plan_s)]  # the schedule from now on
            # planned at lead τ: the schedule at τ - late (a change at T planned at T + late)
            sent = np.clip(around[at, cols_b] + off[None, :], 0.0, 100.0)  # (len(ext), b)
            rough = sent[ROUGH_S : ROUGH_S + len(plan_s)]
            given: dict[str, tuple[ts.TwinParams, list[ts.Plan] | None]] = {
                "held": (p_held, None),
                "demand": (p, None),
                "plan": (p, _plans(plan_s, ahead)),
                "rough": (p, _plans(plan_s, rough)),
            }
            if "rough±60" in names:
                given["rough±60"] = (p, _spread(state, p, s.t_s + ext, sent, offset, gain))
            out = []
            for name in names:
                params, plans = given[name]
                fc = ts.forecast(
                    state,
                    params,
                    np.arange(boilers),
                    plans=plans,
                    demand_with_plan=name == "rough±60",
                )
                eb = engineering_bands(fc, params.model, params.rating)
                out.append({sg: tuple(a[-1] for a in eb[sg]) for sg in SIGS})
            issued.append((k, out, _published(state, p)))
    return {"truth": truth, "valve": valve, "issued": issued, "lead_k": lead_k}


def _spread(
    state: ts.TwinState,
    p: ts.TwinParams,
    t_s: np.ndarray,
    sent: np.ndarray,
    offset: np.ndarray,
    gain: np.ndarray,
) -> list[ts.Plan]:
    """The rough plan (len(t_s), b) as the live twin reads it when it says its times may be
    off by ROUGH_S (services.twin.plans.core_plan: each change spread over ± ROUGH_S)."""
    t0, now = state.filter.t_s, (state.filter.u[:, p.fp.am.roles.steam] - offset) / gain
    spread = [
        core_plan(
            VoyagePlan(
                source="bench",
                t_s=t_s.tolist(),
                steam_valve=sent[:, i].tolist(),
                timing_s=float(ROUGH_S),
            ),
            float(t0[i]),
            float(now[i]),
            LEAD_S,
        )
        for i in range(sent.shape[1])
    ]
    return [sp for sp in spread if sp is not None]  # every one applies here


def _plans(lead_s: np.ndarray, values: np.ndarray) -> list[ts.Plan]:
    """One steam-valve plan per boiler from positions (len(lead_s), b) [%]."""
    lead = lead_s.tolist()
    return [{"steam_valve": (lead, values[:, i].tolist())} for i in range(values.shape[1])]


def _schedule(fleet: Fleet, fs: FleetState, times_s: np.ndarray, col: int) -> np.ndarray:
    """The steam valve's scheduled position [%] at ``times_s`` (t, b): the voyage plan."""
    return np.stack(
        [true_values(fleet, fs.plant, scheduled_inputs(fleet, float(t)))[:, col] for t in times_s]
    )


def _published(state: ts.TwinState, p: ts.TwinParams) -> np.ndarray:
    """The published estimate now (b, len(SIGS)): persistence's forecast."""
    eng = ts.engineering(p, ts.estimate(state, p))
    return np.stack([eng["drum_level" if s == "level_a" else s][0] for s in SIGS], axis=1)


CLASSES = ("holding", "ramping", "settled", "ahead")
"""The true demand's state at issue time (see the module docstring)."""
MOVING = 1e-3
"""A steam valve [%] that moves more than this over a window is not holding."""


def demand_class(valve: np.ndarray, k: int, lead_k: int, per_s: int) -> np.ndarray:
    """Each boiler's CLASSES index at issue step k from the true valve (steps, b) [%]."""
    ramping = np.abs(valve[k] - valve[k - per_s]) > MOVING  # over the second before
    ahead = np.ptp(valve[k : k + lead_k + 1], axis=0) > MOVING
    before = np.ptp(valve[max(k - lead_k, 0) : k + 1], axis=0) > MOVING
    return np.select([ramping, ahead, before], [1, 3, 2], 0)


def report(
    model: str, boilers: int, hours: float, every_s: float, names: tuple[str, ...], split: bool
) -> None:
    rows: dict[str, list[np.ndarray]] = {}
    t0 = time.perf_counter()
    for seed in SEEDS[model]:
        v = _voyage(model, seed, boilers, hours, every_s, names)
        per_s = round(v["valve"].shape[0] / (hours * 3600.0))
        for k, out, now in v["issued"]:
            later = v["truth"][k + v["lead_k"]]
            changed = np.abs(v["valve"][k + v["lead_k"]] - v["valve"][k]) > 0.01
            rows.setdefault("class", []).append(demand_class(v["valve"], k, v["lead_k"], per_s))
            for j, sg in enumerate(SIGS):
                for name, fc in zip(names, out, strict=True):
                    mean, lo, hi = fc[sg]
                    rows.setdefault(f"{sg}:{name}:err", []).append(mean - later[:, j])
                    rows.setdefault(f"{sg}:{name}:in", []).append(
                        (later[:, j] >= lo) & (later[:, j] <= hi)
                    )
                rows.setdefault(f"{sg}:persist", []).append(now[:, j] - later[:, j])
                rows.setdefault(f"{sg}:changed", []).append(changed)
    cat = {key: np.concatenate(v) for key, v in rows.items()}
    n = cat["drum_pressure:changed"].size
    print(
        f"\n{model}: {len(SEEDS[model])} voyages × {boilers} boilers × {hours:g} h, a forecast "
        f"every {every_s:g} s ({n} outcomes, {time.perf_counter() - t0:.0f} s)"
    )
    print(
        f"{'signal':<14} {'demand':<8} {'RMS/persist all':>16} {'changed':>8} "
        f"{'90% band holds all':>19} {'changed':>8}"
    )
    for sg in SIGS:
        ch = cat[f"{sg}:changed"]
        pers = cat[f"{sg}:persist"]
        for name in names:
            err, inside = cat[f"{sg}:{name}:err"], cat[f"{sg}:{name}:in"]
            cells = [_skill(err, pers, np.ones_like(ch)), _skill(err, pers, ch)]
            cells += [float(np.mean(inside)), float(np.mean(inside[ch])) if ch.any() else np.nan]
            print(
                f"{sg:<14} {name:<8} {cells[0]:>16.2f} {cells[1]:>8.2f} "
                f"{cells[2]:>19.2f} {cells[3]:>8.2f}"
            )
        print(f"{'':<14} demand changed within the horizon in {float(np.mean(ch)):.2f} of issues")
    if split:
        breakdown(cat, names)


def breakdown(cat: dict[str, np.ndarray], names: tuple[str, ...]) -> None:
    """Per demand class: its share of issues, of persistence's and each forecast's squared
    error over all issues, its RMS against persistence's and its 90 % band's coverage; and
    the best a forecast without a plan can do if it did as the perfect plan does wherever
    the change was not still to come (``ahead`` kept as the learned forecast has it)."""
    cls = cat["class"]
    head = "".join(f" {nm + ' SSE':>13} {'RMS/p':>6} {'band':>5}" for nm in names)
    for sg in SIGS:
        pers = cat[f"{sg}:persist"]
        tot = {nm: float(np.sum(cat[f"{sg}:{nm}:err"] ** 2)) for nm in names}
        print(f"\n{sg}: {'class':<8} {'issues':>6} {'persist SSE':>11}{head}")
        for c, label in enumerate(CLASSES):
            m = cls == c
            cells = f"{'':<{len(sg) + 1}} {label:<8} {np.mean(m):>6.2f} "
            cells += f"{np.sum(pers[m] ** 2) / np.sum(pers**2):>11.2f}"
            for nm in names:
                err = cat[f"{sg}:{nm}:err"]
                cells += f" {np.sum(err[m] ** 2) / tot[nm]:>13.2f} {_skill(err, pers, m):>6.2f}"
                cells += f" {np.mean(cat[f'{sg}:{nm}:in'][m]) if m.any() else np.nan:>5.2f}"
            print(cells)
        if "plan" in names and "demand" in names:
            ahead = cls == CLASSES.index("ahead")
            best = np.where(ahead, cat[f"{sg}:demand:err"], cat[f"{sg}:plan:err"])
            at_best = _skill(best, pers, ahead | ~ahead)
            print(
                f"{'':<{len(sg) + 1}} without a plan at best (the perfect plan's error but "
                f"where the change is ahead): {at_best:.2f} of persistence"
            )


def _skill(err: np.ndarray, pers: np.ndarray, m: np.ndarray) -> float:
    """RMS error over the outcomes m, against persistence's."""
    if not m.any():
        return float("nan")
    return float(np.sqrt(np.mean(err[m] ** 2)) / np.sqrt(np.mean(pers[m] ** 2)))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="1-hour voyages, 4 boilers")
    ap.add_argument("--every", type=float, default=30.0, help="seconds between forecasts")
    ap.add_argument("--model", choices=("seed", "bell_astrom"), default=None)
    ap.add_argument(
        "--forecasts",
        default=",".join(FORECASTS),
        help=f"comma-separated, of {', '.join(FORECASTS)} (default: all)",
    )
    ap.add_argument(
        "--breakdown", action="store_true", help="split the outcomes by the demand's state"
    )
    ap.add_argument(
        "--seeds", default=None, help="comma-separated voyage seeds instead of the held-out ones"
    )
    args = ap.parse_args()
    if args.seeds is not None:
        try:
            seeds = tuple(int(x) for x in args.seeds.split(",") if x)
        except ValueError:
            ap.error(f"--seeds: integers separated by commas, got {args.seeds!r}")
        if not seeds:
            ap.error("--seeds: none given")
        for model in SEEDS:
            SEEDS[model] = seeds
    names = tuple(nm for nm in args.forecasts.split(",") if nm)
    bad = [nm for nm in names if nm not in FORECASTS]
    if bad or not names:
        ap.error(f"--forecasts: unknown {bad[0]!r}" if bad else "--forecasts: none given")
    hours, boilers = (1.0, 4) if args.quick else (2.0, 8)
    for model in (args.model,) if args.model else ("seed", "bell_astrom"):
        report(model, boilers, hours, args.every, names, args.breakdown)


if __name__ == "__main__":
    main()
