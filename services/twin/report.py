"""What a run of the twin tells: its log lines, its status line and its summary."""

from __future__ import annotations

import json
import sys
from dataclasses import asdict, dataclass, field
from typing import TYPE_CHECKING, TextIO

import numpy as np

from twin_core.twin.alarms import STATES

if TYPE_CHECKING:  # types only: pacing logs through this module and needs neither
    from services.twin.intake import Intake
    from twin_core.twin.fleet import FleetTwin


def log(message: str, out: TextIO = sys.stderr) -> None:
    """One line, written whole: the groups' threads log side by side (print writes the
    text and its newline apart, so two threads' lines could run into one)."""
    out.write(f"twin: {message}\n")
    out.flush()


@dataclass
class Summary:
    """What a run did, printed at the end (and as JSON with --json-summary)."""

    boilers: int
    sensor_time_s: float = 0.0
    wall_s: float = 0.0
    messages: int = 0
    samples: int = 0
    verdicts: dict[str, int] = field(default_factory=dict)
    rejected: dict[str, int] = field(default_factory=dict)
    missed: int = 0
    unusable: int = 0
    gated: int = 0
    states_published: int = 0
    forecasts_published: int = 0
    alarm_events: int = 0
    excluded: int = 0
    queries: int = 0
    plans: dict[str, int] = field(default_factory=dict)  # voyage plans accepted, cleared
    plans_rejected: dict[str, int] = field(default_factory=dict)  # refused, per reason
    stopped_by: str = ""
    recording: str | None = None
    compaction: str | None = None  # what closing did to the recording's file
    warnings: list[str] = field(default_factory=list)

    def to_text(self) -> str:
        lines = [
            f"  {self.boilers} boilers, {self.messages} messages, {self.samples} samples "
            f"over {self.sensor_time_s:.1f} s of sensor time in {self.wall_s:.1f} s",
            f"  verdicts: {json.dumps(self.verdicts, sort_keys=True)}",
            f"  rejected payloads: {json.dumps(self.rejected, sort_keys=True)}",
            f"  missed (sequence gaps) {self.missed}, unusable values {self.unusable}, "
            f"gated by the filter {self.gated}",
            f"  published {self.states_published} states, {self.forecasts_published} "
            f"forecasts, {self.alarm_events} alarm events; answered {self.queries} queries",
            f"  samples of sensors diagnosed faulty, left out of the estimate: {self.excluded}",
        ]
        if self.plans or self.plans_rejected:
            p = self.plans
            lines.append(
                f"  voyage plans: {p.get('accepted', 0)} accepted, {p.get('cleared', 0)} "
                f"cleared, rejected {json.dumps(self.plans_rejected, sort_keys=True)}"
            )
        if self.recording:
            lines.append(f"  recording: {self.recording}")
        if self.compaction:
            lines.append(f"  recording {self.compaction}")
        lines += [f"  {w}" for w in self.warnings]
        return "\n".join(lines)


def print_summary(summary: Summary, *, as_json: bool = False, out: TextIO = sys.stdout) -> None:
    if as_json:
        print(json.dumps(asdict(summary), sort_keys=True), file=out)
    else:
        print(summary.to_text(), file=out)


def fleet_clock(twin: FleetTwin) -> float:
    """The newest measurement time of the fleet's initialized boilers (-inf: none yet)."""
    if not twin.initialized.any():
        return -np.inf
    return float(twin.state.t_s[twin.initialized].max())


def status_line(twin: FleetTwin, intake: Intake, names: list[str], clock: float) -> str:
    status = twin.status()
    counts = {s: status.count(s) for s in sorted(set(status))}
    pub = twin.bank.published()
    rows, cols = np.nonzero(pub != STATES.index("normal"))
    shown = [
        f"{names[i]} {twin.table.defs[j].tag}" for i, j in zip(rows[:8], cols[:8], strict=True)
    ]
    more = f" and {len(rows) - 8} more" if len(rows) > 8 else ""
    alarms = ", ".join(shown) + more if shown else "none"
    return (
        f"sensor time {clock:.1f} s; boilers {counts}; alarms not normal: {alarms}; "
        f"verdicts {dict(twin.aligner.counts)}; rejected {intake.rejected()}"
    )
