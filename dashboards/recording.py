"""Offline runs as rerun recordings: one entity per variable, on the sensor-time timeline.

Entity paths mirror the zenoh keys: ``fleet/{vessel}/{boiler}/sim/{state|input|output}/{name}``,
with vessel ``offline`` and the scenario's name as the boiler for offline runs.
"""

from __future__ import annotations

import uuid
from pathlib import Path

import numpy as np
import rerun as rr

from dashboards.blueprints import scenario_blueprint
from twin_core.model.models import get_model
from twin_core.model.simulate import Trajectory

APP_ID = "boiler_twin"
TIMELINE = "sensor_time"
OFFLINE_VESSEL = "offline"


def entity_path(root: str, model_name: str, name: str) -> str:
    """Where a variable of an offline run lives: ``{root}/sim/{group}/{name}``."""
    return f"{root}/sim/{get_model(model_name).group(name)}/{name}"


def record_trajectory(traj: Trajectory, path: Path, prefix: str = "fleet") -> Path:
    """Write a trajectory to ``path`` as an .rrd with its blueprint; returns the path."""
    root = f"{prefix}/{OFFLINE_VESSEL}/{traj.scenario}"
    rec = rr.RecordingStream(APP_ID, recording_id=f"scenario-{traj.scenario}-{uuid.uuid4()}")
    rec.save(str(path))
    rec.send_blueprint(scenario_blueprint(traj.model, root))
    model = get_model(traj.model)
    times = rr.TimeColumn(TIMELINE, duration=traj.time_s)
    for name in traj.names:
        entity = entity_path(root, traj.model, name)
        unit = model.units.get(name, "")
        label = f"{name} [{unit}]" if unit else name
        rec.log(entity, rr.SeriesLines(names=label), static=True)
        values = np.ascontiguousarray(traj[name][:, 0], dtype=np.float64)
        rec.send_columns(entity, indexes=[times], columns=rr.Scalars.columns(scalars=values))
    rec.log(
        f"{root}/scenario",
        rr.TextDocument(f"model {traj.model}, scenario {traj.scenario}"),
        static=True,
    )
    rec.flush()
    rec.disconnect()
    return path
