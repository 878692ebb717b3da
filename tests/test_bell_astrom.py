"""The Bell–Åström model against model.md §2."""

from __future__ import annotations

import numpy as np

from tests.conftest import scenario_doc
from twin_core.model.models import BELL_ASTROM
from twin_core.model.scenario import parse_scenario
from twin_core.model.simulate import simulate
from twin_core.model.terms import evaluate_rates

X0 = np.array([[108.0, 66.65, 427.9]])
U0 = np.array([[0.340, 0.690, 0.436]])
PRM = BELL_ASTROM.param_set().arrays(1)


def rates(x: np.ndarray, u: np.ndarray) -> np.ndarray:
    return evaluate_rates(BELL_ASTROM.definition, x, u, PRM)


def test_the_published_operating_point_is_an_equilibrium_with_level_near_zero() -> None:
    # the published figures are rounded: derivatives and y3 vanish to about 3e-4
    assert np.abs(rates(X0, U0)).max() < 3e-4
    assert abs(BELL_ASTROM.output_fn(X0, U0)[0, 0]) < 3e-4


def test_the_rates_match_the_published_equations() -> None:
    rng = np.random.default_rng(1)
    x = X0 * rng.uniform(0.8, 1.2, size=(50, 3))
    u = rng.uniform(0.0, 1.0, size=(50, 3))
    x1, x2, _ = x.T
    u1, u2, u3 = u.T
    expected = np.stack(
        [
            -0.0018 * u2 * x1**1.125 + 0.9 * u1 - 0.15 * u3,
            ((0.73 * u2 - 0.16) * x1**1.125 - x2) / 10,
            (141 * u3 - (1.1 * u2 - 0.19) * x1) / 85,
        ],
        axis=1,
    )
    np.testing.assert_allclose(rates(x, u), expected, rtol=1e-12)


def test_density_is_an_integrating_mode() -> None:
    eps = 1e-3
    j = np.empty((3, 3))
    for k in range(3):
        dx = np.zeros((1, 3))
        dx[0, k] = eps
        j[:, k] = (rates(X0 + dx, U0) - rates(X0 - dx, U0))[0] / (2 * eps)
    assert abs(j[2, 2]) < 1e-12  # ∂f3/∂x3 = 0
    assert np.min(np.abs(np.linalg.eigvals(j))) < 1e-9  # a zero eigenvalue


def test_opening_the_steam_valve_swells_the_level_at_once_then_it_falls() -> None:
    tr = simulate(parse_scenario(scenario_doc("steam_valve_open_loop")))
    k = int(np.argmin(np.abs(tr.time_s - 20.0)))
    y3 = tr["y3"][:, 0]
    assert y3[k] - y3[k - 1] > 0.02  # jumps up with the valve
    assert y3[-1] < y3[k - 1] - 0.02  # then falls below where it started


def test_more_feed_water_dips_the_level_before_it_rises() -> None:
    doc = scenario_doc("steam_valve_open_loop")
    doc["inputs"]["u2"] = {"kind": "constant", "value": 0.69}
    doc["inputs"]["u3"] = {"kind": "step", "at_s": 20, "before": 0.436, "after": 0.5}
    tr = simulate(parse_scenario(doc))
    k = int(np.argmin(np.abs(tr.time_s - 20.0)))
    y3 = tr["y3"][:, 0]
    assert y3[k] < y3[k - 1]  # shrink at once
    assert y3[-1] > y3[k - 1] + 0.05  # then rises


def test_closed_loop_holds_pressure_and_level_after_a_steam_valve_step() -> None:
    tr = simulate(parse_scenario(scenario_doc("steam_valve_step")))
    assert abs(tr.at(600, "x1") - 108.0) < 0.5
    assert abs(tr["y3"][:, 0]).max() < 0.05
    du1 = np.abs(np.diff(tr["u1"][:, 0])) / 0.1
    assert du1.max() <= 0.007 + 1e-9  # the published fuel-rate limit


def test_the_closed_loop_starts_bumpless_from_the_governors_integrals() -> None:
    tr = simulate(parse_scenario(scenario_doc("steam_valve_step")))
    np.testing.assert_allclose(tr["u3"][:10, 0], 0.436, atol=1e-3)
    np.testing.assert_allclose(tr["u1"][:10, 0], 0.34, atol=1e-3)
