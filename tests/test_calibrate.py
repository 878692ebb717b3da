"""Calibration (twin_core/model/calibrate.py, services/calibrate.py, docs/calibrate.md):
simulated boilers with known coefficients, fitted from their recorded voyage.

Seeds 9401-9404 are used nowhere else (the intervals' method was tuned on 9501, judged
on 9701 and 9101). The fit recovers the coefficients it calls determined within their
95 % intervals; a held coefficient's spread widens the intervals of those like it, and
two halves of a voyage that disagree undetermine a coefficient; a voyage at constant
load says which it cannot determine and what would; the command reads a real CSV and
the real store a replay of that CSV writes, and its result goes back into ``replay --params``.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import pytest

import bench.calibrate as bench_cal
from bench.calibrate import voyage_samples, write_csv
from services.calibrate import CalibrateError, calibrate, read
from services.store.writer import RunInfo, StoreWriter
from tests.processes import run_cli
from twin_core.model import calibrate as cal
from twin_core.model.instruments import default_rating
from twin_core.model.models import get_model
from twin_core.model.rating import SIGNALS, Rating

SEED = get_model("seed")
STEADY = {"k", "a2", "b1", "b3"}


def _fit(seed: int, seconds: float, **kw: object) -> tuple[cal.Calibration, dict[str, np.ndarray]]:
    rec = voyage_samples(2, seconds, seed, voyage_scale=0.5, **kw)  # type: ignore[arg-type]
    v = cal.grid(SEED, rec.rating, rec.names, rec.boiler, rec.signal, rec.t_s, rec.value)
    return cal.calibrate(v, SEED, rec.rating), rec.truth


@pytest.mark.timeout(300)  # 40 min of two boilers simulated at 0.1 s, then fitted
def test_the_fit_recovers_most_of_each_boiler_s_departure_from_nominal() -> None:
    """The steady balances (k, a2, b1, b3) are determined, and for them the fit removes
    at least three quarters of each boiler's departure from the nominal value (its
    truth is drawn ±5 % off nominal). Every coefficient it calls determined has its
    truth inside its 95 % interval (their coverage over 50 boilers: docs/calibrate.md,
    bench/calibrate.py)."""
    result, truth = _fit(9401, 2400.0, valve_hz=10.0)
    for i, fit in enumerate(result.fits):
        determined = {e.name: e for e in fit.estimates if e.determined and e.name in truth}
        assert set(determined) >= STEADY, fit.undetermined
        assert set(fit.params) == set(determined)
        for name, e in determined.items():
            error = abs(e.value - truth[name][i])
            departure = abs(e.nominal - truth[name][i])
            if name in STEADY:
                assert error <= 0.25 * departure + 0.005 * abs(e.nominal), (fit.boiler, name)
            assert e.half_width <= 0.05 * abs(e.nominal)
            # the interval holds the truth: it counts the coefficients held at nominal,
            # which the free ones take up (before: k and a2 0.1-0.7 % off with
            # half-widths of 0.01 %)
            assert error <= e.half_width, (fit.boiler, name, error, e.half_width)


def test_a_held_coefficient_s_uncertainty_widens_those_that_take_up_its_error() -> None:
    """a1 held at nominal is off by its prior; a free a2 whose column is like a1's takes
    up (a2's share of) that error, so its variance gains exactly (c·prior)², c the
    regression of a1's column on a2's."""
    rng = np.random.default_rng(7)
    x2 = rng.normal(size=2000)
    x1 = 0.8 * x2 + 0.6 * rng.normal(size=2000)
    j = np.stack([x2, x1], axis=1)  # rows, [free a2, held a1]
    out = cal._held_spread(j.T @ j, np.array([True, False]), np.array([0.0, 0.05]))
    c = (x2 @ x1) / (x2 @ x2)
    assert out[0, 0] == pytest.approx((c * 0.05) ** 2, rel=1e-9)
    assert out[1, 1] == 0.0 and out[0, 1] == 0.0
    # nothing held, nothing added
    assert not cal._held_spread(j.T @ j, np.array([True, True]), np.array([0.0, 0.05])).any()


def test_holding_the_widest_first_keeps_what_the_voyage_determines() -> None:
    """k and a2 are nearly one direction (only their ratio is well seen), b3 its own:
    with all free, k and a2 are both wide. Holding the wider of the pair makes the
    other's interval take up its prior spread, and the other is judged with it (kept
    within a 10 % tolerance, held within 5 %); b3 stays free throughout."""
    rng = np.random.default_rng(3)
    base = rng.normal(size=3000)
    j = np.stack([base, base + 0.01 * rng.normal(size=3000), rng.normal(size=3000)], axis=1)
    r = 0.04 * rng.normal(size=3000)  # all free: k and a2 ±14 % (95 %), b3 ±0.15 %
    A, G = cal._scores(np.concatenate([j, np.zeros((1, 3))])[None], np.append(r, 0.0)[None], 1)
    free = np.ones((1, 3), dtype=bool)
    judged = np.ones(3, dtype=bool)
    kept, cov = cal._narrowed(A, G, free, judged, np.full(3, 0.05), np.full(3, 0.04))
    assert kept[0].tolist() == [False, False, True]  # a2 takes up k's 4 %: ±8 %, too wide
    assert np.sqrt(cov[0, 2, 2]) < 0.001
    kept, cov = cal._narrowed(A, G, free, judged, np.full(3, 0.1), np.full(3, 0.04))
    assert kept[0].sum() == 2 and kept[0, 2]  # one of the pair held, the other within 10 %
    i = int(np.flatnonzero(kept[0])[0])
    assert 0.04 * 0.9 < np.sqrt(cov[0, i, i]) < 0.04 * 1.1  # its error: the held one's spread


@pytest.mark.parametrize(("second_slope", "agree"), [(1.0, True), (1.1, False)])
def test_the_halves_of_a_voyage_disagree_where_the_model_misses_something(
    second_slope: float, agree: bool
) -> None:
    """One coefficient (a slope) fitted to the whole voyage; where the second half's true
    slope differs from the first's by 10 % (what no constant coefficient explains) the
    halves' estimates differ beyond their intervals, where it does not they agree."""
    rng = np.random.default_rng(11)
    n = 4000  # rows: two per bin
    x = rng.normal(size=n)
    slope = np.where(np.arange(n) < n // 2, 1.0, second_slope)
    y = slope * x + 0.1 * rng.normal(size=n)
    fit = (x @ y) / (x @ x)
    r = np.concatenate([y - fit * x, [0.0]])[None]  # the last row: the log-det's
    j = np.concatenate([-x, [0.0]])[None, :, None]
    first, second, var = cal._halves(j, r, block=30)
    assert fit + first[0, 0] == pytest.approx(1.0, abs=0.02)
    assert fit + second[0, 0] == pytest.approx(second_slope, abs=0.02)
    assert (abs(first - second)[0, 0] <= cal.Z99 * np.sqrt(var[0, 0])) == agree


def test_a_voyage_at_constant_load_names_what_it_cannot_determine() -> None:
    result, _ = _fit(9402, 900.0, demand="scenario")
    for fit in result.fits:
        # the steam valve never moves: its rate's terms are not seen
        for name in ("a3", "b4"):
            e = fit.estimate(name)
            assert not e.determined and e.value == e.nominal
            assert "steam-valve" in e.excitation
        assert set(fit.params).isdisjoint({"a3", "b4"})


def test_grid_takes_bin_means_and_names_bad_input() -> None:
    rating = default_rating("seed")
    t = np.array([0.0, 0.5, 0.0, 0.1, 1.0])
    signal = np.array([5, 5, 0, 0, 0])  # steam_valve, drum_pressure
    value = np.array([10.0, 20.0, 16.0, 17.6, np.nan])
    v = cal.grid(SEED, rating, ["b1"], np.zeros(5, np.int64), signal, t, value)
    assert v.y[0, 0, 0] == pytest.approx((16.0 + 17.6) / 2 / 16.0)
    assert v.bins == 1  # the NaN sample at 1.0 s is no sample
    with pytest.raises(cal.CalibrationError, match="no usable samples"):
        cal.grid(SEED, rating, ["b1"], np.zeros(1, np.int64), signal[:1], t[:1], value[4:])
    with pytest.raises(cal.CalibrationError, match="not supported"):
        cal.grid(get_model("bell_astrom"), rating, ["b1"], np.zeros(1, np.int64), signal[:1],
                 t[:1], value[:1])  # fmt: skip


def test_a_voyage_s_gaps_are_found() -> None:
    """Pressure every second but for 30 s (a twin that fell behind, a dropped link) on b2,
    and a 5 s one on b1 (under GAP_S): b2's gap named with its times, b1's none."""
    rating = default_rating("seed")
    t = np.arange(0.0, 100.0, 1.0)
    keep = ~((t >= 40.0) & (t < 70.0))
    boiler = np.concatenate([np.zeros(95, np.int64), np.ones(int(keep.sum()), np.int64)])
    times = np.concatenate([t[(t < 20) | (t >= 25)], t[keep]])
    v = cal.grid(SEED, rating, ["b1", "b2"], boiler, np.zeros(len(times), np.int64), times,
                 np.full(len(times), 16.0))  # fmt: skip
    assert cal.gaps(v) == [[], [(40.0, 70.0)]]
    assert cal.gaps(v, min_s=5.0) == [[(20.0, 25.0)], [(40.0, 70.0)]]


@pytest.fixture(scope="module")
def logged(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A real data logger's CSV of two simulated boilers, 20 min of a short voyage."""
    path = tmp_path_factory.mktemp("csv") / "voyage.csv"
    write_csv(voyage_samples(2, 1200.0, 9403, voyage_scale=0.5, valve_hz=10.0), path)
    return path


@pytest.mark.timeout(400)  # three processes: calibrate, replay (a twin over 20 min), calibrate
def test_the_command_calibrates_a_csv_and_replay_takes_a_boiler_s_set(
    logged: Path, tmp_path: Path
) -> None:
    out = tmp_path / "params.json"
    done = run_cli("calibrate", str(logged), "--out", str(out), timeout_s=300)
    assert done.returncode == 0, done.stderr
    doc = json.loads(out.read_text())
    assert doc["schema"] == "boiler-twin/calibration/1" and doc["vessel"] == "aurora"
    assert sorted(doc["boilers"]) == ["b1", "b2"]
    b1 = doc["boilers"]["b1"]
    assert b1["params"] and set(b1["params"]) <= {s.name for s in SEED.param_specs}
    for name, value in b1["params"].items():
        e = b1["estimates"][name]
        assert e["determined"] and e["value"] == value and e["half_width_95"] > 0
    assert "b1:" in done.stdout and f"wrote {out}" in done.stdout
    one = tmp_path / "b1.json"
    one.write_text(json.dumps(b1))  # one boiler's entry: replay reads its "params"
    replayed = run_cli(
        "replay", str(logged), "--out", str(tmp_path / "replay"), "--params", str(one),
        "--no-recording", timeout_s=300,
    )  # fmt: skip
    assert replayed.returncode == 0, replayed.stderr
    # the store that replay wrote is a source too: the same samples, the same fit
    again = tmp_path / "again.json"
    store = tmp_path / "replay" / "store"
    done = run_cli("calibrate", str(store), "--out", str(again), "--boiler", "b1", timeout_s=300)
    assert done.returncode == 0, done.stderr
    doc2 = json.loads(again.read_text())
    assert sorted(doc2["boilers"]) == ["b1"] and doc2["run"]
    p1, p2 = b1["params"], doc2["boilers"]["b1"]["params"]
    assert set(p1) == set(p2)
    for name in p1:
        assert p2[name] == pytest.approx(p1[name], rel=1e-3, abs=1e-6)
    # a run of one model is not calibrated as another's: named, not "too little excitation"
    with pytest.raises(CalibrateError, match=r"--model bell_astrom: run .* ran seed"):
        calibrate(store, tmp_path / "bell.json", model="bell_astrom")


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (("/nonexistent/voyage.csv",), "no such file or directory"),
        (("{csv}", "--boiler", "b9"), "no samples for boiler 'b9'"),
        (("{bad}",), "columns"),
    ],
)
def test_bad_input_is_one_line_and_status_2(
    logged: Path, tmp_path: Path, args: tuple[str, ...], message: str
) -> None:
    bad = tmp_path / "bad.csv"
    bad.write_text("time,value\n0,1\n")
    argv = [a.format(csv=logged, bad=bad) for a in args]
    done = run_cli("calibrate", *argv, "--out", str(tmp_path / "p.json"), timeout_s=300)
    assert done.returncode == 2, done.stdout + done.stderr
    assert message in done.stderr and len(done.stderr.strip().splitlines()) == 1, done.stderr
    assert not (tmp_path / "p.json").exists()


