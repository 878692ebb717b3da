"""What a scenario run does in its worker process: simulate, then write its outputs.

Runs execute in a process pool (``api.runs``), so a long simulation never holds the
server's interpreter. Each worker shares one array of doubles with the server, two per
run slot: the run's progress (-1 queued, 0 … 1 running) and a stop flag the server sets
to cancel it. The progress callback of ``twin_core.model.simulate`` checks the flag and the
run's wall-time budget, so a run stops at its next progress report.

Outputs, in the run's directory: ``result.json`` (columns of arrays), ``trajectory.csv``
(services.offline) and ``recording.rrd`` (dashboards.recording).

A worker dies with the server, whatever kills it: on Linux the kernel sends it SIGKILL
when its parent dies (``prctl(PR_SET_PDEATHSIG)``), and everywhere a thread watches
``os.getppid()`` and ends the process once the parent has gone.
"""

from __future__ import annotations

import ctypes
import os
import signal
import sys
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np
import orjson

PROGRESS_QUEUED = -1.0
STOP = 1.0
SLOT = 3
"""Doubles per run slot in the shared array: progress, stop flag, the worker's start."""
PROGRESS, STOP_FLAG, STARTED = range(SLOT)


def _started(shared: Any, slot: int) -> None:
    """The worker took the run: progress 0, its start time (Unix seconds) for the API."""
    shared[SLOT * slot + PROGRESS] = 0.0
    shared[SLOT * slot + STARTED] = time.time()


_shared: Any = None


class RunStoppedError(Exception):
    """The run was cancelled or ran out of wall time; the message says which."""


PR_SET_PDEATHSIG = 1
"""prctl(2) option: the signal the kernel sends this process when its parent dies."""
WATCH_PARENT_S = 0.5
"""How often the fallback thread checks that the parent lives [s]."""


def init_worker(shared: Any, parent_pid: int | None = None) -> None:
    """Pool initializer: keep the shared progress array; die with ``parent_pid``."""
    global _shared
    _shared = shared
    if parent_pid is not None:
        die_with_parent(parent_pid)


def die_with_parent(parent_pid: int) -> None:
    """End this process when ``parent_pid`` (its parent) dies, however it dies."""
    if sys.platform == "linux":
        # the kernel's own: SIGKILL when the thread that spawned us ends (the server's
        # event loop thread, which lives as long as the server)
        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(PR_SET_PDEATHSIG, signal.SIGKILL, 0, 0, 0)
    # the parent may have died before prctl; and the fallback where prctl does not exist
    if os.getppid() != parent_pid:
        os._exit(1)
    threading.Thread(
        target=_watch_parent, args=(parent_pid,), name="watch-parent", daemon=True
    ).start()


def _watch_parent(parent_pid: int) -> None:
    # an orphan is adopted by init or a subreaper: its parent pid changes
    while os.getppid() == parent_pid:
        time.sleep(WATCH_PARENT_S)
    os._exit(1)


def warm() -> bool:
    """Import what a run needs (a no-op task that starts a worker ahead of time)."""
    import dashboards.recording  # noqa: F401
    import twin_core.model.simulate  # noqa: F401

    return True


def execute(
    run_id: str, doc: dict[str, Any], out_dir: str, slot: int, max_wall_s: float
) -> dict[str, Any]:
    """Run one scenario document; returns figures of the run. Raises ValueError (a bad
    or diverging scenario) or RunStoppedError."""
    from dashboards.recording import record_trajectory
    from services.offline import write_csv
    from twin_core.model.models import get_model
    from twin_core.model.scenario import parse_scenario
    from twin_core.model.simulate import simulate

    t0 = time.perf_counter()
    started = time.time()
    shared = _shared

    def progress(fraction: float) -> None:
        if shared is not None:
            shared[SLOT * slot + PROGRESS] = fraction
            if shared[SLOT * slot + STOP_FLAG] >= STOP:
                raise RunStoppedError("cancelled")
        if time.perf_counter() - t0 > max_wall_s:
            raise RunStoppedError(f"ran longer than max_run_wall_s = {max_wall_s:g} s")

    if shared is not None:
        _started(shared, slot)
    progress(0.0)
    scenario = parse_scenario(doc)
    traj = simulate(scenario, progress=progress)
    t_sim = time.perf_counter() - t0
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    model = get_model(traj.model)
    units = {"time_s": "s", **{n: model.units.get(n, "1") for n in traj.names}}
    data: dict[str, Any] = {"time_s": traj.time_s}
    for name in traj.names:
        data[name] = np.ascontiguousarray(traj[name][:, 0])
    result = {
        "run_id": run_id,
        "scenario": traj.scenario,
        "model": traj.model,
        "samples": int(traj.time_s.shape[0]),
        "columns": ["time_s", *traj.names],
        "units": units,
        "data": data,
    }
    (out / "result.json").write_bytes(orjson.dumps(result, option=orjson.OPT_SERIALIZE_NUMPY))
    write_csv(traj, out / "trajectory.csv")
    record_trajectory(traj, out / "recording.rrd")
    return {
        "started_unix_s": started,
        "samples": int(traj.time_s.shape[0]),
        "simulate_s": t_sim,
        "total_s": time.perf_counter() - t0,
    }


def calibrate(
    run_id: str, job: dict[str, Any], out_dir: str, slot: int, max_wall_s: float
) -> dict[str, Any]:
    """Calibrate the store as ``api.runs.CalibrationJob`` ``job`` says, into
    ``out_dir/calibration.json`` (docs/calibrate.md); figures of the run. Raises
    ValueError (services.calibrate.CalibrateError: nothing to fit, no such run) or
    RunStoppedError (cancelled before it began; the fit itself is not interruptible)."""
    from services.calibrate import calibrate as fit
    from twin_core.model.calibrate import Options

    t0, started = time.perf_counter(), time.time()
    shared = _shared
    if shared is not None:
        if shared[SLOT * slot + STOP_FLAG] >= STOP:
            raise RunStoppedError("cancelled")
        _started(shared, slot)
    out = Path(out_dir) / "calibration.json"
    options = Options(tolerance=job["tolerance"], hold=tuple(job["hold"]))
    outcome = fit(
        Path(job["store"]), out, job["run"], job["vessel"], tuple(job["boilers"]), None, options
    )
    wall = time.perf_counter() - t0
    if wall > max_wall_s:  # kept: the work is done, and the result is good
        outcome.notes.append(f"ran {wall:.0f} s, longer than max_run_wall_s = {max_wall_s:g} s")
    return {
        "run_id": run_id,
        "started_unix_s": started,
        "total_s": wall,
        "boilers": {f.boiler: sorted(f.params) for f in outcome.result.fits},
        "notes": outcome.notes,
    }
