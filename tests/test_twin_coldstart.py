"""A twin started in mid-voyage (a cold start, or a restart without a snapshot, while
the sensors run on) raises no alarm on a nominal voyage.

The simulated sensors of `boiler-twin sensors` scan the fast signals (pressure, both
levels) every 0.1 s and the valves and steam flow every 0.5 s, so a twin that starts
listening late may first hear a boiler on a scan of its fast signals only, on part of a
scan (the pressure alone), or one boiler a scan after the others. Before each boiler
was started again at its first valve positions (step._complete_start) and judged only
once settled, with its sensors' last change at its first samples, such starts raised
PT_BIAS on every boiler (the filter, run on the model's default valve positions until
the first real ones, read as a step of the pressure), {T}_STALE on every signal not in
the first scan, and, from a backlog, FT_STEAM_STUCK (the steam flow "unchanged" since
the detectors' start at 0 s).
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import pytest

from services.sensors.service import build
from services.sensors.settings import SensorSettings
from twin_core.plant.onboard import fleet_step
from twin_core.twin.fleet import FleetTwin, TwinConfig

N = 3
WINDOW_S = 20.0
Scan = tuple[float, np.ndarray, np.ndarray, np.ndarray, np.ndarray]


def voyage(seed: int, end_s: float) -> list[Scan]:
    """Each scan of a nominal voyage of N boilers: (t, boiler, signal, seq, value)."""
    setup = build(SensorSettings(boilers=N, seed=seed))
    fleet, rng, plant = setup.fleet, setup.noise_rng, setup.state
    out = []
    for _ in range(round(end_s / fleet.dt_s)):
        plant, s = fleet_step(fleet, plant, rng, setup.faults)
        rows, cols = np.nonzero(s.emitted)
        out.append((float(s.t_s), rows, cols, s.seq[rows, cols], s.value[rows, cols]))
    return out


@pytest.fixture(scope="module")
def scans() -> list[Scan]:
    return voyage(7, 40.0 + 0.5 + WINDOW_S)


FIRST: dict[str, Callable[[np.ndarray, np.ndarray], np.ndarray]] = {
    "a whole scan": lambda rows, cols: np.ones(len(rows), dtype=bool),
    "the pressure alone": lambda rows, cols: cols == 0,
    "one boiler alone": lambda rows, cols: rows == 0,
    "a backlog": lambda rows, cols: cols == 0,
}
"""What the first drain holds of the first scan heard; "a backlog": the pressure of the
first scan, then the next BACKLOG scans whole, all in one drain (the steam flow's later
sample is released before the first scan's round is diagnosed: its age there is 0)."""
BACKLOG = 6


@pytest.mark.parametrize("start_s", [40.0, 40.1, 40.3])
@pytest.mark.parametrize("first", sorted(FIRST))
def test_a_twin_started_in_mid_voyage_raises_no_alarm(
    scans: list[Scan], start_s: float, first: str
) -> None:
    twin = FleetTwin(N, TwinConfig(lateness_s=0.0))
    raised = []
    later = [s for s in scans if s[0] >= start_s - 1e-9][: round(WINDOW_S / 0.1)]
    for k, (t, rows, cols, seq, value) in enumerate(later):
        take = FIRST[first](rows, cols) if k == 0 else np.ones(len(rows), dtype=bool)
        twin.offer_many(rows[take], cols[take], np.full(int(take.sum()), t), seq[take], value[take])
        if first == "a backlog" and k < BACKLOG:
            continue  # the scans heard before the twin's first drain: one drain of them all
        raised += [
            (round(t, 1), tr.boiler, tr.alarm, tr.message)
            for tr in twin.advance().transitions
            if tr.is_activation
        ]
    assert raised == []
    assert twin.status() == ["ok"] * N