@pytest.mark.parametrize(
    ("kw", "message"),
    [
        ({"vessel": "nordic"}, "no vessel 'nordic'"),
        ({"run": "r1"}, "--run is for a voyage store"),
        ({"options": cal.Options(hold=("zz",))}, "'zz' is no coefficient"),
        ({"model": "nope"}, "unknown model 'nope'"),
    ],
)
def test_bad_requests_name_what_is_wrong(
    logged: Path, tmp_path: Path, kw: dict[str, object], message: str
) -> None:
    with pytest.raises(CalibrateError, match=message):
        calibrate(logged, tmp_path / "p.json", **kw)  # type: ignore[arg-type]
    assert not (tmp_path / "p.json").exists()


def test_a_store_dir_that_is_no_store_is_named(tmp_path: Path) -> None:
    with pytest.raises(CalibrateError, match="not a voyage store"):
        calibrate(tmp_path, tmp_path / "p.json")


def write_samples(
    w: StoreWriter, rec: bench_cal.Recorded, names: Sequence[str], wall0_s: float
) -> None:
    """The boilers ``names`` of a voyage's samples (bench.calibrate's) as a twin's
    accepted samples in a store."""
    for i, name in enumerate(rec.names):
        sel = rec.boiler == i
        if name not in names:
            continue
        m, t = int(sel.sum()), rec.t_s[sel]
        w.append("samples", w.partition("aurora", name), {
            "arrival": np.arange(m), "batch": np.arange(m), "round": np.arange(m),
            "wall_s": wall0_s + t, "t_s": t,
            "signal": [SIGNALS[j] for j in rec.signal[sel]], "value": rec.value[sel],
            "seq": np.arange(m), "source": ["gw"] * m, "epoch": np.ones(m, dtype=np.int64),
            "verdict": ["accepted"] * m,
        })  # fmt: skip


