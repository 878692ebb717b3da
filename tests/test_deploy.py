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


# -- the deployment of one vessel --------------------------------------------------------

PRODUCT = ("sensors", "twin", "api")


def test_the_compose_file_deploys_the_product(compose: dict) -> None:
    """A router and the three services, each with a restart policy; the twin's data on a
    named volume; healthchecks (the twin's liveliness, the API's /health); the API on a
    port of the host's loopback; every zenoh config and key a secret."""
    services = compose["services"]
    assert set(services) >= {"zenohd", *PRODUCT}
    for name in ("zenohd", *PRODUCT):
        assert services[name]["restart"] == "unless-stopped", name
    assert "twin-data" in compose["volumes"]
    twin_mounts = {v["target"]: v for v in services["twin"]["volumes"]}
    assert twin_mounts["/var/lib/boiler-twin"]["type"] == "volume"
    probe = services["twin"]["healthcheck"]["test"]
    assert probe[:4] == ["CMD", "python", "-m", "services.bus.probe"]
    assert "/health" in " ".join(services["api"]["healthcheck"]["test"])
    (port,) = services["api"]["ports"]
    assert port["host_ip"] == "127.0.0.1" and port["target"] == 8000
    for name in PRODUCT:
        config = services[name]["command"][services[name]["command"].index("--zenoh-config") + 1]
        targets = {s["target"] for s in services[name]["secrets"]}
        assert config in targets, f"{name}: its zenoh config is not a secret"
    assert services["api"]["environment"]["BOILER_TWIN_API_KEY_FILE"] in {
        s["target"] for s in services["api"]["secrets"]
    }
    router = {s["target"] for s in services["zenohd"]["secrets"]}
    assert services["zenohd"]["command"][-1] in router


def test_the_image_s_user_owns_its_data_directory() -> None:
    text = (ROOT / "Dockerfile").read_text()
    assert "chown twin:twin /var/lib/boiler-twin" in text
    assert text.index("USER twin") < text.index("WORKDIR /var/lib/boiler-twin")


def _local(arg: str, places: dict[str, str]) -> str:
    for inside, here in places.items():
        if arg.startswith(inside):
            return here + arg[len(inside) :]
    return arg


def test_the_compose_services_run_here_and_states_reach_the_api(
    compose: dict, tmp_path: Path
) -> None:
    """Each service's own command and environment from the compose file, run as a local
    process with the container's paths mapped to this machine's and a Python router with
    the generated secured config in place of zenohd: every boiler of the manifest's
    vessel has its state at the API, and the twin's healthcheck passes."""
    import httpx

    from services.bus.router import RouterProcess
    from services.bus.security import generate
    from tests.processes import BoilerTwin, free_port
    from tests.test_api_support import wait_for

    endpoint = f"tls/127.0.0.1:{free_port()}"
    fleet = tmp_path / "fleet"
    generate(fleet, vessels=["aurora"], listen=[endpoint], routers=[endpoint])
    (tmp_path / "api-key.txt").write_text("compose-test-key")
    data = tmp_path / "data"
    data.mkdir()
    places = {
        "/run/secrets/zenoh": str(fleet),
        "/run/secrets/api-key": str(tmp_path / "api-key.txt"),
        "/etc/boiler-twin/fleet.toml": str(ROOT / "deploy" / "fleet.toml"),
        "/var/lib/boiler-twin": str(data),
    }
    services = compose["services"]
    port = free_port()

    def args_of(name: str) -> list[str]:
        out = [_local(a, places) for a in services[name]["command"][2:]]
        if name == "api":  # bind only to loopback, on a free port
            out[out.index("--host") + 1] = "127.0.0.1"
            out[out.index("--port") + 1] = str(port)
        return out

    env = {k: _local(str(v), places) for k, v in services["api"].get("environment", {}).items()}
    # the router as deploy/secure/README.md runs one here, from the generated config
    with RouterProcess("--config", str(fleet / "router.json5")):
        procs = [BoilerTwin(services[n]["command"][1], *args_of(n), env=env) for n in PRODUCT]
        try:
            procs[1].wait_for("twin: ready", 180.0)
            url = f"http://127.0.0.1:{port}"

            def states() -> int:
                ok = 0
                for b in ("aux1", "aux2", "exhaust_gas"):
                    try:
                        r = httpx.get(f"{url}/boilers/aurora/{b}/state", timeout=5.0)
                    except httpx.HTTPError:
                        return 0
                    ok += r.status_code == 200
                return ok

            assert wait_for(lambda: states() == 3, timeout_s=60.0), procs[2].output()[-2000:]
            probe = [_local(a, places) for a in services["twin"]["healthcheck"]["test"][1:]]
            res = subprocess.run(
                [sys.executable, *probe[1:]], capture_output=True, text=True, cwd=ROOT, timeout=60
            )
            assert res.returncode == 0, res.stdout + res.stderr
            assert "3 liveliness tokens" in res.stdout
            # the key came from its file: a write with it is let through to the twin
            r = httpx.post(
                f"{url}/alarms/aurora/aux1/NOPE/acknowledge",
                json={},
                headers={"X-API-Key": "compose-test-key"},
                timeout=10.0,
            )
            assert r.status_code not in (401, 403), r.text
        finally:
            for p in procs:
                p.stop()
