"""What a scenario run does in its worker process: simulate, then write its outputs.

Runs execute in a process pool (``api.runs``), so a long simulation never holds the
server's interpreter. Each worker shares one array of doubles with the server, two per
run slot: the run's progress (-1 queued, 0 … 1 running) and a stop flag the server sets
to cancel it. The progress callback of ``twin_core.model.simulate`` checks the flag and the
run's wall-time budget, so a run stops at its next progress report.

Outputs, in the run's directory: ``result.json`` (columns of arrays), ``trajectory.csv``
(services.offline) and ``recording.rrd`` (dashboards.recording).
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

import numpy as np
import orjson

PROGRESS_QUEUED = -1.0
STOP = 1.0

_shared: Any = None


class RunStoppedError(Exception):
    """The run was cancelled or ran out of wall time; the message says which."""


def init_worker(shared: Any) -> None:
    """Pool initializer: keep the shared progress array."""
    global _shared
    _shared = shared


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
            shared[2 * slot] = fraction
            if shared[2 * slot + 1] >= STOP:
                raise RunStoppedError("cancelled")
        if time.perf_counter() - t0 > max_wall_s:
            raise RunStoppedError(f"ran longer than max_run_wall_s = {max_wall_s:g} s")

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
