"""Replay (services/twin/replay.py): the twin run again over a real demo's voyage store.

With the live run's settings a replay gives the same states, bit for bit, and the same
alarm transitions at the same sensor times; with another alarm set or coefficients it
says what the twin would have said; a data logger's CSV goes through the live intake,
its bad rows counted by reason and line; bad sources and settings are one line, status 2.
"""

from __future__ import annotations

import csv
import json
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import orjson
import pytest

from services.store import VoyageStore
from services.twin.replay import Overrides, ReplayError, ReplaySummary, replay
from tests.processes import BoilerTwin, run_cli
from twin_core.model.rating import UNITS

ALARMS = Path(__file__).resolve().parents[1] / "twin_core" / "data" / "alarms" / "seed.json"


@pytest.fixture(scope="module")
def demo(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Path]:
    """A real demo's store: 2 boilers, a steam leak on b2, 240 s of sensor time at 20x."""
    root = tmp_path_factory.mktemp("demo")
    rrd = root / "twin.rrd"
    args = ("--boilers", "2", "--duration", "240", "--speed", "20", "--rrd", str(rrd), "--no-api")
    with BoilerTwin("demo", *args) as d:
        assert d.wait(240.0) == 0, d.output()
    yield root / "store"


@pytest.fixture(scope="module")
def replayed(demo: Path, tmp_path_factory: pytest.TempPathFactory) -> ReplaySummary:
    return replay(demo, tmp_path_factory.mktemp("replay"))


STATE_COLUMNS = ("drum_pressure", "drum_level", "d_leak", "d_leak_std", "phi_k", "g_fuel_std",
                 "process_leak_pct", "process_leak_fit_pct")  # fmt: skip


def _states(root: Path, role: str) -> dict[str, np.ndarray]:
    store = VoyageStore(root)
    try:
        run = store.query(f"SELECT run FROM runs WHERE role = '{role}'").column("run")[0]
        cols = ", ".join(("boiler", "t_s", "status", *STATE_COLUMNS))
        table = store.query(
            f"SELECT {cols} FROM states WHERE run = ? ORDER BY boiler, t_s", [run.as_py()]
        )
        return {c: table.column(c).to_numpy(zero_copy_only=False) for c in table.column_names}
    finally:
        store.close()


def test_a_replay_gives_the_live_states_and_alarm_transitions(
    demo: Path, replayed: ReplaySummary
) -> None:
    live = _states(demo, "twin")
    again = _states(Path(replayed.out) / "store", "replay")
    assert len(live["t_s"]) > 20 and len(again["t_s"]) == len(live["t_s"])
    assert (again["boiler"] == live["boiler"]).all() and (again["status"] == live["status"]).all()
    for col in ("t_s", *STATE_COLUMNS):
        np.testing.assert_allclose(again[col], live[col], rtol=0, atol=1e-9, err_msg=col)
    # the leak's alarm, and every other transition a replay judges, at the same sensor time
    assert replayed.same >= 1 and not replayed.only_live and not replayed.only_replay, (
        replayed.to_text()
    )
    assert replayed.samples > 5_000 and replayed.speed > 1.0
    text = replayed.to_text()
    assert "as live, 0 moved, 0 only live, 0 only in the replay" in text


def test_the_replay_is_a_run_of_its_own_naming_its_source(
    demo: Path, replayed: ReplaySummary
) -> None:
    store = VoyageStore(Path(replayed.out) / "store")
    try:
        runs = store.query("SELECT run, role, settings FROM runs").to_pylist()
        alarms = store.query("SELECT boiler, alarm, state FROM alarms").to_pylist()
        samples = store.query("SELECT count(*) AS n FROM samples").column("n")[0].as_py()
    finally:
        store.close()
    assert [r["role"] for r in runs] == ["replay"] and runs[0]["run"] == replayed.run
    source = orjson.loads(runs[0]["settings"])["replay_of"]
    assert source == {"store": str(demo), "run": replayed.source_run}
    assert {"boiler": "b2", "alarm": "STEAM_LEAK", "state": "unack"} in alarms
    assert samples == replayed.samples
    assert (Path(replayed.out) / "twin.rrd").stat().st_size > 100_000


def test_what_the_twin_would_have_said_with_another_alarm_set(demo: Path, tmp_path: Path) -> None:
    doc = json.loads(ALARMS.read_text())
    for a in doc["alarms"]:
        if a["tag"] == "STEAM_LEAK":
            a["setpoint"] = 20  # an 8 % leak no longer alarms
    alarms = tmp_path / "alarms.json"
    alarms.write_text(json.dumps(doc))
    out = run_cli("replay", str(demo), "--out", str(tmp_path / "r"), "--alarms", str(alarms),
                  "--no-recording", "--json", timeout_s=180)  # fmt: skip
    assert out.returncode == 0, out.stderr
    summary = json.loads(out.stdout)
    gone = [(r["boiler"], r["alarm"], r["state"]) for r in summary["alarms"]["only_live"]]
    assert ("b2", "STEAM_LEAK", "unack") in gone
    assert not (tmp_path / "r" / "twin.rrd").exists()


