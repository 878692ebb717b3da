"""``boiler-twin manifest write | check | calibrate``: the fleet manifest (docs/manifest.md).

``write`` puts the manifest that ``--boilers N --vessel V --model M`` stands for in a
TOML file, to edit into the fleet's own; ``check`` validates a file and prints it, one
line per boiler (or as JSON); ``calibrate`` writes a manifest with a calibration's
fitted coefficients and pressure offsets in its boilers (docs/calibrate.md). A bad file
is one line naming the file, the vessel, the boiler and the field, exit status 2
(services.manifest.ManifestError).
"""

from __future__ import annotations

import json
from pathlib import Path

from pydantic import BaseModel, ConfigDict, Field
from pydantic_settings import CliPositionalArg, CliSubCommand

from boiler_twin.errors import CliError, run_subcommand
from services.bus.keys import Vessel
from services.manifest import ModelName, load, shorthand, to_toml, with_calibration


class ManifestWrite(BaseModel):
    """Writes the manifest of --boilers N of --vessel V running --model M (b1 … bN)."""

    model_config = ConfigDict(extra="forbid")

    boilers: int = Field(default=1, ge=1, le=100_000, description="boilers: b1 … bN")
    vessel: Vessel = Field(default="aurora", description="the vessel's name, a key chunk")
    model: ModelName = Field(default="seed", description="the model: seed or bell_astrom")
    out: Path = Field(description="the manifest file to write (TOML)")
    force: bool = Field(default=False, description="replace the file if it exists")

    def cli_cmd(self) -> None:
        if self.out.exists() and not self.force:
            raise CliError(f"{self.out}: exists already (--force replaces it)")
        self.out.parent.mkdir(parents=True, exist_ok=True)
        self.out.write_text(to_toml(shorthand(self.boilers, self.vessel, self.model)))
        print(f"manifest: {self.boilers} boilers of {self.vessel} ({self.model}) in {self.out}")


class ManifestCheck(BaseModel):
    """Validates a manifest and prints its boilers: vessel/boiler, model, rating."""

    model_config = ConfigDict(extra="forbid", validate_by_name=True)

    file: CliPositionalArg[Path] = Field(description="the manifest (.toml, else JSON)")
    json_: bool = Field(default=False, alias="json", description="print it as JSON")

    def cli_cmd(self) -> None:
        manifest = load(self.file)
        if self.json_:
            print(json.dumps(manifest.model_dump(mode="json"), indent=2))
            return
        for v in manifest.vessels:
            for b in v.boilers:
                r = b.full_rating()
                params = ", ".join(f"{k}={x:g}" for k, x in b.params.items())
                print(
                    f"{v.name}/{b.name}\t{b.model}\t{r.nominal_pressure_bar_g:g} bar(g), "
                    f"±{r.level_span_mm:g} mm, {r.rated_steam_t_h:g} t/h\talarms {b.alarms}"
                    + (f"\t{'calibrated' if b.calibrated else 'params'} {params}" if params else "")
                    + (
                        f"\tpressure offset {b.pressure_offset_bar:+g} bar"
                        if b.pressure_offset_bar
                        else ""
                    )
                )
        n = sum(len(v.boilers) for v in manifest.vessels)
        nv = len(manifest.vessels)
        print(f"{self.file}: {nv} vessel{'s' * (nv != 1)}, {n} boiler{'s' * (n != 1)}: valid")


class ManifestCalibrate(BaseModel):
    """Writes the manifest with a calibration's boilers fitted: their params, calibrated
    = true and the pressure offset (boiler-twin calibrate's result)."""

    model_config = ConfigDict(extra="forbid")

    file: CliPositionalArg[Path] = Field(description="the manifest (.toml, else JSON)")
    result: Path = Field(description="the calibration's result (boiler-twin calibrate --out)")
    out: Path = Field(description="the manifest file to write (TOML)")
    force: bool = Field(default=False, description="replace the file if it exists")

    def cli_cmd(self) -> None:
        if self.out.exists() and not self.force:
            raise CliError(f"{self.out}: exists already (--force replaces it)")
        manifest, lines = with_calibration(load(self.file), self.result)
        self.out.parent.mkdir(parents=True, exist_ok=True)
        self.out.write_text(to_toml(manifest))
        load(self.out)  # what was written reads back
        for line in lines:
            print(line)
        n = len(lines)
        print(f"manifest: {n} boiler{'s' * (n != 1)} calibrated in {self.out}")


class ManifestCommand(BaseModel):
    """The fleet manifest: the vessels and their boilers, each with its model, rating,
    parameters and alarm set."""

    model_config = ConfigDict(extra="forbid")

    write: CliSubCommand[ManifestWrite] = Field(description="write the --boilers N manifest")
    check: CliSubCommand[ManifestCheck] = Field(description="validate a manifest and print it")
    calibrate: CliSubCommand[ManifestCalibrate] = Field(
        description="write the manifest with a calibration's boilers fitted"
    )

    def cli_cmd(self) -> None:
        run_subcommand(self, "boiler-twin manifest")