def _store(root: Path, groups: list[tuple[list[str], dict[str, float]]]) -> Path:
    """A short voyage of b1 and b2 in a store, written by one twin writer per group with
    that group's boilers and rating in its params (as services.twin.storage keeps them)."""
    rec = voyage_samples(2, 30.0, 9407)
    for k, (names, rating) in enumerate(groups):
        info = RunInfo("r1", "twin", model="seed", params={"rating": rating, "boilers": names})
        w = StoreWriter(root, info, background=False)
        write_samples(w, rec, names, 1_798_848_000.0 + k)
        w.close()
    return root


def test_a_store_s_rating_is_the_one_its_twin_ran_with(tmp_path: Path) -> None:
    wide = {"nominal_pressure_bar_g": 16.0, "level_span_mm": 400.0, "rated_steam_t_h": 20.0}
    store = _store(tmp_path / "one", [(["b1", "b2"], wide)])
    assert read(store, None, None, (), None).rating == Rating(**wide)
    other = {**wide, "level_span_mm": 500.0}
    two = _store(tmp_path / "two", [(["b1"], wide), (["b2"], other)])
    with pytest.raises(CalibrateError, match="its boilers have 2 ratings"):
        read(two, None, None, (), None)
    assert read(two, None, None, ("b2",), None).rating == Rating(**other)  # one at a time
