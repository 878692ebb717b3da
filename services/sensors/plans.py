"""The simulator's own voyage plan (``boiler-twin sensors --publish-plan``): the steam
valve's schedule it runs, put as each boiler's ``VoyagePlan`` on ``.../plan/demand``, so
that the twin's forecasts know the demand ahead, as a ship's load programme would tell
them (docs/twin.md, Forecasts). A perfect plan: the schedule itself, sampled."""

from __future__ import annotations

import time
from collections.abc import Sequence

import numpy as np
import zenoh

from services.bus import BoilerId, KeySpace
from services.bus.schemas import MAX_PLAN_POINTS, VoyagePlan
from services.bus.zenoh_config import put_json
from twin_core.plant.onboard import Fleet, FleetState, scheduled_inputs, true_values

PLAN_STEP_S = 1.0
"""The finest step [s] of sensor time at which the schedule is sampled into the plan (the
forecast's governors act every second: twin_core.twin.forecast.GOVERNOR_STEP_S)."""
PLAN_EVERY_S = 10.0
"""Wall seconds between puts of the plan (a twin started later hears it then)."""
CHANGE_PCT = 0.05
"""A sample that moves the valve less than this [%] from the last point is no new point."""


def voyage_plans(
    fleet: Fleet,
    state: FleetState,
    start_s: float,
    end_s: float,
    source: str,
) -> list[VoyagePlan]:
    """Each boiler's plan of its steam valve [%] from ``start_s`` to ``end_s`` (sensor
    time), valid until ``end_s``: the schedule sampled every PLAN_STEP_S (coarser on a long
    run, to stay within MAX_PLAN_POINTS), each step's value the schedule's at its middle,
    points only where the valve moves."""
    span = max(end_s - start_s, PLAN_STEP_S)
    step = max(PLAN_STEP_S, span / (MAX_PLAN_POINTS - 1))
    times = start_s + step * np.arange(int(np.ceil(span / step)))
    col = fleet.bank.signals.index("steam_valve")
    valve = np.stack(
        [
            true_values(fleet, state.plant, scheduled_inputs(fleet, float(t) + step / 2))[:, col]
            for t in times
        ]
    )  # (t, b)
    plans = []
    for b in range(valve.shape[1]):
        keep = [0]
        for k in range(1, len(times)):
            if abs(valve[k, b] - valve[keep[-1], b]) >= CHANGE_PCT:
                keep.append(k)
        plans.append(
            VoyagePlan(
                source=source,
                t_s=times[keep].tolist(),
                steam_valve=np.clip(valve[keep, b], 0.0, 100.0).tolist(),
                valid_until_t_s=float(end_s),
            )
        )
    return plans


class PlanPublisher:
    """Puts each boiler's plan at once and every PLAN_EVERY_S wall seconds after."""

    def __init__(
        self,
        session: zenoh.Session,
        keys: KeySpace,
        boilers: Sequence[BoilerId],
        plans: Sequence[VoyagePlan],
    ) -> None:
        self.session, self.keys, self.boilers, self.plans = session, keys, boilers, plans
        self.next_put = 0.0
        self.puts = 0

    def __call__(self, now: float | None = None) -> None:
        now = time.monotonic() if now is None else now
        if now < self.next_put:
            return
        self.next_put = now + PLAN_EVERY_S
        for boiler, plan in zip(self.boilers, self.plans, strict=True):
            put_json(self.session, self.keys.plan(boiler), plan)
        self.puts += 1
