"""Steam-demand profiles of a voyage, drawn from a seeded random generator.

A voyage is a sequence of legs, each with its own way of asking for steam:

    port          low load (hotel load, cargo pumps), changes every few minutes
    manoeuvring   frequent changes (every 20–90 s) between low and medium load
    sea           steady high load, slow small changes over minutes
    load_change   a deliberate change of the sea load (speed change) over 1–3 minutes

in the order port → manoeuvring → sea (→ load_change → sea)… → manoeuvring → port, and
round again until the duration is filled. The demand is a load, the fraction of rated
steam; ``steam_schedule`` turns it into a scenario ``Table`` of the model's steam input
(seed ``mu_p``, bell_astrom ``u2``) that the simulator samples like any schedule.
The durations and loads of the legs are data (``PLAN``); ``scale`` shortens every
duration, so that a short run shows every kind of leg.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Final, Literal

import numpy as np

from twin_core.model.models.bell_astrom import OPERATING_U
from twin_core.model.scenario import Table
from twin_core.model.terms import FloatArray

LegKind = Literal["port", "manoeuvring", "sea", "load_change"]
Range = tuple[float, float]


@dataclass(frozen=True)
class LegPlan:
    """How one kind of leg asks for steam; times in seconds, loads as fractions of rated.

    Within the leg the load moves to a new level every ``hold_s`` (drawn uniformly),
    ramping over ``ramp_s``. A new level is drawn uniformly from ``load`` unless
    ``step`` is given: then it is the current level plus a change of that size (either
    sign for sea, ± a drawn size for load_change), kept within ``load``.
    """

    duration_s: Range
    load: Range
    hold_s: Range
    ramp_s: Range
    step: Range | None = None


PLAN: Final[Mapping[str, LegPlan]] = {
    # assumption: shaped after a small cargo ship's auxiliary-boiler demand, not measured
    "port": LegPlan(duration_s=(1200, 3600), load=(0.08, 0.2), hold_s=(180, 600), ramp_s=(30, 120)),
    "manoeuvring": LegPlan(
        duration_s=(600, 1800), load=(0.15, 0.6), hold_s=(20, 90), ramp_s=(5, 20)
    ),
    "sea": LegPlan(
        duration_s=(3600, 21600),
        load=(0.55, 0.75),
        hold_s=(600, 1800),
        ramp_s=(120, 300),
        step=(0.0, 0.03),
    ),
    "load_change": LegPlan(
        duration_s=(300, 900),
        load=(0.45, 0.75),
        hold_s=(300, 900),
        ramp_s=(60, 180),
        step=(0.1, 0.2),
    ),
}

SEA_LOAD_CHANGES: Final = (0, 2)
"""How many load changes one sea passage holds (drawn uniformly, both ends included)."""


@dataclass(frozen=True)
class Leg:
    kind: LegKind
    start_s: float
    end_s: float


@dataclass(frozen=True)
class VoyageProfile:
    """The demand as a piecewise-linear load (fraction of rated steam) over time."""

    times_s: FloatArray
    load: FloatArray
    legs: tuple[Leg, ...]

    def at(self, t_s: FloatArray | float) -> FloatArray:
        """The load at times ``t_s`` (held beyond the ends)."""
        return np.interp(np.asarray(t_s, dtype=np.float64), self.times_s, self.load)

    def leg_at(self, t_s: float) -> LegKind:
        for leg in self.legs:
            if leg.start_s <= t_s < leg.end_s:
                return leg.kind
        return self.legs[-1].kind


def _legs(rng: np.random.Generator) -> list[LegKind]:
    """One round trip: port, manoeuvring, sea with its load changes, manoeuvring."""
    lo, hi = SEA_LOAD_CHANGES
    sea: list[LegKind] = ["sea"]
    for _ in range(int(rng.integers(lo, hi + 1))):
        sea += ["load_change", "sea"]
    return ["port", "manoeuvring", *sea, "manoeuvring"]


def generate_voyage(
    rng: np.random.Generator,
    duration_s: float,
    *,
    scale: float = 1.0,
    start: LegKind = "port",
    plan: Mapping[str, LegPlan] = PLAN,
) -> VoyageProfile:
    """A voyage of ``duration_s`` seconds; the same generator state gives the same one."""
    if not (np.isfinite(duration_s) and duration_s > 0):
        raise ValueError(f"duration_s must be a positive number, got {duration_s}")
    if not (np.isfinite(scale) and scale > 0):
        raise ValueError(f"scale must be a positive number, got {scale}")
    if start not in plan or start == "load_change":
        raise ValueError(f"start must be port, manoeuvring or sea, got {start!r}")

    def uniform(r: Range) -> float:
        return float(rng.uniform(r[0], r[1]))

    load = uniform(plan[start].load)
    times, loads = [0.0], [load]
    legs: list[Leg] = []
    t = 0.0
    order = _legs(rng)
    k = order.index(start)
    while t < duration_s:
        kind = order[k]
        p = plan[kind]
        end = min(t + uniform(p.duration_s) * scale, duration_s)
        legs.append(Leg(kind, t, end))
        tc = max(t, times[-1])  # after the last ramp of the leg before
        while tc < end:
            if p.step is None:
                target = uniform(p.load)
            else:
                size = uniform(p.step)
                if kind == "load_change":  # a speed change: away from the nearer bound
                    up = load < 0.5 * (p.load[0] + p.load[1])
                    size = size if up else -size
                else:
                    size = size if rng.random() < 0.5 else -size
                target = float(np.clip(load + size, *p.load))
            ramp = uniform(p.ramp_s) * scale
            hold = uniform(p.hold_s) * scale
            if tc > times[-1]:
                times.append(tc)
                loads.append(load)
            times.append(tc + ramp)
            loads.append(target)
            load = target
            tc += ramp + hold
        t = end
        k = (k + 1) % len(order)
        if k == 0:
            order = _legs(rng)
    return VoyageProfile(np.array(times), np.array(loads), tuple(legs))


def steam_input(model_name: str, load: FloatArray) -> FloatArray:
    """The steam input that draws ``load`` (fraction of rated steam) at nominal pressure.

    seed: ``mu_p = load`` (μP = 1 is rated steam). bell_astrom: the steam flow is
    (1.1·u2 − 0.19)·x1 kg/s, rated at the operating point (u2 = 0.69, x1 = 108), so
    ``u2 = (load·(1.1·0.69 − 0.19) + 0.19) / 1.1``.
    """
    load = np.asarray(load, dtype=np.float64)
    if model_name == "seed":
        return load.copy()
    if model_name == "bell_astrom":
        u2_rated = OPERATING_U[1]
        out: FloatArray = (load * (1.1 * u2_rated - 0.19) + 0.19) / 1.1
        return out
    raise ValueError(f"no steam input for model {model_name!r}")


def steam_schedule(profile: VoyageProfile, model_name: str) -> Table:
    """The profile as a schedule of the model's steam input (linear interpolation)."""
    values = steam_input(model_name, profile.load)
    return Table(
        kind="table",
        times_s=[float(t) for t in profile.times_s],
        values=[float(v) for v in values],
        interpolation="linear",
    )
