"""The diagnosis report: a voyage in the voyage store as one self-contained HTML page.

``write_report(source, out, run=None, vessel=None, boilers=None)`` reads one run of the
store (``voyage.load``), has the core compute its episodes, first-outs, fault findings,
causal chains and alarm figures (``content.report``) and writes the page
(``html.render``). docs/report.md says what it shows and how each figure is defined.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from services.report.content import Report, report
from services.report.html import render
from services.report.voyage import ReportError, Voyage, load

__all__ = ["Report", "ReportError", "Voyage", "Written", "load", "render", "report", "write_report"]


@dataclass(frozen=True)
class Written:
    path: Path
    report: Report
    bytes: int


def write_report(
    source: Path,
    out: Path,
    run: str | None = None,
    vessel: str | None = None,
    boilers: list[str] | None = None,
) -> Written:
    """Write the report of ``source``'s run to ``out`` (its folder created)."""
    content = report(load(source, run, vessel, boilers))
    page = render(content)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_name(f".{out.name}.tmp")
    tmp.write_text(page, encoding="utf-8")
    tmp.replace(out)
    return Written(out, content, len(page.encode()))
