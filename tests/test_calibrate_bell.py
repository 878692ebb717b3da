"""Calibration of the Bell–Åström model (twin_core/model/calibrate_bell.py, docs/calibrate.md
"bell_astrom"): simulated boiler-turbines with known coefficients, fitted from their voyage.

Seeds 9611-9613 are used nowhere else (the method was tried on 9601; the figures in the
docs are of 9801). The fit recovers what it calls determined within its 95 % intervals;
what no sensor sees (the turbine's c_e, e_0, tau_e) and the density equation's scale
(tau_r) are held and say why; the command fits a bell_astrom CSV into a result that a
manifest takes per boiler, and a result of another model or too short a voyage is one
line and status 2.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from bench.calibrate import voyage_samples, write_csv
from services import manifest
from services.calibrate import CalibrateError, calibrate
from services.manifest import ManifestError, coefficient_sets
from tests.processes import run_cli
from twin_core.model import calibrate as cal
from twin_core.model import calibrate_bell as bell
from twin_core.model.models import bell_astrom, get_model
from twin_core.twin.fleet import FleetTwin, TwinConfig

BELL = get_model("bell_astrom")
PRESSURE = {"c_s", "c_f", "c_w"}
DENSITY = {"c_r", "c_v", "r_0"}


def _voyage(seed: int, seconds: float, **kw: object) -> tuple[cal.Voyage, dict[str, np.ndarray]]:
    rec = voyage_samples(2, seconds, seed, voyage_scale=0.25, model="bell_astrom", **kw)  # type: ignore[arg-type]
    v = bell.grid(BELL, rec.rating, rec.names, rec.boiler, rec.signal, rec.t_s, rec.value)
    return v, rec.truth


@pytest.fixture(scope="module")
def voyage() -> tuple[cal.Voyage, dict[str, np.ndarray]]:
    """Two boiler-turbines, 30 minutes of a voyage whose load changes every few minutes."""
    return _voyage(9611, 1800.0)


def test_the_filter_s_equations_are_the_model_s() -> None:
    """The compiled filter's right-hand side and level are the model's DEFINITION and
    output (evaluate_rates / level), at random states, inputs and coefficients."""
    from twin_core.model.terms import evaluate_rates

    rng = np.random.default_rng(1)
    x = np.stack([rng.uniform(80, 130, 50), rng.uniform(20, 100, 50), rng.uniform(300, 500, 50)], 1)
    u = rng.uniform(0.05, 0.95, (50, 3))
    nominal = BELL.param_set().values
    p = {k: v * rng.uniform(0.9, 1.1, 50) for k, v in nominal.items()}
    rates = evaluate_rates(BELL.definition, x, u, p)
    ours = bell_astrom.pressure_rate(
        x[:, 0], u[:, 0], u[:, 1], u[:, 2], p["c_s"], p["c_f"], p["c_w"]
    )
    np.testing.assert_allclose(ours, rates[:, 0], rtol=1e-12)
    dens = bell_astrom.density_rate(
        x[:, 0], u[:, 1], u[:, 2], p["c_r"], p["c_v"], p["r_0"], p["tau_r"]
    )
    np.testing.assert_allclose(dens, rates[:, 2], rtol=1e-12)
    lev = np.array([bell._level(*x[i, [0, 2]], *u[i]) for i in range(50)])
    np.testing.assert_allclose(lev, bell_astrom.level(x, u), rtol=1e-12, atol=1e-15)


@pytest.mark.timeout(120)
def test_the_fit_recovers_the_truth_within_its_intervals(
    voyage: tuple[cal.Voyage, dict[str, np.ndarray]],
) -> None:
    """The pressure balance's coefficients are determined within the 5 % tolerance and
    hold their truth; the turbine's and tau_r are held with their reason. At a tolerance
    of 0.15 the density's three are determined too (their ratios to tau_r, their
    intervals counting tau_r's spread), and their 60 s level forecast is the true model's."""
    v, truth = voyage
    result = bell.calibrate(v, BELL, v_rating())
    for i, fit in enumerate(result.fits):
        assert set(fit.params) >= PRESSURE, fit.undetermined
        for name in fit.params:
            e = fit.estimate(name)
            assert e.half_width <= 0.05 * abs(e.nominal)
            assert abs(e.value - truth[name][i]) <= e.half_width, (fit.boiler, name)
        for name in bell_astrom.ELECTRIC:
            e = fit.estimate(name)
            assert not e.determined and "electric-output reading" in e.excitation
        assert "ratios to tau_r" in fit.estimate("tau_r").excitation
        assert 0.8 < fit.rms["level"] < 1.25 and 0.8 < fit.rms["drum_pressure"] < 1.25
    wide = bell.calibrate(v, BELL, v_rating(), options=cal.Options(tolerance=0.15))
    for i, fit in enumerate(wide.fits):
        assert set(fit.params) >= PRESSURE | DENSITY, fit.undetermined
        tau_r = fit.estimate("tau_r").value  # held: nominal
        for name in DENSITY:
            e = fit.estimate(name)
            # what the voyage determines is the ratio to tau_r, within 2 %; the interval
            # of the coefficient itself has tau_r's spread in it (its coverage over 50
            # boilers: docs/calibrate.md)
            ratio = (e.value / tau_r) / (truth[name][i] / truth["tau_r"][i])
            assert abs(ratio - 1.0) < 0.02, (fit.boiler, name, ratio)
            assert e.half_width > 0.05 * abs(e.nominal)
    true_sets = [{k: float(t[i]) for k, t in truth.items()} for i in range(2)]
    fitted = bell.prediction_error(v, BELL, v_rating(), [f.params for f in wide.fits])
    exact = bell.prediction_error(v, BELL, v_rating(), true_sets)
    nominal = bell.prediction_error(v, BELL, v_rating(), {})
    assert fitted["level_mm"] < 1.3 * exact["level_mm"] < 0.5 * nominal["level_mm"]
    assert fitted["drum_pressure_bar"] < 0.5 * nominal["drum_pressure_bar"]


def v_rating() -> cal.Rating:
    from twin_core.model.instruments import default_rating

    return default_rating("bell_astrom")


@pytest.mark.timeout(120)
def test_a_voyage_that_does_not_excite_a_coefficient_reports_it_held() -> None:
    """At one steady load (the scenario's demand: the steam valve still after its step at
    60 s) the steam valve's and the feed's shares of the pressure and density balances
    cannot be told apart: at least one of them is reported undetermined, at nominal,
    with what would determine it."""
    v, _ = _voyage(9612, 900.0, demand="scenario")
    result = bell.calibrate(v, BELL, v_rating())
    for fit in result.fits:
        held = [e for e in fit.estimates if not e.determined and e.name not in bell.HELD]
        assert held, fit.params
        for e in held:
            assert e.value == e.nominal and e.half_width == float("inf")
            assert e.excitation and e.correlated_with


@pytest.fixture(scope="module")
def logged(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A data logger's CSV of two simulated boiler-turbines, 20 min of a voyage."""
    path = tmp_path_factory.mktemp("csv") / "bell.csv"
    write_csv(voyage_samples(2, 1200.0, 9613, voyage_scale=0.25, model="bell_astrom"), path)
    return path


