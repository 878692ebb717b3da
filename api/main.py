"""``boiler-twin api``: the REST API under uvicorn, on 127.0.0.1 unless told otherwise."""

from __future__ import annotations

import uvicorn

from api.app import create_app
from api.settings import ApiSettings


def run(settings: ApiSettings) -> None:
    """Serve the API until SIGINT / SIGTERM (uvicorn's handlers stop it cleanly)."""
    app = create_app(settings)
    uvicorn.run(
        app,
        host=settings.host,
        port=settings.port,
        log_level=settings.log_level,
        access_log=False,
        server_header=False,
        timeout_graceful_shutdown=5,
    )
