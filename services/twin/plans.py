"""The voyage plans the twin holds: each boiler's expected steam demand (a load programme,
a passage plan), put on ``.../plan/demand`` (services/bus/schemas.py ``VoyagePlan``), the
latest kept per boiler, and turned into the core's plans for the regular forecasts.

A plan arrives by a put on its key (a delete or a plan without points clears it) or as
the payload of a get on the same key, which is answered with the plan the twin now holds
(REST's ``PUT .../plan``); a get without a payload asks for the plan held. A bad plan is
counted by its reason (``rejected``), logged in one line, and changes nothing.
"""

from __future__ import annotations

import json
import math
import threading
from collections.abc import Sequence
from contextlib import ExitStack
from dataclasses import dataclass
from typing import TextIO

import numpy as np
import zenoh

from services.bus import BoilerId, DecodeError, KeySpace, decode, encode
from services.bus.codec import RejectCounter
from services.bus.schemas import VoyagePlan
from services.bus.zenoh_config import JSON, check_encoding
from services.twin.report import log
from twin_core.model.rating import SIGNALS
from twin_core.model.terms import FloatArray
from twin_core.twin.fleet import FleetTwin, Plan
from twin_core.twin.forecast import GOVERNOR_STEP_S

VOYAGE_PLAN = "voyage_plan"
"""The forecast's ``assumption`` where a boiler's voyage plan sets its steam demand."""


def core_plan(plan: VoyagePlan, t0_s: float, valve_now_pct: float, horizon_s: float) -> Plan | None:
    """The core's plan (lead times from ``t0_s``, the steam valve's position [%] from each)
    of a voyage plan over a forecast issued at ``t0_s``; None where it does not apply (no
    points, or ``valid_until_t_s`` reached).

    Before the plan's first time the valve holds ``valve_now_pct`` (where the twin holds it
    now); past its last the last value holds. A change takes effect at the forecast's first
    governor sample at or after it (twin_core.twin.forecast), so the lead times are rounded
    up to that grid: a forecast of many boilers has at most one lead per governor step.
    With ``timing_s`` > 0 each change is spread evenly over ± ``timing_s`` around its time
    (the expected position when the time is off by a uniform error that large), evaluated
    at every governor sample of the horizon."""
    if plan.clears or (plan.valid_until_t_s is not None and t0_s >= plan.valid_until_t_s):
        return None
    t = np.asarray(plan.t_s, dtype=np.float64)
    v = np.asarray(plan.steam_valve, dtype=np.float64)
    h = GOVERNOR_STEP_S
    if plan.timing_s > 0:
        return {"steam_valve": _spread(t, v, plan.timing_s, t0_s, valve_now_pct, horizon_s)}
    k = int(np.searchsorted(t, t0_s, side="right")) - 1  # the point in effect at t0_s
    first = float(v[k]) if k >= 0 else valve_now_pct
    ahead = (t > t0_s) & (t - t0_s < horizon_s)
    leads = np.ceil((t[ahead] - t0_s) / h - 1e-9) * h
    values = v[ahead]
    # of equal leads, the last point counts
    last = np.append(leads[1:] != leads[:-1], True) if len(leads) else np.zeros(0, dtype=bool)
    return {
        "steam_valve": (
            [0.0, *leads[last].tolist()],
            [first, *values[last].tolist()],
        )
    }


def _spread(
    t: FloatArray, v: FloatArray, spread_s: float, t0_s: float, now_pct: float, horizon_s: float
) -> tuple[list[float], list[float]]:
    """(leads, positions) of a plan whose changes each ramp over ± ``spread_s``, at every
    governor sample of the horizon (a point only where the position moves)."""
    h = GOVERNOR_STEP_S
    leads = np.arange(0.0, horizon_s + h / 2, h)
    times = t0_s + leads
    levels = np.concatenate([[now_pct], v])  # the valve now, then the plan's positions
    steps = np.diff(levels)  # the change at each t
    a = int(np.searchsorted(t, t0_s - spread_s, side="right"))  # changes done by t0_s
    b = int(np.searchsorted(t, t0_s + horizon_s + spread_s, side="left"))
    frac = np.clip((times[:, None] - t[None, a:b] + spread_s) / (2.0 * spread_s), 0.0, 1.0)
    mean = levels[a] + frac @ steps[a:b]
    keep = np.concatenate([[True], np.abs(np.diff(mean)) > 1e-9])
    return leads[keep].tolist(), mean[keep].tolist()


