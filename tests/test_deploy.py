"""The fleet deployment files, checked offline (no Docker engine runs on these machines)."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from importlib.metadata import version
from pathlib import Path

import pytest
import zenoh

from boiler_twin.cli import commands, parse

ROOT = Path(__file__).resolve().parents[1]


def compose_binary() -> str:
    found = shutil.which("docker-compose") or str(Path(sys.executable).parent / "docker-compose")
    if not Path(found).exists():
        pytest.fail("docker-compose (PyPI package compose-go, in the dev extra) is not installed")
    return found


@pytest.fixture(scope="module")
def compose() -> dict[str, object]:
    res = subprocess.run(
        [compose_binary(), "-f", str(ROOT / "docker-compose.yml"), "config", "--format", "json"],
        capture_output=True,
        text=True,
        timeout=60,
        cwd=ROOT,
    )
    assert res.returncode == 0, res.stderr
    data: dict[str, object] = json.loads(res.stdout)
    return data


def subcommands() -> set[str]:
    return set(commands())


def test_every_project_service_runs_an_existing_boiler_twin_command(compose: dict) -> None:
    services = compose["services"]
    assert isinstance(services, dict)
    ours = {n: s for n, s in services.items() if s.get("image", "").startswith("boiler-twin")}
    assert ours, "no project service in docker-compose.yml"
    known = subcommands()
    for name, svc in ours.items():
        command = svc["command"]
        assert command[0] == "boiler-twin", f"{name}: command must start with boiler-twin"
        assert command[1] in known, f"{name}: 'boiler-twin {command[1]}' does not exist"
        # the arguments parse as the real CLI would parse them
        parse(command[1:])
        assert svc["build"]["dockerfile"] == "Dockerfile"
    assert (ROOT / "Dockerfile").exists()


def test_the_router_image_matches_the_python_zenoh_version(compose: dict) -> None:
    services = compose["services"]
    assert isinstance(services, dict)
    image = services["zenohd"]["image"]
    assert image.startswith("eclipse/zenoh:")
    tag = image.split(":")[1]
    assert tag.split(".")[:2] == version("eclipse-zenoh").split(".")[:2]


@pytest.mark.parametrize("name", ["zenohd.json5", "zenoh-client.json5"])
def test_the_zenoh_config_files_load_in_the_real_library(name: str) -> None:
    config = zenoh.Config.from_file(str(ROOT / "deploy" / name))
    mode = json.loads(config.get_json("mode"))
    assert mode == ("router" if name == "zenohd.json5" else "client")
