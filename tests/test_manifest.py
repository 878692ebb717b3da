"""The fleet manifest (services.manifest): a good file, each kind of bad file named on one
line (file, vessel, boiler, field), the ``--boilers N`` shorthand written and read back,
the groups the services run, and ``boiler-twin manifest write | check``."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from boiler_twin.cli import main as cli
from services.manifest import (
    ManifestError,
    group_config,
    load,
    sensor_groups,
    shorthand,
    to_toml,
    twin_groups,
)
from twin_core.model.instruments import default_rating
from twin_core.model.models import get_model
from twin_core.twin.step import TwinConfig, twin_params

REPO = Path(__file__).resolve().parents[1]
FLEET = REPO / "deploy" / "fleet.toml"

GOOD = """
[[vessels]]
name = "aurora"
[[vessels.boilers]]
name = "aux1"
[[vessels.boilers]]
name = "aux2"
params = {ta1 = 45.0}
[[vessels.boilers]]
name = "exhaust_gas"
model = "bell_astrom"
rating = {level_span_mm = 400.0}
"""


def write(tmp_path: Path, text: str, name: str = "fleet.toml") -> Path:
    path = tmp_path / name
    path.write_text(text)
    return path


def test_a_good_manifest_and_its_groups(tmp_path: Path) -> None:
    m = load(write(tmp_path, GOOD))
    assert m.boiler_ids() == [("aurora", "aux1"), ("aurora", "aux2"), ("aurora", "exhaust_gas")]
    gas = m.boiler("aurora", "exhaust_gas")
    assert gas is not None and gas.model == "bell_astrom"
    rating = gas.full_rating()  # the fields given over the model's preset
    assert rating.level_span_mm == 400.0
    assert rating.nominal_pressure_bar_g == default_rating("bell_astrom").nominal_pressure_bar_g
    groups = twin_groups(m.vessels, tmp_path)
    assert [(g.model, g.boilers) for g in groups] == [
        ("seed", ("aux1", "aux2")),  # aux2's own coefficients, in the same core fleet
        ("bell_astrom", ("exhaust_gas",)),
    ]
    nominal_ta1 = get_model("seed").param_set().values["ta1"]
    assert groups[0].params == (("ta1", (nominal_ta1, 45.0)),)
    assert groups[0].boiler_overrides(0) == {} and groups[0].boiler_overrides(1) == {"ta1": 45.0}
    # the simulator's scenario has one coefficient set: its groups split by them
    assert [g.boilers for g in sensor_groups(m.vessels, tmp_path)] == [
        ("aux1",),
        ("aux2",),
        ("exhaust_gas",),
    ]


def test_a_group_builds_the_core_it_describes(tmp_path: Path) -> None:
    m = load(write(tmp_path, GOOD))
    seed, gas = twin_groups(m.vessels, tmp_path)
    p = twin_params(1, TwinConfig(model=gas.model, rating=gas.rating))
    assert p.model.name == "bell_astrom" and p.rating.level_span_mm == 400.0
    p2 = twin_params(2, TwinConfig(model="seed", **group_config(seed)))
    nominal = twin_params(2, TwinConfig(model="seed"))
    ta1 = p2.fp.am.coeffs["ta1"]
    assert (
        ta1[1] == 45.0 != nominal.fp.am.coeffs["ta1"][1]
        and ta1[0] == nominal.fp.am.coeffs["ta1"][0]
    )
    # aux1's filter dynamics are nominal, aux2's its own
    assert np.allclose(p2.fp.am.cz.A[0], nominal.fp.am.cz.A[0])
    assert not np.allclose(p2.fp.am.cz.A[1], nominal.fp.am.cz.A[1])


def test_a_calibrated_boiler_shares_its_core_and_its_diagnostics_start_from_its_model(
    tmp_path: Path,
) -> None:
    text = GOOD.replace("params = {ta1 = 45.0}", "params = {ta1 = 45.0}\ncalibrated = true")
    text += '[[vessels.boilers]]\nname = "aux3"\nparams = {ta1 = 45.0}\n'
    seed = twin_groups(load(write(tmp_path, text)).vessels, tmp_path)[0]
    assert seed.boilers == ("aux1", "aux2", "aux3")
    assert seed.calibrated == (False, True, False) and seed.calibrated_boilers() == ["aux2"]
    cfg = TwinConfig(model="seed", **group_config(seed))
    assert twin_params(3, cfg).dp.calibrated.tolist() == [False, True, False]
    with pytest.raises(ManifestError, match="calibrated: no params"):
        load(write(tmp_path, GOOD.replace('name = "aux1"', 'name = "aux1"\ncalibrated = true')))


def test_coefficients_and_calibrated_per_boiler_in_one_core() -> None:
    p = twin_params(2, TwinConfig(coeffs=(("ta1", (45.0, 50.0)),), calibrated=(False, True)))
    assert p.fp.am.coeffs["ta1"].tolist() == [45.0, 50.0]
    assert p.dp.calibrated.tolist() == [False, True]
    with pytest.raises(ValueError, match="ta1: 3 values for 2 boilers"):
        twin_params(2, TwinConfig(coeffs=(("ta1", (1.0, 2.0, 3.0)),)))


def test_the_example_file_is_valid() -> None:
    m = load(FLEET)
    assert {(b.name, b.model) for b in m.vessels[0].boilers} == {
        ("aux1", "seed"),
        ("aux2", "seed"),
        ("exhaust_gas", "bell_astrom"),
    }


@pytest.mark.parametrize(
    ("text", "named"),
    [
        (
            '[[vessels]]\nname = "aurora"\n[[vessels.boilers]]\nname = "aux1"\n'
            '[[vessels.boilers]]\nname = "aux1"\n',
            "vessel aurora: duplicate boiler name 'aux1'",
        ),
        (
            '[[vessels]]\nname = "a"\n[[vessels.boilers]]\nname = "x"\n'
            '[[vessels]]\nname = "a"\n[[vessels.boilers]]\nname = "y"\n',
            "duplicate vessel name 'a'",
        ),
        (
            '[[vessels]]\nname = "aurora"\n[[vessels.boilers]]\nname = "aux1"\nmodel = "steam"\n',
            "vessel aurora, boiler aux1, model: Input should be 'seed' or 'bell_astrom'",
        ),
        (
            '[[vessels]]\nname = "aurora"\n[[vessels.boilers]]\nname = "aux/1"\n',
            "vessel aurora, boiler aux/1, name: bad boiler 'aux/1'",
        ),
        (
            '[[vessels]]\nname = "au rora"\n[[vessels.boilers]]\nname = "aux1"\n',
            "vessel au rora, name: bad vessel",
        ),
        (
            '[[vessels]]\nname = "aurora"\n[[vessels.boilers]]\nname = "aux1"\ncolour = "red"\n',
            "vessel aurora, boiler aux1, colour: Extra inputs are not permitted",
        ),
        (
            '[[vessels]]\nname = "aurora"\n[[vessels.boilers]]\nname = "aux1"\n'
            "rating = {level_span = 3}\n",
            "vessel aurora, boiler aux1, rating.level_span: Extra inputs are not permitted",
        ),
        (
            '[[vessels]]\nname = "aurora"\n[[vessels.boilers]]\nname = "aux1"\n'
            "rating = {level_span_mm = -3}\n",
            "vessel aurora, boiler aux1, rating.level_span_mm: Input should be greater than 0",
        ),
        (
            '[[vessels]]\nname = "aurora"\n[[vessels.boilers]]\nname = "aux1"\nrating = "big"\n',
            "vessel aurora, boiler aux1: rating: unknown preset 'big'",
        ),
        (
            '[[vessels]]\nname = "aurora"\n[[vessels.boilers]]\nname = "aux1"\n'
            "params = {zz = 3.0}\n",
            "vessel aurora, boiler aux1: params: unknown parameter 'zz'",
        ),
        ("vessels = []\n", "vessels: List should have at least 1 item"),
        ('[[vessels]]\nname = "aurora"\n[[vessels.boilers]]\nname = \n', "not valid toml"),
    ],
)
def test_a_bad_manifest_is_named_on_one_line(tmp_path: Path, text: str, named: str) -> None:
    path = write(tmp_path, text)
    with pytest.raises(ManifestError) as err:
        load(path)
    message = str(err.value)
    assert message.startswith(f"manifest {path}: ") and named in message, message
    assert "\n" not in message


def test_json_manifests_and_alarm_files(tmp_path: Path) -> None:
    doc = {"vessels": [{"name": "v", "boilers": [{"name": "b", "alarms": "mine.json"}]}]}
    path = write(tmp_path, json.dumps(doc), "fleet.json")
    with pytest.raises(ManifestError, match=r"vessel v, boiler b, alarms: .*mine.json"):
        load(path)
    (tmp_path / "mine.json").write_text('{"model": "seed", "alarms": []}')
    with pytest.raises(ManifestError, match="vessel v, boiler b, alarms"):
        load(path)  # an alarm set needs an alarm


def test_the_shorthand_round_trips_through_toml(tmp_path: Path) -> None:
    m = shorthand(3, "sea", "bell_astrom")
    assert [b.name for b in m.vessels[0].boilers] == ["b1", "b2", "b3"]
    assert load(write(tmp_path, to_toml(m))) == m
    edited = load(write(tmp_path, GOOD, "good.toml"))
    assert load(write(tmp_path, to_toml(edited), "again.toml")) == edited


def test_the_cli_writes_and_checks(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "m.toml"
    assert cli(["manifest", "write", "--boilers", "2", "--vessel", "sea", "--out", str(out)]) == 0
    assert cli(["manifest", "write", "--boilers", "2", "--out", str(out)]) == 2  # exists
    assert cli(["manifest", "check", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "sea/b1\tseed" in printed and "sea/b2\tseed" in printed
    bad = write(tmp_path, GOOD.replace('name = "aux2"', 'name = "aux1"'), "bad.toml")
    assert cli(["manifest", "check", str(bad)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == [
        f"boiler-twin: error: manifest {bad}: vessel aurora: duplicate boiler name 'aux1'"
    ]


@pytest.mark.parametrize("command", ["twin", "sensors", "api"])
def test_every_service_names_a_bad_manifest_and_exits_2(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], command: str
) -> None:
    assert cli([command, "--manifest", str(FLEET), "--vessel", "nope"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == [
        f"boiler-twin: error: manifest {FLEET}: --vessel: no vessel 'nope'; vessels: aurora"
    ]
    bad = write(tmp_path, GOOD.replace('model = "bell_astrom"', 'model = "steam"'))
    assert cli([command, "--manifest", str(bad)]) == 2
    assert "vessel aurora, boiler exhaust_gas, model:" in capsys.readouterr().err


def test_a_calibration_is_written_into_a_manifest(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    base = tmp_path / "m.toml"
    assert cli(["manifest", "write", "--boilers", "3", "--out", str(base)]) == 0
    result = tmp_path / "r.json"
    fits = {
        "b2": {"params": {"k": 0.52, "a2": 0.75}, "offsets": {"drum_pressure_bar": 0.12}},
        "aurora/b3": {"params": {"k": 0.49}, "offsets": {}},
    }
    doc = {
        "schema": "boiler-twin/calibration/1",
        "model": "seed",
        "vessel": "aurora",
        "boilers": fits,
    }
    result.write_text(json.dumps(doc))
    out = tmp_path / "fitted.toml"
    code = cli(["manifest", "calibrate", str(base), "--result", str(result), "--out", str(out)])
    assert code == 0
    printed = capsys.readouterr().out
    assert "aurora/b2: calibrated: a2 0.75, k 0.52; pressure offset +0.120 bar" in printed
    # what a boiler had is replaced, and said so
    text = base.read_text().replace(
        'name = "b3"\nmodel = "seed"',
        'name = "b3"\nmodel = "seed"\npressure_offset_bar = 0.5\n'
        "[vessels.boilers.params]\na1 = 0.9",
    )
    (tmp_path / "had.toml").write_text(text)
    again = tmp_path / "again.toml"
    cli(
        [
            "manifest",
            "calibrate",
            str(tmp_path / "had.toml"),
            "--result",
            str(result),
            "--out",
            str(again),
        ]
    )
    printed = capsys.readouterr().out
    assert (
        "aurora/b3: calibrated: k 0.49; pressure offset +0.000 bar "
        "(replaced: params a1 0.9; pressure offset +0.500 bar)" in printed
    ), printed
    m = load(out)
    b1, b2, b3 = m.vessel("aurora").boilers
    assert (b1.calibrated, b1.params, b1.pressure_offset_bar) == (False, {}, 0.0)
    assert (b2.calibrated, b2.params, b2.pressure_offset_bar) == (
        True,
        {"k": 0.52, "a2": 0.75},
        0.12,
    )
    assert (b3.calibrated, b3.params, b3.pressure_offset_bar) == (True, {"k": 0.49}, 0.0)
    # one core fleet, each boiler its own coefficients, calibration and offset
    (group,) = twin_groups(m.vessels, tmp_path)
    p = twin_params(3, TwinConfig(model="seed", **group_config(group)))
    assert p.pressure_offset.tolist() == [0.0, 0.12, 0.0]
    assert p.dp.calibrated.tolist() == [False, True, True]
    assert p.fp.am.coeffs["k"][1:].tolist() == [0.52, 0.49]


@pytest.mark.parametrize(
    ("change", "named"),
    [
        ({"boilers": {"b9": {"params": {"k": 0.5}}}}, "boiler b9 is not in the manifest"),
        ({"model": "bell_astrom"}, "calibrated on bell_astrom, the manifest's aurora/b2 runs seed"),
        ({"schema": "boiler-twin/other/1"}, "not a calibration result"),
        ({"boilers": {"b2": {"params": {}}}}, "calibrated: no params"),
        ({"boilers": {"b2": {"params": {"k": -1.0}}}}, "boiler b2"),
        (
            {"boilers": {"b2": {"params": {"k": 0.5}, "offsets": {"drum_pressure_bar": "x"}}}},
            "offsets.drum_pressure_bar: not a number",
        ),
    ],
)
def test_a_bad_calibration_for_a_manifest_is_named(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], change: dict[str, object], named: str
) -> None:
    base = tmp_path / "m.toml"
    cli(["manifest", "write", "--boilers", "2", "--out", str(base)])
    doc = {
        "schema": "boiler-twin/calibration/1",
        "model": "seed",
        "boilers": {"b2": {"params": {"k": 0.5}}},
    }
    result = tmp_path / "r.json"
    result.write_text(json.dumps({**doc, **change}))
    out = tmp_path / "fitted.toml"
    code = cli(["manifest", "calibrate", str(base), "--result", str(result), "--out", str(out)])
    err = capsys.readouterr().err
    assert code == 2 and named in err and len(err.strip().splitlines()) == 1, err
    assert not out.exists()
