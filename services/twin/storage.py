"""The twin's voyage store, opened from its settings: the run's row (id, settings,
manifest, the model's variables) and the writer, wrapped for the twin's call sites
(services.store.twin.TwinStore)."""

from __future__ import annotations

import sys
from dataclasses import asdict, is_dataclass
from typing import Any, TextIO

import numpy as np

from services.bus import BoilerId
from services.manifest import Group
from services.store import RunInfo, StoreWriter, new_run_id
from services.store.twin import TwinStore
from services.twin.settings import TwinSettings
from twin_core.twin.fleet import FleetTwin


def manifest_of(settings: TwinSettings) -> dict[str, Any] | None:
    """The manifest as the run used it: its path and its text (None: no manifest)."""
    if settings.manifest is None:
        return None
    try:
        text = settings.manifest.read_text()
    except OSError as err:
        text = f"(unreadable: {err})"
    return {"path": str(settings.manifest), "text": text}


def params_of(twin: FleetTwin, group: Group | None) -> dict[str, Any]:
    """The model's variables and units, and the group's rating and coefficients."""
    e = twin.estimate(np.arange(1))
    out: dict[str, Any] = {
        "model": twin.model.name,
        "variables": list(e.names),
        "units": {n: twin.model.units.get(n, "1") for n in e.names},
    }
    if group is not None:
        out["coefficients"] = group.overrides_by_boiler()
        out["calibrated"] = group.calibrated_boilers()
        out["pressure_offset_bar"] = group.pressure_offsets()
        out["rating"] = asdict(group.rating) if is_dataclass(group.rating) else str(group.rating)
        out["alarms"] = group.alarms
        out["boilers"] = list(group.boilers)
    return out


def open_twin_store(
    settings: TwinSettings,
    twin: FleetTwin,
    boilers: list[BoilerId],
    group: Group | None,
    out: TextIO = sys.stderr,
    *,
    role: str = "twin",
    source: dict[str, Any] | None = None,
) -> TwinStore | None:
    """The store of ``settings.store`` for a twin loop's ``boilers`` (None: not kept);
    ``role`` "replay" for a replay, with its ``source`` (the run replayed) in its settings."""
    if settings.store is None:
        return None
    run = RunInfo(
        run=settings.run_id or new_run_id(),
        role=role,
        model=settings.model,
        settings={**settings.model_dump(mode="json"), **({"replay_of": source} if source else {})},
        manifest=manifest_of(settings),
        params=params_of(twin, group),
    )
    writer = StoreWriter(settings.store, run, out=out)
    return TwinStore(writer, boilers, settings.store_forecast_every_s)