class Plans:
    """The latest voyage plan of each of ``boilers``, from the bus; thread-safe (zenoh's
    callback threads set them, the forecaster reads them)."""

    def __init__(self, keys: KeySpace, boilers: list[BoilerId], out: TextIO) -> None:
        self._keys, self._boilers, self._out = keys, boilers, out
        self._index = {keys.plan(b): i for i, b in enumerate(boilers)}
        self._held: dict[int, VoyagePlan] = {}
        self._lock = threading.Lock()
        self.rejects = RejectCounter()
        self.accepted = self.cleared = 0

    def declare(self, session: zenoh.Session, vessel: str, entities: ExitStack) -> None:
        """The subscriber on the vessel's plan keys (services.twin.queries answers gets)."""
        selector = self._keys.plans(vessel=vessel)
        entities.enter_context(session.declare_subscriber(selector, self.on_sample))

    @property
    def index(self) -> dict[str, int]:
        """Each plan key's boiler."""
        return self._index

    # -- holding ----------------------------------------------------------------------

    def held(self, boiler: int) -> VoyagePlan | None:
        with self._lock:
            return self._held.get(boiler)

    def set(self, boiler: int, plan: VoyagePlan) -> None:
        """Hold ``plan`` for ``boiler`` (a plan without points clears it)."""
        name = self._boilers[boiler]
        with self._lock:
            before = self._held.get(boiler)
            if plan.clears:
                self._held.pop(boiler, None)
                self.cleared += before is not None
            else:
                self._held[boiler] = plan
                self.accepted += 1
        if plan.clears:
            if before is not None:
                log(f"plan of {name} cleared ({plan.source})", self._out)
            return
        if plan == before:  # the same again (a publisher repeating it): said already
            return
        until = "" if plan.valid_until_t_s is None else f", valid until {plan.valid_until_t_s:g}"
        log(
            f"plan of {name} from {plan.source!r}: {len(plan.t_s)} points, "
            f"t_s {plan.t_s[0]:g}..{plan.t_s[-1]:g}{until}",
            self._out,
        )

    def clear(self, boiler: int, why: str) -> None:
        self.set(boiler, VoyagePlan(source=why))

    def rejected(self) -> dict[str, int]:
        return self.rejects.snapshot()

    def _reject(self, key: str, err: DecodeError) -> None:
        self.rejects.record(err)
        log(f"plan on {key} rejected: {err}", self._out)

    # -- the bus ----------------------------------------------------------------------

    def on_sample(self, sample: zenoh.Sample) -> None:
        key = str(sample.key_expr)
        boiler = self._index.get(key)
        if boiler is None:  # another group's boiler (services.twin.groups), or nobody's
            return
        try:
            if sample.kind == zenoh.SampleKind.DELETE:
                self.clear(boiler, "deleted on the bus")
                return
            check_encoding(sample.encoding)
            plan = decode(sample.payload.to_bytes(), VoyagePlan)
        except DecodeError as err:
            self._reject(key, err)
            return
        except Exception as err:  # a zenoh thread must not die
            log(f"plan on {key}: internal error {err!r}", self._out)
            return
        self.set(boiler, plan)

    def answer(self, query: zenoh.Query, hits: list[int]) -> None:
        """A get on plan keys (``hits``: the boilers it asks for): with a plan as payload,
        set it (one boiler only); answered with the plans now held, or for one boiler
        without a plan an empty one (a wildcard's answer leaves those out)."""
        selector = str(query.key_expr)
        payload = query.payload.to_bytes() if query.payload is not None else b""
        if payload:
            try:
                check_encoding(query.encoding)
                plan = decode(payload, VoyagePlan)
                if len(hits) != 1:
                    raise ValueError("a plan is for one boiler: give its key, not a wildcard")
            except DecodeError as err:
                self._reject(selector, err)
                body = {"error": str(err), "field": err.field}
                query.reply_err(json.dumps(body).encode(), encoding=JSON)
                return
            except ValueError as err:
                query.reply_err(json.dumps({"error": str(err)}).encode(), encoding=JSON)
                return
            self.set(hits[0], plan)
        for i in hits:
            held = self.held(i)
            key = self._keys.plan(self._boilers[i])
            if held is not None:
                query.reply(key, encode(held), encoding=JSON)
            elif len(hits) == 1:
                query.reply(key, encode(VoyagePlan(source="no plan held")), encoding=JSON)

    # -- the forecasts ----------------------------------------------------------------

    def rows(
        self, twin: FleetTwin, idx: np.ndarray, t0_s: FloatArray, u_now: FloatArray
    ) -> tuple[np.ndarray, list[Plan], list[str], list[bool]]:
        """The positions in ``idx`` of the boilers whose plan applies to a forecast issued
        at ``t0_s`` (per boiler), their core plans, their plans' sources and whether each
        may be off in time (``timing_s`` > 0: the bands keep the demand's movement);
        ``u_now`` the steam valve each holds now, in the model's units."""
        col = SIGNALS.index("steam_valve")
        with self._lock:
            held = dict(self._held)
        if not held:
            return np.zeros(0, dtype=np.int64), [], [], []
        horizon = float(twin.config.horizon_s)
        gain, offset = twin.fp.gain[:, col], twin.fp.offset[:, col]
        rows: list[int] = []
        plans: list[Plan] = []
        sources: list[str] = []
        loose: list[bool] = []
        for r, i in enumerate(idx.tolist()):
            plan = held.get(i)
            if plan is None:
                continue
            now = float((u_now[r] - offset[i]) / gain[i])
            got = core_plan(plan, float(t0_s[r]), now if math.isfinite(now) else 0.0, horizon)
            if got is not None:
                rows.append(r)
                plans.append(got)
                sources.append(plan.source)
                loose.append(plan.timing_s > 0)
        return np.asarray(rows, dtype=np.int64), plans, sources, loose


@dataclass(frozen=True)
class Part:
    """Boilers forecast in one core call: without a plan (``plans`` None), or with one
    each, whose sources name them and whose bands keep the demand's movement or not."""

    idx: np.ndarray
    plans: Sequence[Plan] | None = None
    sources: Sequence[str] | None = None
    loose: bool = False


def planned_parts(
    idx: np.ndarray,
    rows: np.ndarray,
    plans: Sequence[Plan],
    sources: Sequence[str],
    loose: Sequence[bool],
) -> list[Part]:
    """The boilers ``idx`` in up to three forecasts: those without a plan, those whose
    plan's times hold, and those whose may be off (``rows`` the planned ones' positions
    in ``idx``); an empty part left out."""
    parts = []
    rest = np.delete(idx, rows)
    if len(rest):
        parts.append(Part(rest))
    for flag in (False, True):
        pick = [k for k, lo in enumerate(loose) if lo == flag]
        if pick:
            parts.append(
                Part(
                    idx[rows[pick]],
                    [plans[k] for k in pick],
                    [sources[k] for k in pick],
                    flag,
                )
            )
    return parts
