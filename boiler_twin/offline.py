"""The offline commands: ``boiler-twin scenario list | run`` and ``boiler-twin structure``.

Each command is a pydantic model; pydantic-settings builds its flags from the fields
(boiler_twin.cli) and calls ``cli_cmd`` with the values validated.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

from pydantic import BaseModel, ConfigDict, Field, field_validator
from pydantic_settings import CliPositionalArg, CliSubCommand

from boiler_twin.errors import run_subcommand
from twin_core.model import scenario as scenarios
from twin_core.model.models import MODELS, get_model


class ScenarioList(BaseModel):
    """The built-in scenarios, one per line, name first (name, model, duration and
    description, tab separated), or as a JSON array."""

    model_config = ConfigDict(extra="forbid", validate_by_name=True)

    json_: bool = Field(
        default=False,
        alias="json",
        description="a JSON array of {name, model, duration_s, dt_s, description}",
    )

    def cli_cmd(self) -> None:
        listed = [scenarios.builtin(name) for name in scenarios.builtin_names()]
        if self.json_:
            keys = ("name", "model", "duration_s", "dt_s", "description")
            print(json.dumps([s.model_dump(include=set(keys)) for s in listed], indent=2))
            return
        for s in listed:
            print(f"{s.name}\t{s.model}\t{s.duration_s:g} s\t{s.description}")


class ScenarioRun(BaseModel):
    """Runs a scenario offline; writes DIR/trajectory.csv, one PNG per plot and
    DIR/recording.rrd."""

    model_config = ConfigDict(extra="forbid")

    name_or_file: CliPositionalArg[str] = Field(
        description="a built-in scenario name or a scenario JSON file"
    )
    out: Path = Field(description="output directory (created)")
    quiet: bool = Field(default=False, description="no progress bar")

    def cli_cmd(self) -> None:
        from services.offline import run_scenario

        s = scenarios.resolve(self.name_or_file)
        result = run_scenario(s, self.out, show_progress=not self.quiet)
        print(
            f"scenario {s.name} ({s.model}): {s.n_steps} steps of {s.dt_s:g} s simulated in "
            f"{result.simulate_s * 1e3:.0f} ms; outputs written in {result.total_s:.2f} s"
        )
        print(f"  trajectory: {result.csv}")
        for p in result.plots:
            print(f"  plot:       {p}")
        print(f"  recording:  {result.recording}  (open with: rerun {result.recording})")


class ScenarioCommand(BaseModel):
    """Offline scenarios (what-if simulations): the built-in catalogue, and runs of a
    built-in or a file."""

    model_config = ConfigDict(extra="forbid", validate_by_name=True)

    list_: CliSubCommand[ScenarioList] = Field(
        alias="list", description="the built-in scenarios, one per line, name first"
    )
    run: CliSubCommand[ScenarioRun] = Field(description="run a scenario offline")

    def cli_cmd(self) -> None:
        run_subcommand(self, "boiler-twin scenario")


class StructureCommand(BaseModel):
    """The model's causal links and feedback loops with their polarity: the plant
    alone, or with the governors closed."""

    model_config = ConfigDict(extra="forbid", validate_by_name=True)

    model: str = Field(default="seed", description=f"the model: {', '.join(sorted(MODELS))}")
    governors: bool = Field(default=False, description="close the loops through the governors")
    json_: bool = Field(default=False, alias="json", description="print JSON")
    out: Path | None = Field(default=None, description="write the diagram (.svg or .png)")

    @field_validator("model")
    @classmethod
    def _known(cls, v: str) -> str:
        if v not in MODELS:
            raise ValueError(f"unknown model {v!r}; models: {', '.join(sorted(MODELS))}")
        return v

    def cli_cmd(self) -> None:
        from twin_core.model import structure

        st = structure.derive(get_model(self.model), governors=self.governors)
        if self.out is not None:
            from dashboards.structure_diagram import draw

            draw(st, self.out)
        print(json.dumps(st.to_json(), indent=2) if self.json_ else st.to_text())
        if self.out is not None:
            print(f"diagram: {self.out}", file=sys.stderr)
