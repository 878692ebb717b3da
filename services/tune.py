"""``boiler-twin tune``: PI gains for a boiler's governors from its (calibrated) model over
scenarios (twin_core.model.tuning), with the current gains and the SIMC rule as baselines
in the same run; the tuned scenario files, a table and a before/after plot (docs/tune.md).
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from dashboards.tuning_plots import write_before_after
from services.manifest import ALL_BOILERS, coefficient_sets
from twin_core.model import scenario as scenarios
from twin_core.model import tuning
from twin_core.model.instruments import default_rating, default_specs
from twin_core.model.models import get_model
from twin_core.model.rating import to_model
from twin_core.model.scenario import Pid, Scenario, evaluate_schedule, measured_of
from twin_core.model.simulate import simulate
from twin_core.plant.voyage import generate_voyage, steam_schedule
from twin_core.twin.alarms import builtin_alarm_set

IDENTIFY = {"seed": "load_step_up", "bell_astrom": "steam_valve_step"}
"""The built-in scenario at steady state each model's SIMC step tests start from."""
STEAM_INPUT = {"seed": "mu_p", "bell_astrom": "u2"}


HOLD_S = 60.0
"""A voyage scenario holds its base's steady demand this long, then ramps to the voyage
over as long again: it starts at steady state, not with a load its valves are not at."""


def voyage_scenario(base: Scenario, seed: int, duration_s: float) -> Scenario:
    """``base`` (its governors, its steady initial state and demand) with a voyage's steam
    demand (twin_core.plant.voyage, seed ``seed``, legs shortened ×0.25, from sea) after
    ``HOLD_S`` of the base's demand and a ramp of as long, ``duration_s`` in all."""
    steam = STEAM_INPUT[base.model]
    spec = base.inputs[steam]
    assert not isinstance(spec, Pid)
    start = float(evaluate_schedule(spec, np.zeros(1), base.dt_s)[0])
    lead = 2 * HOLD_S
    profile = generate_voyage(
        np.random.default_rng(seed), duration_s - lead, scale=0.25, start="sea"
    )
    table = steam_schedule(profile, base.model)
    table = table.model_copy(
        update={
            "times_s": [0.0, HOLD_S, *(t + lead for t in table.times_s)],
            "values": [start, start, *table.values],
        }
    )
    inputs = {**base.inputs, steam: table}
    return base.model_copy(
        update={
            "name": f"voyage-{seed}",
            "description": f"voyage demand (seed {seed}) under {base.name}'s governors",
            "duration_s": duration_s,
            "inputs": inputs,
        }
    )


def resolve(spec: str, model: str | None) -> Scenario:
    """A scenario by name, file, or ``voyage[:SEED[:SECONDS]]`` (a voyage's demand on the
    model's steady-state scenario)."""
    if spec.startswith("voyage"):
        parts = spec.split(":")
        try:
            seed = int(parts[1]) if len(parts) > 1 else 1
            seconds = float(parts[2]) if len(parts) > 2 else 1800.0
        except ValueError:
            raise ValueError(f"--scenario {spec}: expected voyage:SEED:SECONDS") from None
        base = scenarios.builtin(IDENTIFY[model or "seed"])
        return voyage_scenario(base, seed, seconds)
    return scenarios.resolve(spec)


def level_limits(model: str) -> tuple[float, float]:
    """The drum level's low and high alarm set points [mm] of the model's builtin set."""
    lows: list[float] = []
    highs: list[float] = []
    for d in builtin_alarm_set(model).defs:
        if d.signal in ("level_a", "level_est") and d.kind == "process":
            (lows if d.comparison in ("<", "<=") else highs).append(d.setpoint)
    if not lows or not highs:
        raise ValueError(f"the {model} alarm set has no low and high level alarms")
    return float(max(lows)), float(min(highs))  # the first alarms either side


MEASURED_BY = {"phi_k": "drum_pressure", "x1": "drum_pressure", "phi_y": "level_a", "y3": "level_a"}
"""The transmitter that measures each governed variable."""


def sensor_noise(scenario: Scenario) -> dict[str, float]:
    """Each governor's transmitter noise (1σ) in the model's units of its variable."""
    model = get_model(scenario.model)
    rating = default_rating(scenario.model)
    specs = {sp.signal: sp for sp in default_specs(rating)}
    out = {}
    for name in tuning.governed(scenario):
        signal = MEASURED_BY.get(measured_of(scenario, name))
        if signal is None:
            continue
        sigma = np.array([0.0, specs[signal].noise_std])
        a, b = to_model(model, rating, signal, sigma)
        out[name] = abs(float(b - a))
    return out


def params_file(path: Path | None, boiler: str | None) -> dict[str, float]:
    """Coefficients: ``{"k": 0.9}``, ``{"params": {...}}``, or a calibration's result
    (``boiler`` picks one of its boilers; services.manifest.coefficient_sets)."""
    if path is None:
        return {}
    sets = coefficient_sets(path)
    if ALL_BOILERS in sets:
        return sets[ALL_BOILERS]
    if boiler is None:
        if len(sets) != 1:
            raise ValueError(f"--params {path}: holds {len(sets)} boilers; --boiler picks one")
        return next(iter(sets.values()))
    if boiler not in sets:
        raise ValueError(f"--params {path}: no boiler {boiler!r}; boilers: {', '.join(sets)}")
    return sets[boiler]


