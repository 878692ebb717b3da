"""The boiler-twin command line, run as a user would: a separate process."""

from __future__ import annotations

import csv
import json
import os
import socket
import subprocess
import sys
from collections import defaultdict
from collections.abc import Iterator
from importlib.metadata import version
from pathlib import Path

import pytest
import rerun as rr

from tests.processes import run_cli
from twin_core.model.scenario import builtin_names


def rrd_rows(path: Path) -> dict[str, int]:
    """Rows on the sensor_time timeline per entity path, read back from the file."""
    rows: dict[str, int] = defaultdict(int)
    for chunk in rr.chunk.RrdReader(str(path)).stream().collect().stream():
        if "sensor_time" in chunk.timeline_names:
            rows[str(chunk.entity_path)] += chunk.num_rows
    return dict(rows)


def test_scenario_list_prints_one_per_line_name_first() -> None:
    res = run_cli("scenario", "list")
    assert res.returncode == 0, res.stderr
    names = [line.split("\t")[0] for line in res.stdout.splitlines()]
    assert names == builtin_names()


def test_scenario_run_paper_writes_csv_plots_and_a_recording(tmp_path: Path) -> None:
    res = run_cli("scenario", "run", "paper", "--out", str(tmp_path), "--quiet")
    assert res.returncode == 0, res.stderr
    with (tmp_path / "trajectory.csv").open() as f:
        rows = list(csv.reader(f))
    assert rows[0] == ["time_s", "phi_k", "phi_y", "mu_g", "mu_v", "mu_p"]
    assert len(rows) == 1 + 40_001
    assert float(rows[-1][0]) == pytest.approx(400.0)
    for stem in ("pressure", "fuel_valve", "level", "feed_steam_valves"):
        png = tmp_path / f"{stem}.png"
        assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    rows_by_entity = rrd_rows(tmp_path / "recording.rrd")
    for group, name in (
        ("state", "phi_k"),
        ("state", "phi_y"),
        ("input", "mu_g"),
        ("input", "mu_v"),
        ("input", "mu_p"),
    ):
        assert rows_by_entity[f"/fleet/offline/paper/sim/{group}/{name}"] == 40_001
    assert "recording.rrd" in res.stdout


def test_scenario_run_from_a_file(tmp_path: Path) -> None:
    doc = {
        "name": "mine",
        "model": "bell_astrom",
        "duration_s": 30,
        "dt_s": 0.1,
        "inputs": {
            "u1": {"kind": "constant", "value": 0.34},
            "u2": {"kind": "ramp", "start_s": 5, "end_s": 15, "from": 0.69, "to": 0.72},
            "u3": {"kind": "constant", "value": 0.436},
        },
    }
    path = tmp_path / "mine.json"
    path.write_text(json.dumps(doc))
    res = run_cli("scenario", "run", str(path), "--out", str(tmp_path / "out"), "--quiet")
    assert res.returncode == 0, res.stderr
    header = (tmp_path / "out" / "trajectory.csv").read_text().splitlines()[0]
    assert header == "time_s,x1,x2,x3,u1,u2,u3,y3"
    assert (tmp_path / "out" / "power.png").exists()


@pytest.mark.parametrize(
    ("content", "needle"),
    [
        ("{not json", "not valid JSON"),
        ('{"name": "x", "model": "seed"}', "duration_s"),
        (
            '{"name": "x", "model": "seed", "duration_s": 10, "dt_s": 0.1, '
            '"inputs": {}, "oops": 1}',
            "oops",
        ),
    ],
)
def test_a_bad_scenario_file_is_one_line_on_stderr_and_status_2(
    tmp_path: Path, content: str, needle: str
) -> None:
    path = tmp_path / "bad.json"
    path.write_text(content)
    res = run_cli("scenario", "run", str(path), "--out", str(tmp_path / "out"))
    assert res.returncode == 2
    assert len(res.stderr.strip().splitlines()) == 1
    assert needle in res.stderr and "bad.json" in res.stderr
    assert "Traceback" not in res.stderr


def test_an_unknown_scenario_name_and_a_missing_file_are_clear_errors(tmp_path: Path) -> None:
    res = run_cli("scenario", "run", "no_such", "--out", str(tmp_path))
    assert res.returncode == 2 and "unknown scenario 'no_such'" in res.stderr
    res = run_cli("scenario", "run", str(tmp_path / "missing.json"), "--out", str(tmp_path))
    assert res.returncode == 2 and "missing.json" in res.stderr and "Traceback" not in res.stderr


def test_unwritable_outputs_and_nested_documents_are_one_line_errors(tmp_path: Path) -> None:
    blocker = tmp_path / "a_file"
    blocker.write_text("")
    res = run_cli("scenario", "run", "paper", "--out", str(blocker), "--quiet")
    assert res.returncode == 2 and "a_file" in res.stderr
    nested = tmp_path / "nested.json"
    nested.write_text("[" * 100_000 + "]" * 100_000)
    res = run_cli("scenario", "run", str(nested), "--out", str(tmp_path / "o"))
    assert res.returncode == 2 and "nested too deeply" in res.stderr
    for r in (res,):
        assert len(r.stderr.strip().splitlines()) == 1 and "Traceback" not in r.stderr


