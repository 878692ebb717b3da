"""``boiler-twin demo``: the whole system on one machine, embedded defaults, nothing to start.

Simulated sensors → zenoh → twin (estimates, forecasts, recording) → REST API on
http://127.0.0.1:PORT, each with its own zenoh peer session on loopback: the twin listens
on a free port, the sensors and the API connect to it (multicast scouting off, no
router). They run on threads of this process and stop together: after ``duration`` of
sensor time, or on SIGINT / SIGTERM. A steam leak is injected on the last boiler halfway
through, so there is something to diagnose; ``--no-fault`` leaves it out.

Each demo is a new run (its id in the store, the journal and the recording): a journal
left by an earlier demo keeps that run's alarms as history, and nothing of them is
restored; ``--resume`` continues the last run's twin instead, as a restarted ``boiler-twin
twin`` does. ``--web`` streams the recording to rerun's web viewer on loopback as well
(dashboards.web_viewer), and keeps it serving after the run until Ctrl-C.
"""

from __future__ import annotations

import shlex
import socket
import sys
import threading
import time
from pathlib import Path
from typing import Any

from boiler_twin.errors import CliError
from boiler_twin.settings import DemoSettings, check_port
from dashboards.web_viewer import ViewerError, WebViewer
from services.bus.zenoh_config import embedded_config
from services.sensors.service import main as run_sensors
from services.sensors.service import stop_on_signals
from services.sensors.settings import SensorSettings, parse_fault_spec
from services.store.writer import new_run_id
from services.twin.service import Summary as TwinSummary
from services.twin.service import main as run_twin
from services.twin.settings import TwinSettings


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _say(text: str) -> None:
    print(f"demo: {text}", file=sys.stderr, flush=True)


def _start_api(
    port: int, endpoint: str, journal: Path, store: Path | None
) -> tuple[Any, threading.Thread]:
    import uvicorn

    from api.app import create_app
    from api.settings import ApiSettings

    settings = ApiSettings(port=port, zenoh_connect=(endpoint,), journal=journal, store=store)
    server = uvicorn.Server(
        uvicorn.Config(
            create_app(settings),
            host="127.0.0.1",
            port=port,
            log_level="warning",
            access_log=False,
        )
    )
    thread = threading.Thread(target=server.run, name="api", daemon=True)
    thread.start()
    deadline = time.monotonic() + 15.0
    while not server.started and thread.is_alive() and time.monotonic() < deadline:
        time.sleep(0.05)
    return server, thread


CATCH_UP_S = 10.0
"""How long the demo waits, after the sensors' last sample, for the twin to take in the rest
(a twin a few seconds of wall time behind catches up; samples that never reached it, the
tail a closing gateway drops, are not waited for)."""


def _services(
    settings: DemoSettings, viewer: str | None = None
) -> tuple[SensorSettings, TwinSettings, Path]:
    """The simulator's and the twin's settings (one run, one store, the leak half-way) and
    the alarm journal's path."""
    faults: tuple[Any, ...] = ()
    if settings.fault and settings.duration_s:
        start = 0.5 * settings.duration_s
        faults = (
            parse_fault_spec(
                f"steam_leak,start={start:g},magnitude=0.08,boiler=b{settings.boilers}"
            ),
        )
    store = settings.store or settings.rrd.parent / "store"
    run_id = new_run_id()  # the twin's and the simulator's rows are one run's
    sensors = SensorSettings(
        store=store,
        run_id=run_id,
        boilers=settings.boilers,
        speed=settings.speed,
        seed=settings.seed,
        duration_s=settings.duration_s,
        faults=faults,
        status_every_s=0,
    )
    journal = settings.rrd.parent / "journal.sqlite"
    # the twin stops by itself a second of sensor time before the sensors' last sample,
    # before they go quiet (a gateway that stops sending is, to a twin still running, a
    # lost feed: COMM_LOSS)
    twin = TwinSettings(
        store=store,
        run_id=run_id,
        boilers=settings.boilers,
        rrd=settings.rrd,
        journal=journal,
        resume=settings.resume,
        viewer=viewer,
        status_every_s=10.0,
        duration_s=max(settings.duration_s - 1.0, 0.5) if settings.duration_s else None,
    )
    return sensors, twin, journal


