"""``boiler-twin replay SOURCE --out DIR``: the twin run again over a recorded voyage
(services/twin/replay.py, docs/replay.md)."""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Any

from pydantic import BaseModel, ConfigDict, Field, field_validator
from pydantic_settings import CliPositionalArg

from boiler_twin.errors import CliError
from twin_core.model.models import MODELS


class ReplayCommand(BaseModel):
    """Runs the twin again over a recorded voyage, offline and as fast as the core goes:
    a voyage store's twin run (the same settings give the same states and alarm
    transitions as live), or a data logger's CSV export. With --model, --params,
    --alarms, --manifest or --set: what the twin would have said. Writes a new run into
    DIR/store (and DIR/twin.rrd where the source run had a recording) and prints how its
    alarm transitions compare with the source run's."""

    model_config = ConfigDict(extra="forbid", validate_by_name=True)

    source: CliPositionalArg[Path] = Field(
        description="a voyage store directory (docs/store.md) or a CSV export (docs/replay.md)"
    )
    out: Path = Field(description="output directory (created): store/, twin.rrd")
    run: str | None = Field(default=None, description="the store's twin run (default: latest)")
    model: str | None = Field(default=None, description=f"another model: {', '.join(MODELS)}")
    params: Path | None = Field(
        default=None,
        description='coefficient overrides: {"k": 0.9, …} for every boiler, or a '
        "calibration's result (boiler-twin calibrate: a set per boiler)",
    )
    alarms: Path | None = Field(default=None, description="an alarm set file for every boiler")
    manifest: Path | None = Field(default=None, description="another fleet manifest")
    set_: tuple[str, ...] = Field(
        default=(),
        alias="set",
        description="twin settings changed, FIELD=VALUE (e.g. lateness_s=0.5); repeatable",
    )
    no_recording: bool = Field(default=False, description="write no rerun recording")
    json_: bool = Field(default=False, alias="json", description="print the summary as JSON")

    @field_validator("model")
    @classmethod
    def _known(cls, v: str | None) -> str | None:
        if v is not None and v not in MODELS:
            raise ValueError(f"unknown model {v!r}; models: {', '.join(sorted(MODELS))}")
        return v

    def changed_settings(self) -> dict[str, Any]:
        """``--set`` as a mapping of twin settings (values as JSON where they parse)."""
        out: dict[str, Any] = {}
        for item in self.set_:
            name, eq, text = item.partition("=")
            if not eq or not name.strip():
                raise CliError(f"--set {item!r}: expected FIELD=VALUE, e.g. lateness_s=0.5")
            try:
                out[name.strip()] = json.loads(text)
            except ValueError:
                out[name.strip()] = text
        if self.no_recording:
            out["rrd"] = None
        return out

    def cli_cmd(self) -> None:
        from services.twin.replay import Overrides, replay

        o = Overrides(
            model=self.model,
            params=self.params,
            alarms=self.alarms,
            manifest=self.manifest,
            settings=self.changed_settings(),
        )
        summary = replay(self.source, self.out, run=self.run, overrides=o)
        if self.json_:
            print(json.dumps(summary.to_json(), indent=2))
        else:
            print(summary.to_text())
        sys.stdout.flush()
