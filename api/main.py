"""``boiler-twin api``: the REST API under uvicorn, on 127.0.0.1 unless told otherwise."""

from __future__ import annotations

import logging

import uvicorn
import zenoh
from uvicorn.logging import DefaultFormatter

from api.app import create_app, zenoh_config
from api.settings import ApiSettings


def _api_log(level: str) -> None:
    """The API's own log lines (``boiler_twin.api``: alarm commands with the key id that
    gave them, failed authentications with the client's address, never a key) on stderr
    beside uvicorn's, at its level."""
    logger = logging.getLogger("boiler_twin.api")
    if not logger.handlers:
        handler = logging.StreamHandler()
        handler.setFormatter(DefaultFormatter("%(levelprefix)s %(message)s"))
        logger.addHandler(handler)
    logger.setLevel("DEBUG" if level == "trace" else level.upper())
    logger.propagate = False


def run(settings: ApiSettings) -> None:
    """Serve the API until SIGINT / SIGTERM (uvicorn's handlers stop it cleanly).

    A zenoh session that cannot open (no router there, credentials or CA refused) is a
    zenoh.ZError here, before the server starts: the command's one line, not a
    traceback from the server's start-up."""
    zenoh.open(zenoh_config(settings)).close()  # type: ignore[no-untyped-call]
    app = create_app(settings)
    _api_log(settings.log_level)
    uvicorn.run(
        app,
        host=settings.host,
        port=settings.port,
        log_level=settings.log_level,
        access_log=False,
        server_header=False,
        timeout_graceful_shutdown=5,
    )
