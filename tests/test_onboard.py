"""The fleet aboard: coefficients drawn per boiler, seeded determinism, both models, the
plant's input jumps, scenario faults, and what a fleet refuses to build."""

from __future__ import annotations

import numpy as np
import pytest

from tests.conftest import scenario_doc
from twin_core.model.instruments import default_rating, default_specs, with_overrides
from twin_core.model.models import get_model
from twin_core.model.rating import SIGNALS
from twin_core.model.scenario import ScenarioError, builtin, parse_scenario
from twin_core.model.simulate import simulate
from twin_core.plant.boiler import initial_state, make_plant, plant_step
from twin_core.plant.onboard import (
    build_fleet,
    fleet_step,
    initial_fleet_state,
    scenario_faults,
    time_at,
    true_values,
)
from twin_core.plant.voyage import generate_voyage, steam_schedule


def run(name: str, batch: int, steps: int, seed: int = 0, **kw):  # type: ignore[no-untyped-def]
    fleet = build_fleet(builtin(name), batch, np.random.default_rng(seed), **kw)
    state = initial_fleet_state(fleet)
    rng = np.random.default_rng(seed + 1)
    values = []
    for _ in range(steps):
        state, s = fleet_step(fleet, state, rng)
        values.append(np.where(s.emitted, s.value, np.nan))
    return fleet, state, np.stack(values)


def test_a_steam_valve_step_jumps_the_stepped_plant_as_the_simulation_does() -> None:
    # z is continuous across an input step and x jumps by J·Δu (twin_core/model/discretize.py)
    s = parse_scenario(scenario_doc("load_step_up", dt_s=0.1))
    tr = simulate(s)
    model = get_model(s.model)
    u = np.stack([tr[n][:, 0] for n in model.inputs], axis=-1)
    x_ref = np.stack([tr[n][:, 0] for n in model.states], axis=-1)
    plant = make_plant(model, model.param_set().arrays(1), s.dt_s)
    state = initial_state(plant, x_ref[:1], u[:1])
    for k in range(1, len(tr.time_s)):
        state = plant_step(plant, state, u[k - 1 : k])
        x = state.z + np.einsum("bij,bj->bi", plant.z_map.J, u[k : k + 1])  # type: ignore[union-attr]
        np.testing.assert_allclose(x[0], x_ref[k], rtol=1e-9, atol=1e-9)


def test_each_boiler_draws_its_own_coefficients_around_the_set() -> None:
    fleet, _, _ = run("in_port", 200, 1)
    ta1 = fleet.plant.params["ta1"]
    assert len(np.unique(ta1)) == 200
    assert np.std(np.log(ta1 / 30.0)) == pytest.approx(0.05, rel=0.2)
    same, _, _ = run("in_port", 3, 1, spread=0.0)
    np.testing.assert_array_equal(same.plant.params["ta1"], 30.0)


def test_the_same_seeds_give_the_same_fleet_and_streams() -> None:
    _, a_state, a = run("in_port", 3, 300, seed=4)
    _, b_state, b = run("in_port", 3, 300, seed=4)
    _, _, c = run("in_port", 3, 300, seed=5)
    np.testing.assert_array_equal(a, b)
    np.testing.assert_array_equal(a_state.plant.x, b_state.plant.x)
    assert not np.array_equal(np.nan_to_num(a), np.nan_to_num(c))


def test_a_bumpless_start_stays_at_steady_state_in_engineering_units() -> None:
    fleet, state, values = run("in_port", 2, 600, spread=0.0)
    p = values[:, :, SIGNALS.index("drum_pressure")]
    level = values[:, :, SIGNALS.index("level_a")]
    assert np.nanmean(p) == pytest.approx(16.0, abs=0.01)
    assert abs(np.nanmean(level)) < 0.5
    assert time_at(fleet, state.step) == pytest.approx(60.0)


def test_the_bell_astrom_fleet_runs_a_voyage_under_its_governors() -> None:
    s = builtin("steam_valve_step")
    profile = generate_voyage(np.random.default_rng(0), 600.0, scale=0.05, start="sea")
    fleet = build_fleet(s, 2, np.random.default_rng(0), steam=steam_schedule(profile, s.model))
    state = initial_fleet_state(fleet)
    rng = np.random.default_rng(1)
    for _ in range(3000):
        state, samples = fleet_step(fleet, state, rng)
    true = true_values(fleet, state.plant, state.valve)
    assert np.isfinite(true).all()
    p = true[:, SIGNALS.index("drum_pressure")]
    assert ((p > 90.0) & (p < 120.0)).all()  # bar(g), around 105.9
    assert samples.t_s == pytest.approx(299.9)


def test_scenario_faults_are_validated_and_expanded_per_boiler() -> None:
    doc = scenario_doc("in_port")
    doc["faults"] = [
        {"kind": "stuck", "target": "level_a", "start_s": 30, "boilers": [2]},
        {"fault_id": "leak", "kind": "steam_leak", "start_s": 60, "magnitude": 0.1},
    ]
    s = parse_scenario(doc)
    faults = scenario_faults(s, 3, SIGNALS)
    assert [(f.fault_id, f.boiler, f.target) for f in faults] == [
        ("stuck-1", 1, "level_a"),
        ("leak", 0, "steam"),
        ("leak", 1, "steam"),
        ("leak", 2, "steam"),
    ]
    with pytest.raises(ValueError, match=r"faults\.0\.boilers: no boiler 2"):
        scenario_faults(s, 1, SIGNALS)
    for bad, field in [
        ({"kind": "stuck", "target": "level_c", "start_s": 0}, "target"),
        ({"kind": "flame_failure", "start_s": 0, "magnitude": 2}, "magnitude"),
        ({"kind": "bias", "target": "level_a", "start_s": 5, "end_s": 1}, "end_s"),
        ({"kind": "bias", "target": "level_a", "start_s": 5, "boilers": [0]}, "boilers"),
        ({"kind": "bias", "target": "level_a", "start_s": 5, "colour": 1}, "colour"),
    ]:
        doc["faults"] = [bad]
        with pytest.raises(ScenarioError, match=field):
            parse_scenario(doc)
    doc["faults"] = [{"fault_id": "x", "kind": "nan", "target": "level_a", "start_s": 1}] * 2
    with pytest.raises(ScenarioError, match="fault_id must not repeat"):
        parse_scenario(doc)


def test_a_fleet_refuses_what_cannot_run_aboard() -> None:
    doc = scenario_doc("steam_valve_step")
    doc["inputs"]["u2"] = {"kind": "pid", "setpoint": 66.0, "kp": 0.01}  # governed on x2 (MW)
    with pytest.raises(ValueError, match=r"inputs\.u2"):
        build_fleet(parse_scenario(doc), 1, np.random.default_rng(0))
    fast = with_overrides(default_specs(default_rating("seed")), {"level_a": {"rate_hz": 50.0}})
    with pytest.raises(ValueError, match="sensor level_a: 50 Hz"):
        build_fleet(builtin("in_port"), 1, np.random.default_rng(0), specs=fast)
    with pytest.raises(ValueError, match="boilers"):
        build_fleet(builtin("in_port"), 0, np.random.default_rng(0))