def test_other_coefficients_change_the_states(demo: Path, tmp_path: Path) -> None:
    params = tmp_path / "params.json"
    params.write_text(json.dumps({"k": 0.6}))
    summary = replay(demo, tmp_path / "r", overrides=Overrides(params=params))
    live = _states(demo, "twin")
    again = _states(tmp_path / "r" / "store", "replay")
    assert len(again["t_s"]) == len(live["t_s"])
    assert np.abs(again["drum_pressure"] - live["drum_pressure"]).max() > 1e-3
    assert summary.samples == sum(g.samples for g in summary.groups)


def test_a_calibrations_sets_apply_per_boiler(demo: Path, tmp_path: Path) -> None:
    calibration = tmp_path / "calibration.json"
    b2 = {"params": {"k": 0.6}, "offsets": {"drum_pressure_bar": 0.3}}
    doc = {"schema": "boiler-twin/calibration/1", "boilers": {"b2": b2}}
    calibration.write_text(json.dumps(doc))
    summary = replay(demo, tmp_path / "r", overrides=Overrides(params=calibration))
    # one core fleet still, b2's coefficients its own and fitted to it
    assert [g.label for g in summary.groups] == ["aurora:seed[b1,b2]"]
    assert summary.groups[0].calibrated == ["b2"]
    assert summary.groups[0].coefficients == {"b2": {"k": 0.6}}
    assert "b2 coefficients (calibrated): k 0.6" in summary.to_text()
    assert summary.groups[0].pressure_offset_bar == {"b2": 0.3}
    assert "b2 pressure offset +0.300 bar (taken off its readings)" in summary.to_text()
    live = _states(demo, "twin")
    again = _states(tmp_path / "r" / "store", "replay")
    b1, b2 = live["boiler"] == "b1", live["boiler"] == "b2"
    assert (again["boiler"] == live["boiler"]).all()
    # b1 keeps its nominal coefficients, b2 takes its own
    assert np.abs(again["drum_pressure"][b1] - live["drum_pressure"][b1]).max() < 1e-9
    assert np.abs(again["drum_pressure"][b2] - live["drum_pressure"][b2]).max() > 1e-3
    # b2's transmitter taken to read 0.3 bar high: its estimate is that much lower
    lower = np.median(live["drum_pressure"][b2] - again["drum_pressure"][b2])
    assert abs(lower - 0.3) < 0.05, lower
    doc["boilers"]["b7"] = {"params": {"k": 0.6}}
    calibration.write_text(json.dumps(doc))
    with pytest.raises(ReplayError, match="no boiler b7 in the replay"):
        replay(demo, tmp_path / "r2", overrides=Overrides(params=calibration))


def _export_csv(demo: Path, path: Path) -> int:
    """The demo's samples as a data logger exports them: in time order, one per row,
    with a few rows the twin cannot use among them."""
    store = VoyageStore(demo)
    try:
        rows = store.query(
            "SELECT t_s, vessel, boiler, signal, value FROM samples ORDER BY t_s, boiler, arrival"
        ).to_pylist()
    finally:
        store.close()
    with path.open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["t_s", "vessel", "boiler", "signal", "value", "unit", "quality"])
        for i, r in enumerate(rows):
            w.writerow([r["t_s"], r["vessel"], r["boiler"], r["signal"], r["value"],
                        UNITS[r["signal"]], ""])  # fmt: skip
            if i == 50:
                w.writerow([r["t_s"], "aurora", "b1", "temperature", "80", "C", ""])
            if i == 60:
                w.writerow([r["t_s"], "aurora", "b1", "drum_pressure", "lots", "bar(g)", ""])
            if i == 70:
                w.writerow([r["t_s"], "aurora", "b1", "drum_pressure", "16", "psi", ""])
            if i == 80:
                w.writerow([r["t_s"], "aurora", "b1", "level_a", "", "mm", ""])
            if i == 90:  # a sample far in the future: refused, and it moves no clock
                w.writerow([r["t_s"] + 1000, "aurora", "b1", "level_a", "3", "mm", ""])
            if i == 100:  # a mistyped boiler
                w.writerow([r["t_s"], "aurora", "b9", "level_a", "3", "mm", ""])
            if i == 110:
                w.writerow([r["t_s"], "aurora", "b1"])
    return len(rows)


