"""The interactive docs work with no network: Swagger UI (/docs) and ReDoc (/redoc) of a
real server, loaded in headless Chromium whose every request off 127.0.0.1 goes nowhere
(a proxy on a closed port, every host name unresolvable), render the operations; the
same browser shows nothing of a page that loads Swagger UI from a CDN, so the block is
real."""

from __future__ import annotations

import shutil
import subprocess
import tempfile
from collections.abc import Iterator
from pathlib import Path

import pytest
from fastapi.openapi.docs import get_swagger_ui_html

from tests.test_api_support import KEY, ApiServer

CHROMIUM = shutil.which("chromium") or "/usr/bin/chromium"
OFFLINE = [
    "--proxy-server=127.0.0.1:9",  # nothing listens there: every proxied request fails
    "--proxy-bypass-list=127.0.0.1",
    "--host-resolver-rules=MAP * ~NOTFOUND, EXCLUDE 127.0.0.1",
]

pytestmark = pytest.mark.skipif(
    not Path(CHROMIUM).exists(), reason="needs Chromium (apt-get install chromium)"
)


def dump_dom(url: str) -> str:
    """The page's DOM after its scripts ran (up to 15 s of virtual time), offline."""
    with tempfile.TemporaryDirectory() as profile:
        proc = subprocess.run(
            [
                CHROMIUM,
                "--headless=new",
                "--no-sandbox",
                "--disable-gpu",
                "--no-first-run",
                f"--user-data-dir={profile}",
                *OFFLINE,
                "--virtual-time-budget=15000",
                "--dump-dom",
                url,
            ],
            capture_output=True,
            text=True,
            timeout=90,
        )
    assert proc.returncode == 0, proc.stderr[-2000:]
    return proc.stdout


@pytest.fixture(scope="module")
def server() -> Iterator[ApiServer]:
    with ApiServer(key=KEY) as api:
        yield api


def test_swagger_ui_renders_every_operation_offline(server: ApiServer) -> None:
    page = server.client.get("/docs").text
    assert "cdn" not in page.lower() and "/static/docs/swagger-ui-bundle.js" in page
    dom = dump_dom(f"{server.url}/docs")
    assert 'class="swagger-ui' in dom, dom[:2000]
    for op_id, path in [
        ("getBoilerState", "/v1/boilers/{vessel}/{boiler}/state"),
        ("listAlarms", "/v1/alarms"),
        ("startRun", "/v1/scenarios/runs"),
        ("getBoilerStateUnversioned", "/boilers/{vessel}/{boiler}/state"),
    ]:
        assert f"-{op_id}" in dom, op_id  # the operation's block: operations-TAG-ID
        assert f'data-path="{path}"' in dom, path
    assert dom.count("opblock-summary-path") >= 60
    assert "opblock-deprecated" in dom  # the old paths, shown as deprecated


def test_redoc_renders_the_operations_offline(server: ApiServer) -> None:
    page = server.client.get("/redoc").text
    assert "fonts.googleapis" not in page and "/static/docs/redoc.standalone.js" in page
    dom = dump_dom(f"{server.url}/redoc")
    for op_id in ("getBoilerState", "listAlarms", "forecastWhatIf", "getHealth"):
        assert f"operation/{op_id}" in dom, op_id
    assert "/v1/boilers/{vessel}/{boiler}/state" in dom


def test_the_same_browser_cannot_reach_a_cdn(tmp_path: Path) -> None:
    """FastAPI's stock page loads Swagger UI from jsDelivr: offline it stays blank."""
    stock = get_swagger_ui_html(openapi_url="http://127.0.0.1:9/openapi.json", title="stock")
    page = tmp_path / "stock.html"
    page.write_bytes(stock.body)
    assert b"cdn.jsdelivr.net" in stock.body
    dom = dump_dom(page.as_uri())
    assert "swagger-ui" in dom and "opblock" not in dom and "information-container" not in dom
