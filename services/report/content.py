"""What the diagnosis report says about a voyage, computed by the core from what the
store holds: per boiler its episodes and first-outs, its alarm figures, each fault
truth with the alarm that named it and its causal chain, each diagnosed episode with
the chain of the cause its alarm blames; the same figures over the whole run.

The alarm set is the one the run's twin used (its ``params``: ``builtin`` or a file,
relative to its manifest), the causal structure the model's with its governors closed.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path

from services.report.voyage import BoilerVoyage, FaultTruth, Voyage
from twin_core.model.models import MODELS, get_model
from twin_core.model.structure import Structure, derive
from twin_core.twin import explain
from twin_core.twin.alarms import AlarmSet, builtin_alarm_set, parse_alarm_set
from twin_core.twin.alarms.episodes import Change, Episode, Figures, episodes, figures


@dataclass(frozen=True)
class FaultFinding:
    """A fault truth, what the alarms said after its onset, and its causal chains."""

    fault: FaultTruth
    cause: explain.Cause | None
    diagnosis: explain.Diagnosis | None  # None: it never started in the run
    chains: tuple[explain.Chain, ...]


@dataclass(frozen=True)
class DiagnosedEpisode:
    """An episode in which an alarm blamed a cause (the first such alarm), its chains."""

    episode: Episode
    alarm: str
    t_s: float
    cause: explain.Cause
    chains: tuple[explain.Chain, ...]


@dataclass(frozen=True)
class BoilerReport:
    voyage: BoilerVoyage
    alarm_set: AlarmSet
    alarm_set_note: str
    structure: Structure | None
    episodes: tuple[Episode, ...]
    figures: Figures
    faults: tuple[FaultFinding, ...]
    diagnosed: tuple[DiagnosedEpisode, ...]
    disturbances: tuple[str, ...]  # the state columns that are hidden disturbances


@dataclass(frozen=True)
class Report:
    voyage: Voyage
    boilers: tuple[BoilerReport, ...]
    figures: Figures  # over every boiler of the report


def alarm_set_of(voyage: Voyage, model: str) -> tuple[AlarmSet, str]:
    """The twin's alarm set for ``model`` and a note on where it came from."""
    twin = voyage.twin
    named = twin.params.get("alarms", "builtin") if twin is not None else "builtin"
    if not isinstance(named, str) or named == "builtin":
        return builtin_alarm_set(model), "the model's built-in alarm set"
    path = Path(named)
    manifest = twin.manifest.get("path") if twin is not None else None
    if not path.is_absolute() and manifest:
        path = Path(manifest).parent / path
    try:
        aset = parse_alarm_set(json.loads(path.read_text(encoding="utf-8")), str(path))
    except (OSError, ValueError) as err:
        note = f"the run's alarm set {path} is not readable here ({err}); the built-in one used"
        return builtin_alarm_set(model), " ".join(note.split())
    return aset, f"the run's alarm set, {path}"


def _boiler(voyage: Voyage, b: BoilerVoyage) -> BoilerReport:
    model = b.model if b.model in MODELS else ""
    aset, note = alarm_set_of(voyage, model or "seed")
    order = list(aset.tags)
    causes = {d.tag: explain.alarm_cause(model, d) for d in aset.defs} if model else {}
    structure = derive(get_model(model), governors=True) if model else None
    changes = _changes(b)
    eps = episodes(changes, aset.first_out_window_s, order)
    figs = figures(changes, voyage.t0_s, max(voyage.t1_s, voyage.t0_s), source_by_boiler=False)
    raised = [(c.t_s, c.alarm) for c in changes if c.is_activation]
    findings = []
    for f in b.faults:
        try:
            cause = explain.fault_cause(model, f.kind, f.target or None, f.magnitude)
        except ValueError:
            cause = None
        diag = None
        if cause is not None and not math.isnan(f.onset_s):
            diag = explain.diagnosis(cause, f.onset_s, raised, causes)
        chains = explain.chains(structure, cause) if structure and cause else ()
        findings.append(FaultFinding(f, cause, diag, chains))
    diagnosed = []
    for e in eps:
        blamed = next(((r, causes[r.alarm]) for r in e.raised if causes.get(r.alarm)), None)
        if blamed is None or structure is None:
            continue
        r, cause = blamed
        assert cause is not None
        diagnosed.append(
            DiagnosedEpisode(e, r.alarm, r.t_s, cause, explain.chains(structure, cause))
        )
    states = get_model(model).states if model else ()
    hidden = tuple(
        n
        for n in b.states
        if f"{n}_std" in b.states
        and not n.endswith("_std")
        and n not in states
        and n not in ("t_s", "drum_pressure", "drum_level")
    )
    return BoilerReport(
        b, aset, note, structure, eps, figs, tuple(findings), tuple(diagnosed), hidden
    )


def _changes(b: BoilerVoyage, name: str | None = None) -> list[Change]:
    return [
        Change(x.t_s, name or b.boiler, x.alarm, x.state, x.previous, x.priority)
        for x in b.transitions
    ]


def report(voyage: Voyage) -> Report:
    """The report's content for a loaded voyage."""
    boilers = tuple(_boiler(voyage, b) for b in voyage.boilers)
    changes = [c for b in voyage.boilers for c in _changes(b, f"{b.vessel}/{b.boiler}")]
    whole = figures(changes, voyage.t0_s, max(voyage.t1_s, voyage.t0_s))
    return Report(voyage, boilers, whole)
