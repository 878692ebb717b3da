"""Restarts of the twin during faults, against the run that was not restarted.

A seeded voyage (the simulated sensors of `boiler-twin sensors`) of a fleet whose every
boiler has a fault of its own from ``onset_s`` on is fed to a twin that runs throughout
(the unrestarted run). At each restart time a new ``FleetTwin`` is made as a restarted
service makes it: the alarm states of the journal restored (each alarm's last transition
so far, as ``Journal.restored`` gives them) and, with ``resume``, armed with the
snapshot of what the running twin had learned, taken through its arrays as the journal
stores it (``resume.to_arrays`` / ``from_arrays``); then it misses ``gap_s`` of samples
(the twin down) and is fed the same samples as the running one for ``window_s``, the
first scan cut to its pressure sample (a first drain that holds part of a scan).

A *false alarm* is an alarm the restarted twin raises (an activation) in its window that
the unrestarted run does not raise in the same window; a *forgotten* one is active in the
unrestarted run at the window's end but not in the restarted twin.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from services.sensors.service import build
from services.sensors.settings import SensorSettings, parse_fault_spec
from twin_core.plant.onboard import fleet_step
from twin_core.twin.alarms import Restored, Transition
from twin_core.twin.fleet import FleetTwin, TwinConfig

FAULTS = (
    "bias:level_a,start={onset},magnitude=-300,boiler=b1",
    "steam_leak,start={onset},magnitude=0.1,boiler=b2",
    "feed_pump,start={onset},magnitude=0.5,boiler=b3",
    "fuel_loss,start={onset},magnitude=0.5,boiler=b4",
)
"""One fault per boiler: a level transmitter's bias, a steam leak, a failing feed pump,
a loss of fuel (twin_core.model.fault_kinds)."""
CONFIG = TwinConfig(lateness_s=0.0)
MAX_GAP_S = 120.0
WARMUP_S = 60.0


def restored_of(transitions: Sequence[Transition]) -> list[Restored]:
    """Each alarm's last transition as the journal restores it (Journal.restored)."""
    last = {(tr.boiler, tr.alarm): tr for tr in transitions}
    return [
        Restored(
            boiler=tr.boiler,
            alarm=tr.alarm,
            state=tr.state,
            since_s=tr.t_s,
            first_out=tr.first_out,
            shelved_until_s=tr.shelved_until_s,
            user=tr.user,
            comment=tr.comment,
            action=tr.cause if tr.user is not None else None,
        )
        for tr in last.values()
    ]


def active(twin: FleetTwin) -> set[tuple[int, str]]:
    """(boiler, alarm) of every active alarm."""
    tags = twin.table.alarms.tags
    return {(int(i), tags[j]) for i, j in zip(*np.nonzero(twin.bank.active), strict=True)}


@dataclass
class Restarted:
    """One restart: when, the twin made then, and what it raised in its window."""

    at_s: float
    gap_s: float
    twin: FleetTwin
    transitions: list[tuple[float, Transition]] = field(default_factory=list)
    false_alarms: set[tuple[int, str]] = field(default_factory=set)
    forgotten: set[tuple[int, str]] = field(default_factory=set)
    active_at_restart: set[tuple[int, str]] = field(default_factory=set)
    started: bool = False


def run(
    seed: int,
    onset_s: float,
    restarts: Sequence[tuple[float, float]],
    window_s: float,
    *,
    resume: bool = True,
    new_epoch: bool = False,
    faults: Sequence[str] = FAULTS,
) -> tuple[FleetTwin, list[Restarted]]:
    """The unrestarted twin and each restart (at_s, gap_s) of ``restarts``; ``resume``:
    armed with the snapshot (else the alarms only, as before the snapshot existed);
    ``new_epoch``: the gateway restarted too (its samples carry another epoch; without
    ``resume``, armed with no snapshot: the fresh start with its warm-up)."""
    n = len(faults)
    specs = tuple(parse_fault_spec(f.format(onset=onset_s)) for f in faults)
    setup = build(SensorSettings(boilers=n, seed=seed, faults=specs))
    fleet, rng, plant = setup.fleet, setup.noise_rng, setup.state
    twin = FleetTwin(n, CONFIG)
    seen: list[tuple[float, Transition]] = []
    todo = sorted(restarts)
    live: list[Restarted] = []
    end = max(at + gap for at, gap in restarts) + window_s
    final: dict[float, set[tuple[int, str]]] = {}
    for _ in range(round(end / fleet.dt_s)):
        plant, s = fleet_step(fleet, plant, rng, setup.faults)
        t = float(s.t_s)
        while todo and t >= todo[0][0]:
            at, gap = todo.pop(0)
            again = FleetTwin(n, CONFIG)
            again.restore(restored_of([tr for _, tr in seen]))
            if resume:
                from twin_core.twin import resume as rs  # not in a twin before snapshots

                learned = rs.from_arrays(rs.to_arrays(twin.learned()), again.learned())
                again.arm(learned, MAX_GAP_S, WARMUP_S)
            elif new_epoch:  # a restart that finds no snapshot to resume from
                again.arm(None, MAX_GAP_S, WARMUP_S)
            live.append(Restarted(at, gap, again, active_at_restart=active(twin)))
        rows, cols = np.nonzero(s.emitted)
        args = (rows, cols, np.full(len(rows), t), s.seq[rows, cols], s.value[rows, cols])
        twin.offer_many(*args)
        seen += [(t, tr) for tr in twin.advance().transitions]
        for r in live:
            if r.at_s + r.gap_s <= t < r.at_s + r.gap_s + window_s:
                epoch = np.full(len(rows), 1 if new_epoch else 0)
                # the first drain after the restart holds part of a scan: the pressure only
                take = cols == 0 if not r.started else np.ones(len(rows), dtype=bool)
                r.started = True
                r.twin.offer_many(*(a[take] for a in args), None, epoch[take])
                r.transitions += [(t, tr) for tr in r.twin.advance().transitions]
                final[r.at_s] = active(twin)
    for r in live:
        lo, hi = r.at_s, r.at_s + r.gap_s + window_s
        r.false_alarms = raised(r.transitions, lo, hi) - raised(seen, lo, hi)
        r.forgotten = final[r.at_s] - active(r.twin)
    return twin, live


def raised(
    transitions: Sequence[tuple[float, Transition]], lo_s: float, hi_s: float
) -> set[tuple[int, str]]:
    """(boiler, alarm) of every activation in [lo_s, hi_s)."""
    return {(tr.boiler, tr.alarm) for t, tr in transitions if lo_s <= t < hi_s and tr.is_activation}
