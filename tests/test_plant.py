"""The step-at-a-time plant matches the offline simulation; ratings round-trip."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from tests.conftest import scenario_doc
from twin_core.model.models import BELL_ASTROM, SEED, get_model
from twin_core.model.rating import SIGNALS, VARIABLE, Rating, to_engineering, to_model
from twin_core.model.scenario import parse_scenario
from twin_core.model.simulate import simulate
from twin_core.plant.boiler import InputFaults, initial_state, make_plant, plant_step


@pytest.mark.parametrize("name", ["steam_valve_open_loop", "feed_pump_trip"])
def test_stepping_the_plant_with_the_recorded_inputs_reproduces_the_simulation(name: str) -> None:
    s = parse_scenario(scenario_doc(name))
    tr = simulate(s)
    model = get_model(s.model)
    u = np.stack([tr[n][:, 0] for n in model.inputs], axis=-1)  # (T, m)
    x_ref = np.stack([tr[n][:, 0] for n in model.states], axis=-1)
    plant = make_plant(model, model.param_set().arrays(1), s.dt_s)
    state = initial_state(plant, x_ref[:1], u[:1])
    for k in range(1, len(tr.time_s)):
        state = plant_step(plant, state, u[k - 1 : k])
        if np.array_equal(u[k], u[k - 1]):  # else the sample at k has the new inputs' jump
            np.testing.assert_allclose(state.x[0], x_ref[k], rtol=1e-9, atol=1e-9)


def test_a_steam_leak_is_extra_steam_draw_and_a_feed_pump_failure_a_lost_gain() -> None:
    plant = make_plant(SEED, SEED.param_set().arrays(2), 0.1)
    u = np.array([[0.672, 0.34, 0.3], [0.672, 0.34, 0.3]])
    state0 = initial_state(plant, np.ones((2, 2)), u)
    faults = InputFaults.none(2, 3)
    faults.offset[1, 2] = 0.1  # boiler 1: a leak of 10 % rated steam
    a = plant_step(plant, state0, u, faults)
    assert a.u_eff[1, 2] == pytest.approx(0.4)
    # a leak is a steam-valve opening nobody sees: pressure drops at once, level swells
    assert a.x[1, 0] < a.x[0, 0] and a.x[1, 1] > a.x[0, 1]
    later = a
    for _ in range(300):
        later = plant_step(plant, later, u, faults)
    assert later.x[1, 1] < later.x[0, 1] - 0.05  # then the level falls
    faults = InputFaults.none(2, 3)
    faults.gain[0, 1] = 0.0  # boiler 0: feed pump lost
    b = plant_step(plant, state0, u, faults)
    assert b.u_eff[0, 1] == 0.0 and b.x[0, 1] < b.x[1, 1]


@given(value=st.floats(-1e3, 1e3), signal=st.sampled_from(SIGNALS))
def test_seed_ratings_round_trip(value: float, signal: str) -> None:
    rating = Rating()
    var = VARIABLE["seed"][signal]
    values = {n: np.zeros(1) for n in ("phi_k", "phi_y", "mu_g", "mu_v", "mu_p")}
    values[var] = np.array([value])
    eng = to_engineering(SEED, rating, values)[signal]
    assert to_model(SEED, rating, signal, eng)[0] == pytest.approx(value, rel=1e-12, abs=1e-12)


def test_engineering_units_at_the_nominal_points() -> None:
    eng = to_engineering(
        SEED,
        Rating(),
        {
            "phi_k": np.array([1.0]),
            "phi_y": np.array([0.9]),
            "mu_g": np.array([0.5]),
            "mu_v": np.array([0.1]),
            "mu_p": np.array([0.5]),
        },
    )
    assert eng["drum_pressure"][0] == 16.0 and eng["level_a"][0] == pytest.approx(-50.0)
    assert eng["fuel_valve"][0] == 50.0 and eng["steam_flow"][0] == 10.0
    x = {
        "x1": np.array([108.0]),
        "y3": np.array([0.01]),
        "u1": np.array([0.34]),
        "u2": np.array([0.69]),
        "u3": np.array([0.436]),
    }
    ba = to_engineering(BELL_ASTROM, Rating(), x)
    assert ba["drum_pressure"][0] == pytest.approx(105.9, abs=0.1)
    assert ba["level_b"][0] == pytest.approx(10.0)
    assert ba["steam_flow"][0] == pytest.approx(3.6 * (1.1 * 0.69 - 0.19) * 108)
    with pytest.raises(ValueError, match=r"rating\.level_span_mm"):
        Rating(level_span_mm=0)
