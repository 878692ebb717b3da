"""The interactive docs, offline: Swagger UI at ``/docs`` and ReDoc at ``/redoc``, their
scripts and styles served from ``/static/docs`` out of the installed ``fastapi-offline``
package (Swagger UI, Apache-2.0; ReDoc, MIT; the package, MIT), never from a CDN, so the
pages work on a ship without internet. Not part of the document (``include_in_schema``
off), open to everyone like ``/openapi.json``."""

from __future__ import annotations

from importlib.resources import files
from pathlib import Path

from fastapi import APIRouter, FastAPI, Request
from fastapi.openapi.docs import (
    get_redoc_html,
    get_swagger_ui_html,
    get_swagger_ui_oauth2_redirect_html,
)
from fastapi.responses import HTMLResponse
from fastapi.staticfiles import StaticFiles

ASSETS_URL = "/static/docs"
ASSETS = Path(str(files("fastapi_offline") / "static"))
"""swagger-ui-bundle.js, swagger-ui.css, redoc.standalone.js, favicon.png."""

router = APIRouter(include_in_schema=False)


def _where(request: Request) -> tuple[str, str, str]:
    """The server's root path (behind a proxy), the document's URL, the assets' URL."""
    root = str(request.scope.get("root_path", ""))
    return root, f"{root}{request.app.openapi_url}", f"{root}{ASSETS_URL}"


@router.get("/docs")
async def swagger_ui(request: Request) -> HTMLResponse:
    root, document, assets = _where(request)
    return get_swagger_ui_html(
        openapi_url=document,
        title=f"{request.app.title} (Swagger UI)",
        oauth2_redirect_url=f"{root}/docs/oauth2-redirect",
        swagger_js_url=f"{assets}/swagger-ui-bundle.js",
        swagger_css_url=f"{assets}/swagger-ui.css",
        swagger_favicon_url=f"{assets}/favicon.png",
    )


@router.get("/docs/oauth2-redirect")
async def swagger_ui_redirect() -> HTMLResponse:
    return get_swagger_ui_oauth2_redirect_html()


@router.get("/redoc")
async def redoc(request: Request) -> HTMLResponse:
    _, document, assets = _where(request)
    return get_redoc_html(
        openapi_url=document,
        title=f"{request.app.title} (ReDoc)",
        redoc_js_url=f"{assets}/redoc.standalone.js",
        redoc_favicon_url=f"{assets}/favicon.png",
        with_google_fonts=False,
    )


def install_docs(app: FastAPI) -> None:
    """The two pages and their assets on ``app`` (created with docs_url=None, redoc_url=None)."""
    app.include_router(router)
    app.mount(ASSETS_URL, StaticFiles(directory=ASSETS), name="docs-assets")
