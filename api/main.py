"""``boiler-twin api``: the REST API under uvicorn, on 127.0.0.1 unless told otherwise."""

from __future__ import annotations

import uvicorn
import zenoh

from api.app import create_app, zenoh_config
from api.settings import ApiSettings


def run(settings: ApiSettings) -> None:
    """Serve the API until SIGINT / SIGTERM (uvicorn's handlers stop it cleanly).

    A zenoh session that cannot open (no router there, credentials or CA refused) is a
    zenoh.ZError here, before the server starts: the command's one line, not a
    traceback from the server's start-up."""
    zenoh.open(zenoh_config(settings)).close()  # type: ignore[no-untyped-call]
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
