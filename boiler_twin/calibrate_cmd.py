"""``boiler-twin calibrate SOURCE --out params.json``: each boiler's model coefficients
fitted to a recorded voyage (services/calibrate.py, docs/calibrate.md)."""

from __future__ import annotations

import json
import sys
from pathlib import Path

from pydantic import BaseModel, ConfigDict, Field
from pydantic_settings import CliPositionalArg

from boiler_twin.errors import CliError
from twin_core.model.models import MODELS


class CalibrateCommand(BaseModel):
    """Fits each boiler's model coefficients (and the pressure transmitter's offset) to a
    recorded voyage: a voyage store's run or a data logger's CSV. Writes one parameter
    set per boiler, with 95 % intervals and which coefficients the voyage does not
    determine (and what would), to --out; a boiler's ``params`` are what a manifest's
    ``params`` and ``replay --params`` take."""

    model_config = ConfigDict(extra="forbid", validate_by_name=True)

    source: CliPositionalArg[Path] = Field(
        description="a voyage store directory (docs/store.md) or a CSV export (docs/replay.md)"
    )
    out: Path = Field(description="the JSON file to write (docs/calibrate.md)")
    run: str | None = Field(default=None, description="the store's run (default: latest)")
    vessel: str | None = Field(default=None, description="the vessel (default: the only one)")
    boiler: list[str] = Field(default_factory=list, description="only these boilers (repeat)")
    model: str | None = Field(
        default=None, description=f"the model (default: the run's, else seed): {', '.join(MODELS)}"
    )
    hold: list[str] = Field(
        default_factory=list, description="a coefficient held at its nominal value (repeat)"
    )
    tolerance: float = Field(
        default=0.05, gt=0, description="determined: a 95 % interval within ± this share of nominal"
    )
    prior: float = Field(
        default=0.05,
        ge=0,
        description="how far a coefficient held at nominal may be off it (std, share of nominal)",
    )
    json_: bool = Field(default=False, alias="json", description="print the result file too")

    def cli_cmd(self) -> None:
        from services.calibrate import CalibrateError, calibrate
        from twin_core.model.calibrate import Options

        try:
            done = calibrate(
                self.source,
                self.out,
                run=self.run,
                vessel=self.vessel,
                boilers=self.boiler,
                model=self.model,
                options=Options(tolerance=self.tolerance, hold=tuple(self.hold), prior=self.prior),
            )
        except CalibrateError as err:
            raise CliError(str(err)) from None
        if self.json_:
            print(json.dumps(done.document, indent=2))
        else:
            print("\n".join(done.lines()))
            print(f"wrote {self.out}")
        sys.stdout.flush()