def test_a_data_loggers_csv_is_replayed_through_the_live_intake(demo: Path, tmp_path: Path) -> None:
    log = tmp_path / "log.csv"
    n = _export_csv(demo, log)
    out = run_cli("replay", str(log), "--out", str(tmp_path / "r"), timeout_s=180)
    assert out.returncode == 0, out.stderr
    text = out.stdout
    assert f"{n + 3} samples" in text  # the blank, the future, the typo's: taken, judged
    for reason, line in (
        ("unknown signal", "line 53: 'temperature'"),
        ("value not a number", "line 64: 'lots'"),
        ("wrong unit", "line 75: drum_pressure in 'psi', not 'bar(g)'"),
    ):
        assert f"csv: 1 rows left out: {reason} (first: {line}" in text, text
    assert "csv: 1 rows taken: no value, as quality bad (first: line 86)" in text
    assert "csv: 1 rows left out: wrong number of fields (first: line 119: 3 of 7)" in text
    assert "refused by the aligner: 1 future" in text
    assert "csv: boiler aurora/b9 has 1 rows against a median of" in text
    # the future sample moved no clock: no boiler that kept sending is called silent
    assert "b1 COMM_LOSS" not in text and "b2 COMM_LOSS" not in text
    assert "b2 STEAM_LEAK normal->unack" in text
    store = VoyageStore(tmp_path / "r" / "store")
    try:
        unusable = (
            store.query("SELECT count(*) AS n FROM samples WHERE value IS NULL")
            .column("n")[0]
            .as_py()
        )
    finally:
        store.close()
    assert unusable == 1


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (("{missing}",), "no such file or directory"),
        (("{demo}", "--run", "nope"), "no twin run 'nope'; runs: "),
        (("{demo}", "--set", "store=x"), "a replay sets store itself"),
        (("{demo}", "--set", "lateness_s=soon"), "replay settings: lateness_s: Input should be"),
        (("{demo}", "--set", "speed=2"), "unknown twin settings: speed"),
        (("{demo}", "--params", "{bad_params}"), "--params"),
        (("{empty}",), "not a voyage store (no runs/ directory"),
        (("{no_columns}",), "columns vessel, boiler missing"),
        (("{binary}",), "neither a voyage store (a directory) nor a CSV export"),
    ],
)
def test_bad_sources_and_settings_are_one_line_and_status_2(
    demo: Path, tmp_path: Path, args: tuple[str, ...], message: str
) -> None:
    (tmp_path / "empty").mkdir()
    (tmp_path / "bad_params.json").write_text('{"no_such_coefficient": 1}')
    (tmp_path / "no_columns.csv").write_text("t_s,signal,value\n0,drum_pressure,16\n")
    (tmp_path / "journal.sqlite").write_bytes(b"SQLite format 3\x00\xf8\xff\x00" * 40)
    places = {
        "missing": str(tmp_path / "missing"),
        "demo": str(demo),
        "empty": str(tmp_path / "empty"),
        "bad_params": str(tmp_path / "bad_params.json"),
        "no_columns": str(tmp_path / "no_columns.csv"),
        "binary": str(tmp_path / "journal.sqlite"),
    }
    argv = [a.format(**places) for a in args]
    out = run_cli("replay", *argv, "--out", str(tmp_path / "out"), timeout_s=60)
    assert out.returncode == 2, out.stdout + out.stderr
    lines = out.stderr.strip().splitlines()
    assert len(lines) == 1 and message in lines[0], out.stderr
    assert not (tmp_path / "out").exists()  # a refused replay leaves no directory behind


def test_a_transition_at_another_time_is_reported_moved() -> None:
    from services.twin.replay import _pair_moved

    def tr(alarm: str, t: float) -> dict[str, object]:
        return {"vessel": "v", "boiler": "b1", "alarm": alarm, "state": "unack",
                "previous": "normal", "t_s": t}  # fmt: skip

    s = ReplaySummary("src", "run", "new", "out")
    s.only_live = [tr("STEAM_LEAK", 177.6), tr("LAL_A", 50.0)]
    s.only_replay = [tr("STEAM_LEAK", 178.2), tr("FEED_LOSS", 90.0), tr("LAL_A", 400.0)]
    _pair_moved(s)
    assert [(m["alarm"], round(m["by_s"], 2)) for m in s.moved] == [("STEAM_LEAK", 0.6)]
    assert [r["alarm"] for r in s.only_live] == ["LAL_A"]  # 350 s apart: not the same one
    assert [r["alarm"] for r in s.only_replay] == ["FEED_LOSS", "LAL_A"]


def test_a_csv_is_not_asked_for_a_run(tmp_path: Path) -> None:
    log = tmp_path / "log.csv"
    log.write_text("t_s,vessel,boiler,signal,value\n0,aurora,b1,drum_pressure,16\n")
    with pytest.raises(ReplayError, match="a CSV export has no runs"):
        replay(log, tmp_path / "out", run="x")
