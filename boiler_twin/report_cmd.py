"""``boiler-twin report SOURCE --out FILE.html``: a voyage's diagnosis report
(services.report, docs/report.md)."""

from __future__ import annotations

from pathlib import Path

from pydantic import BaseModel, ConfigDict, Field
from pydantic_settings import CliPositionalArg


class ReportCommand(BaseModel):
    """A voyage of the voyage store as one self-contained HTML page: alarm timeline
    with first-outs, fault episodes with their diagnosis and causal chain, alarm
    performance (EEMUA 191), per-boiler plots, where the recording is."""

    model_config = ConfigDict(extra="forbid")

    source: CliPositionalArg[Path] = Field(description="the voyage store's directory")
    out: Path = Field(description="the HTML file to write")
    run: str | None = Field(default=None, description="the run's id (default: the latest)")
    vessel: str | None = Field(default=None, description="only this vessel")
    boiler: list[str] = Field(default_factory=list, description="only these boilers (repeat)")

    def cli_cmd(self) -> None:
        from services.report import write_report

        done = write_report(self.source, self.out, self.run, self.vessel, self.boiler or None)
        r = done.report
        episodes = sum(len(b.episodes) for b in r.boilers)
        faults = sum(len(b.faults) for b in r.boilers)
        print(
            f"report of run {r.voyage.run}: {len(r.boilers)} boilers, "
            f"{r.figures.performance.activations} activations in {episodes} episodes, "
            f"{faults} fault truths; {done.path} ({done.bytes / 1024:.0f} kB)"
        )