def _end_after_sensors(
    twin: threading.Thread, sensors: threading.Thread, stop: threading.Event
) -> None:
    """Once the sensors end, let the twin end by itself at its duration, once it has taken
    in what they sent (on a loaded machine it is behind them, and stopping it with them
    dropped the rest of the run: a leak injected half-way never alarmed), then stop it;
    wait CATCH_UP_S, not forever."""
    while sensors.is_alive() and not stop.is_set():
        sensors.join(0.2)
    deadline = time.monotonic() + CATCH_UP_S
    while twin.is_alive() and not stop.is_set() and time.monotonic() < deadline:
        twin.join(0.2)
    behind = twin.is_alive() and not stop.is_set()
    stop.set()
    twin.join(30.0)
    if behind:
        _say(
            f"the twin had not reached the sensors' end {CATCH_UP_S:g} s after they ended "
            "(behind them, or their last samples never reached it): stopped where it "
            "was (its summary says how far it got)"
        )


def main(settings: DemoSettings) -> TwinSummary:
    """Run the demo; the twin's summary when it ends. OSError, before anything starts,
    if the API's port is taken."""
    if settings.api:
        check_port("127.0.0.1", settings.port)
    caught: list[str] = []  # the signal that stopped the run, if one did
    if not settings.web:
        return _run(settings, None, caught)
    try:
        viewer = WebViewer(port=settings.web_port, grpc_port=settings.web_grpc_port).start()
    except ViewerError as err:
        raise CliError(str(err)) from None
    try:
        _say(f"web viewer (offline), open: {viewer.url}")
        summary = _run(settings, viewer.grpc_url, caught)
        stop = threading.Event()
        with stop_on_signals(stop, caught):
            if not caught:
                _say(f"the run ended; the web viewer serves it on {viewer.url} until Ctrl-C")
                while not stop.wait(0.5) and viewer.alive():
                    pass
    finally:
        viewer.stop()
    return summary


def _run(settings: DemoSettings, viewer: str | None, caught: list[str]) -> TwinSummary:
    endpoint = f"tcp/127.0.0.1:{_free_port()}"
    stop = threading.Event()
    sensors, twin, journal = _services(settings, viewer)
    result: list[TwinSummary] = []
    twin_ready = threading.Event()

    def twin_thread() -> None:
        result.append(
            run_twin(
                embedded_config(listen=[endpoint]),
                twin,
                stop=stop,
                ready=lambda _: twin_ready.set(),
            )
        )

    def sensors_thread() -> None:
        twin_ready.wait(30.0)
        run_sensors(embedded_config(connect=[endpoint]), sensors, stop=stop)

    with stop_on_signals(stop, caught):
        threads = [
            threading.Thread(target=twin_thread, name="twin"),
            threading.Thread(target=sensors_thread, name="sensors"),
        ]
        threads[0].start()
        twin_ready.wait(30.0)
        server = None
        if settings.api:
            server, _ = _start_api(settings.port, endpoint, journal, twin.store)
            if server.started:
                _say(f"REST API on http://127.0.0.1:{settings.port} (docs at /docs)")
            else:
                _say(f"REST API did not start on port {settings.port} (in use?); going on without")
        threads[1].start()
        wall = (settings.duration_s or 0) / settings.speed
        _say(
            f"{settings.boilers} boilers at {settings.speed:g}x"
            + (f" for {settings.duration_s:g} s of sensor time (~{wall:.0f} s)" if wall else "")
            + "; Ctrl-C stops"
        )
        _say(
            f"zenoh on {endpoint}: other programs join it as clients, e.g. "
            f"boiler-twin inject SPEC --connect {endpoint} --mode client"
        )
        _end_after_sensors(threads[0], threads[1], stop)
        if server is not None:
            server.should_exit = True
    summary = result[0] if result else TwinSummary(settings.boilers, stopped_by="error")
    shown = shlex.quote(str(settings.rrd))
    _say(
        f"recording: {settings.rrd}  (open it with: rerun {shown}, or offline in a browser: "
        f"boiler-twin view {shown})"
    )
    how = "resumed the last twin" if settings.resume else "a new twin"
    _say(f"alarm journal: {journal} (run {twin.run_id}, {how})")
    _say(f"voyage store: {sensors.store} (run {twin.run_id}; docs/store.md)")
    return summary