UNITS = {"drum_pressure": ("pressure", "bar·s"), "level_a": ("level", "mm·s")}


def _row(
    name: str,
    g: tuning.Gains,
    sc: tuning.Scores,
    k: int,
    scenario: Scenario,
    first: Scenario,
    spec: tuning.TuningSpec,
    cost: float,
) -> dict[str, Any]:
    """One row of the table: a set of gains on one scenario, each governor's figures
    named after the variable it governs (pressure, level) with their units."""
    row: dict[str, Any] = {"gains": name, "scenario": scenario.name, "cost": cost}
    noise = tuning.valve_noise(spec, g.kp[None], g.inputs)[0]
    for j, inp in enumerate(g.inputs):
        var, _ = UNITS.get(MEASURED_BY.get(measured_of(first, inp), ""), (inp, ""))
        row[f"{var}_kp ({inp})"] = float(g.kp[j])
        row[f"{var}_ki ({inp})"] = float(g.ki[j])
        row[f"{var}_iae"] = float(sc.iae[0, k, j])
        row[f"{var}_overshoot_pct"] = 100 * float(sc.overshoot[0, k, j])
        row[f"{var}_valve_travel"] = float(sc.travel[0, k, j])
        row[f"{var}_valve_max_rate_pct_s"] = 100 * float(sc.max_rate[0, k, j])
        row[f"{var}_valve_noise_pct"] = 100 * float(noise[j])
    row["level_min_mm"] = float(sc.level_min_mm[0, k])
    row["level_max_mm"] = float(sc.level_max_mm[0, k])
    return row


@dataclass(frozen=True)
class TuneOutputs:
    result: tuning.TuningResult
    table: list[dict[str, Any]]
    files: list[Path]
    sensitivity: dict[str, dict[str, float]]


def run(
    specs: Sequence[str],
    out_dir: Path,
    *,
    params: dict[str, float],
    spread: float = 0.05,
    draws: int = 20,
    maxiter: int = 40,
    seed: int = 0,
) -> TuneOutputs:
    """Tune over the scenarios ``specs``; write DIR/tuned-*.json, DIR/tuning.json and
    DIR/before_after.png."""
    first = resolve(specs[0], None)
    chosen = [first] + [resolve(s, first.model) for s in specs[1:]]
    model = get_model(first.model)
    model.param_set().with_overrides(params, model.param_specs)  # names a wrong coefficient
    rating = default_rating(first.model)
    spec = tuning.TuningSpec(
        scenarios=tuple(chosen),
        params=params,
        rating=rating,
        level_limits_mm=level_limits(first.model),
        sensor_std=sensor_noise(first),
    )
    identify = scenarios.builtin(IDENTIFY[first.model])
    result = tuning.tune(spec, identify=identify, seed=seed, maxiter=maxiter)
    out_dir.mkdir(parents=True, exist_ok=True)
    gains = {"current": result.current, "tuned": result.tuned}
    if result.simc is not None:
        gains["simc"] = result.simc
    table = [
        _row(name, g, result.scores[name], k, sc_, first, spec, result.costs[name])
        for name, g in gains.items()
        for k, sc_ in enumerate(chosen)
    ]
    rng = np.random.default_rng(seed + 1)
    nominal = model.param_set().with_overrides(params, model.param_specs).values
    drawn = {n: float(v) * np.exp(rng.normal(0.0, spread, draws)) for n, v in nominal.items()}
    sens = {}
    for name in ("current", "tuned"):
        fig = tuning.sensitivity(spec, gains[name], drawn)
        sens[name] = {
            "relative_iae_median": float(np.median(fig["relative_iae"])),
            "relative_iae_p90": float(np.quantile(fig["relative_iae"], 0.9)),
            "level_margin_min_mm": float(fig["level_margin_mm"].min()),
            "violated": int(fig["violated"].sum()),
            "draws": draws,
        }
    files = []
    for s in chosen:
        path = out_dir / f"tuned-{s.name}.json"
        tuned = tuning.with_gains(s, result.tuned)
        path.write_text(tuned.model_dump_json(by_alias=True, exclude_none=True, indent=1))
        files.append(path)
    runs = [
        {name: simulate(tuning.with_gains(s, g), params={k: np.array(v) for k, v in params.items()})
         for name, g in gains.items()}
        for s in chosen
    ]  # fmt: skip
    files.append(write_before_after(runs, rating, out_dir / "before_after.png", first.model))
    doc = {
        "model": first.model,
        "params": params,
        "gains": {k: v.as_dict() for k, v in gains.items()},
        "simc_fits": result.simc_fits,
        "units": {"pressure_iae": "bar·s", "level_iae": "mm·s", "valve_travel": "travel"},
        "edges": result.edges,
        "costs": result.costs,
        "evaluations": result.evaluations,
        "table": table,
        "sensitivity": {"spread": spread, **sens},
    }
    (out_dir / "tuning.json").write_text(json.dumps(doc, indent=1))
    files.append(out_dir / "tuning.json")
    return TuneOutputs(result, table, files, sens)