@pytest.mark.timeout(200)
def test_the_command_writes_a_result_the_manifest_and_the_twin_take(
    logged: Path, tmp_path: Path
) -> None:
    out = tmp_path / "params.json"
    done = run_cli("calibrate", str(logged), "--out", str(out), "--model", "bell_astrom",
                   timeout_s=180)  # fmt: skip
    assert done.returncode == 0, done.stderr
    doc = json.loads(out.read_text())
    assert doc["schema"] == "boiler-twin/calibration/1" and doc["model"] == "bell_astrom"
    b1 = doc["boilers"]["b1"]
    assert set(b1["params"]) >= PRESSURE and set(b1["process_noise"]) == {"x1", "x3"}
    assert b1["estimates"]["c_e"]["half_width_95"] is None
    # a manifest's boiler takes a boiler's params, calibrated
    fleet = manifest.validate(
        {
            "version": 1,
            "vessels": [
                {
                    "name": "aurora",
                    "boilers": [
                        {
                            "name": n,
                            "model": "bell_astrom",
                            "params": doc["boilers"][n]["params"],
                            "calibrated": True,
                        }
                        for n in ("b1", "b2")
                    ],
                }
            ],
        }
    )
    groups = manifest.twin_groups(fleet.vessels, tmp_path)
    assert sorted(b for g in groups for b in g.boilers) == ["b1", "b2"]
    for g in groups:
        twin = FleetTwin(len(g.boilers), TwinConfig(model=g.model, **manifest.group_config(g)))
        assert twin.params is not None
    # replay's --params takes the file for bell_astrom boilers, refuses it for seed's
    assert set(coefficient_sets(out, models={"bell_astrom"})) == {"b1", "b2"}
    with pytest.raises(ManifestError, match="a calibration of model 'bell_astrom'"):
        coefficient_sets(out, models={"seed"})


@pytest.mark.timeout(200)
def test_bad_input_is_one_line_and_status_2(logged: Path, tmp_path: Path) -> None:
    short = tmp_path / "short.csv"
    short.write_text("".join(logged.read_text().splitlines(keepends=True)[:400]))
    cases = [(["calibrate", str(short), "--model", "bell_astrom"], "beyond its first 30 s")]
    with pytest.raises(CalibrateError, match="'k' is no coefficient of bell_astrom"):
        calibrate(
            logged, tmp_path / "p.json", model="bell_astrom", options=cal.Options(hold=("k",))
        )
    seed_result = tmp_path / "seed.json"
    seed_result.write_text(json.dumps({"schema": "boiler-twin/calibration/1", "model": "seed",
                                       "boilers": {"b1": {"params": {"k": 0.51}}}}))  # fmt: skip
    cases.append(
        (["replay", str(logged), "--out", str(tmp_path / "r"), "--model", "bell_astrom",
          "--params", str(seed_result), "--no-recording"], "a calibration of model 'seed'")
    )  # fmt: skip
    for argv, message in cases:
        out = ["--out", str(tmp_path / "p.json")] if argv[0] == "calibrate" else []
        done = run_cli(*argv, *out, timeout_s=180)
        assert done.returncode == 2, (argv, done.stdout + done.stderr)
        lines = done.stderr.strip().splitlines()
        assert message in done.stderr and len(lines) == 1, done.stderr
    assert not (tmp_path / "p.json").exists()