def test_usage_errors_are_one_line() -> None:
    res = run_cli("scenario", "run")
    assert res.returncode == 2
    assert len(res.stderr.strip().splitlines()) == 1 and "--out" in res.stderr


def one_error_line(res: subprocess.CompletedProcess[str], needle: str) -> None:
    """Status 2 and one line on stderr containing ``needle``, no traceback."""
    assert res.returncode == 2, (res.returncode, res.stderr)
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("boiler-twin"), res.stderr
    assert needle in lines[0] and "Traceback" not in res.stderr


def test_version_is_the_installed_distribution_s() -> None:
    res = run_cli("--version")
    assert res.returncode == 0, res.stderr
    assert res.stdout.strip() == f"boiler-twin {version('boiler-twin')}"


def test_scenario_list_as_json_is_an_array_of_the_built_ins() -> None:
    res = run_cli("scenario", "list", "--json")
    assert res.returncode == 0, res.stderr
    listed = json.loads(res.stdout)
    assert [s["name"] for s in listed] == builtin_names()
    for s in listed:
        assert s["model"] in ("seed", "bell_astrom") and s["description"]
        assert s["duration_s"] > 0 and s["dt_s"] > 0


@pytest.mark.parametrize("args", [("scenario", "list"), ("structure", "--json")])
def test_a_reader_that_is_gone_ends_the_command_quietly(args: tuple[str, ...]) -> None:
    read, write = os.pipe()
    os.close(read)  # as `| head -1` once it has its line: every write is a broken pipe
    try:
        res = subprocess.run(
            [sys.executable, "-m", "boiler_twin", *args],
            stdout=write,
            stderr=subprocess.PIPE,
            text=True,
            timeout=120,
        )
    finally:
        os.close(write)
    assert res.returncode == 0 and res.stderr == ""


@pytest.mark.parametrize(
    ("args", "needle"),
    [
        ((), "a command is required"),
        (("scenario",), "a command is required: list, run"),
        (("--bogus",), "unrecognized arguments: --bogus"),
        (("sensors", "--boilers", "0"), "--boilers:"),
        (("sensors", "--speed", "fast"), "--speed:"),
        (("sensors", "--fault", "steam_leak,start=5"), "needs magnitude"),
        (("sensors", "--connect", "localhost"), "bad zenoh endpoint"),
        (("twin", "--duration", "0"), "--duration:"),
        (("twin", "--model", "nope"), "unknown model 'nope'"),
        (("demo", "--speed", "0"), "--speed:"),
        (("demo", "--port", "70000"), "--port:"),
        (("api", "--port", "-1"), "--port:"),
        (("inject",), "SPEC"),
        (("inject", "steam_leak,magnitude=0.1"), "name the boiler"),
        (("structure", "--model", "nope"), "--model:"),
        (("sensors", "--zenoh-config", "/no/such.json5"), "/no/such.json5"),
    ],
)
def test_bad_flags_and_values_are_one_line_and_status_2(args: tuple[str, ...], needle: str) -> None:
    one_error_line(run_cli(*args), needle)


def test_the_environment_fills_what_the_command_line_does_not_give() -> None:
    env = {**os.environ, "BOILER_TWIN_TWIN_MODEL": "nope", "BOILER_TWIN_SENSORS_BOILERS": "0"}
    res = subprocess.run(
        [sys.executable, "-m", "boiler_twin", "twin"], capture_output=True, text=True, env=env
    )
    one_error_line(res, "--model: unknown model 'nope'")
    res = subprocess.run(
        [sys.executable, "-m", "boiler_twin", "sensors", "--boilers", "0"],
        capture_output=True,
        text=True,
        env={**os.environ, "BOILER_TWIN_SENSORS_BOILERS": "2"},
    )
    one_error_line(res, "--boilers:")  # the command line wins


@pytest.fixture
def taken_port() -> Iterator[int]:
    """A loopback port with a listener on it, for as long as the test runs."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        yield int(s.getsockname()[1])


def test_a_zenoh_endpoint_that_cannot_be_listened_on_is_one_line(taken_port: int) -> None:
    ep = f"tcp/127.0.0.1:{taken_port}"
    res = run_cli("sensors", "--listen", ep, "--duration", "1", "--status-every", "0")
    one_error_line(res, "zenoh: ")
    assert "Address already in use" in res.stderr and ".rs:" not in res.stderr
    one_error_line(run_cli("inject", "steam_leak,magnitude=0.1,boiler=b1", "--listen", ep), ep)


def test_a_port_in_use_is_one_line_for_the_api_and_the_demo(taken_port: int) -> None:
    one_error_line(run_cli("api", "--port", str(taken_port)), f"port {taken_port}")
    res = run_cli("demo", "--port", str(taken_port), "--duration", "1")
    one_error_line(res, f"port {taken_port} on 127.0.0.1: already in use")


def test_a_journal_that_cannot_be_opened_is_one_line(tmp_path: Path) -> None:
    (tmp_path / "a_file").write_text("")
    journal = tmp_path / "a_file" / "journal.sqlite"
    res = run_cli("twin", "--journal", str(journal), "--idle-timeout", "1")
    one_error_line(res, f"journal {journal}")
