"""Governor tuning (twin_core/model/tuning.py, boiler-twin tune): the search beats the
current gains within its constraints, the SIMC baseline comes from fits that recover
known step responses, and the command writes scenario files that run."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from services.tune import level_limits, resolve, sensor_noise
from tests.processes import run_cli
from twin_core.model import scenario as sc
from twin_core.model import tuning


def test_overshoot_is_measured_beyond_the_set_point_once_reached() -> None:
    t = np.linspace(0, 10, 101)
    rising = 1 - np.exp(-t) + 0.2 * np.exp(-((t - 3) ** 2))  # reaches 1, goes 0.2 over
    flat = np.ones_like(t)  # starts at the set point: no overshoot
    falling = 2 - (1 - np.exp(-t))  # from above, never below: none
    y = np.stack([rising, flat, falling], axis=1)
    got = tuning.overshoot(y, 1.0)
    assert got[0] == pytest.approx(0.2 * np.exp(0) - np.exp(-3), abs=0.02)
    assert got[1] == 0.0 and got[2] == 0.0


@pytest.mark.parametrize(("k", "tau", "theta"), [(2.0, 30.0, 1.5), (-0.5, 8.0, 0.0)])
def test_a_first_order_step_response_is_fitted(k: float, tau: float, theta: float) -> None:
    t = np.linspace(0, 200, 2001)
    y = k * 0.05 * np.where(t > theta, 1 - np.exp(-(t - theta) / tau), 0.0)
    f = tuning._fit(t, y, 0.05)
    assert f["kind"] == "foptd"
    assert f["k"] == pytest.approx(k, rel=1e-3) and f["tau_s"] == pytest.approx(tau, rel=1e-2)
    assert f["theta_s"] == pytest.approx(theta, abs=0.05)


def test_an_integrating_step_response_is_fitted() -> None:
    t = np.linspace(0, 100, 1001)
    y = 0.03 * 0.05 * np.maximum(t - 2.0, 0.0)
    f = tuning._fit(t, y, 0.05)
    assert f["kind"] == "integrating" and f["k"] == pytest.approx(0.03, rel=1e-3)
    assert f["theta_s"] == pytest.approx(2.0, abs=0.05)


def test_the_search_beats_the_current_gains_within_its_constraints() -> None:
    scenario = sc.builtin("load_step_up")
    spec = tuning.TuningSpec(
        scenarios=(scenario,),
        level_limits_mm=level_limits("seed"),
        sensor_std=sensor_noise(scenario),
    )
    r = tuning.tune(spec, identify=scenario, maxiter=6, popsize=6)
    assert r.costs["tuned"] < 0.8 * r.costs["current"]
    cur, new = r.scores["current"], r.scores["tuned"]
    assert (new.iae / cur.iae).mean() < 0.8  # the mean relative IAE, as the score weighs it
    assert (new.travel <= spec.max_travel_ratio * cur.travel + 1e-9).all()
    # the transmitters' noise through kp: at most 5 % of a valve's travel (1σ)
    assert (tuning.valve_noise(spec, r.tuned.kp[None], r.tuned.inputs) <= 0.05 + 1e-9).all()
    assert sensor_noise(scenario)["mu_v"] == pytest.approx(4.0 / 500.0)
    lo, hi = spec.level_limits_mm
    assert new.level_min_mm.min() >= lo + spec.level_margin_mm
    assert new.level_max_mm.max() <= hi - spec.level_margin_mm
    assert r.simc is not None and (r.simc.kp > 0).all() and (r.simc.ki > 0).all()
    # the feed loop integrates (level), the fuel loop settles (pressure)
    assert r.simc_fits["mu_v"]["kind"] == "integrating"
    assert r.simc_fits["mu_g"]["kind"] == "foptd"
    # the tuned scenario runs as a scenario file with the gains found
    tuned = tuning.with_gains(scenario, r.tuned)
    again = tuning.evaluate(
        spec, tuning.current_gains(tuned).kp[None], tuning.current_gains(tuned).ki[None]
    )
    np.testing.assert_allclose(again.iae, new.iae, rtol=1e-12)


def test_a_diverging_candidate_is_rejected_not_chosen() -> None:
    scenario = sc.builtin("load_step_up")
    spec = tuning.TuningSpec(scenarios=(scenario,), level_limits_mm=level_limits("seed"))
    cur = tuning.current_gains(scenario)
    wild = np.array([[-50.0, -50.0]])  # positive feedback: the loops run away
    scores = tuning.evaluate(spec, wild, np.array([[-5.0, -5.0]]))
    base = tuning.evaluate(spec, cur.kp[None], cur.ki[None])
    assert tuning.cost(spec, scores, base, cur.inputs)[0] >= tuning.PENALTY


def test_a_voyage_scenario_carries_the_voyage_demand() -> None:
    v = resolve("voyage:3:600", "seed")
    assert v.name == "voyage-3" and v.duration_s == 600
    steam = v.inputs["mu_p"]
    assert steam.kind == "table"
    # it starts at its base's steady demand (0.3) and holds it, then ramps to the voyage
    assert steam.times_s[:2] == [0.0, 60.0] and steam.values[:2] == [0.3, 0.3]


def test_the_command_writes_scenarios_that_run_and_says_what_is_wrong(tmp_path: Path) -> None:
    out = run_cli("tune", "--scenario", "load_step_up", "--out", str(tmp_path / "t"),
                  "--maxiter", "2", "--draws", "3", timeout_s=300)  # fmt: skip
    assert out.returncode == 0, out.stderr
    assert "tuned mu_g, mu_v" in out.stdout and "sensitivity (3 draws" in out.stdout
    doc = json.loads((tmp_path / "t" / "tuning.json").read_text())
    assert set(doc["gains"]) == {"current", "simc", "tuned"}
    assert (tmp_path / "t" / "before_after.png").stat().st_size > 10_000
    ran = run_cli("scenario", "run", str(tmp_path / "t" / "tuned-load_step_up.json"),
                  "--out", str(tmp_path / "run"), "--quiet")  # fmt: skip
    assert ran.returncode == 0, ran.stderr
    (tmp_path / "p.json").write_text('{"no_such": 1}')
    bad = run_cli("tune", "--scenario", "load_step_up", "--out", str(tmp_path / "u"),
                  "--params", str(tmp_path / "p.json"), timeout_s=60)  # fmt: skip
    assert bad.returncode == 2 and len(bad.stderr.strip().splitlines()) == 1, bad.stderr
    assert "no_such" in bad.stderr
