"""The twin's queryables (the latest state; the latest, a fresh or a what-if forecast;
alarm lists and alarm commands) and the batcher that computes the forecasts they ask for."""

from __future__ import annotations

import json
import threading
from collections import deque
from collections.abc import Callable, Mapping, Sequence
from contextlib import ExitStack
from dataclasses import dataclass
from typing import Any, TextIO

import numpy as np
import zenoh

from services.bus import BoilerId, DecodeError, KeySpace, decode, encode
from services.bus.schemas import AlarmCommand, WhatIfRequest
from services.bus.zenoh_config import JSON, check_encoding
from services.twin.plans import Plans
from services.twin.publishing import AlarmPublisher, Publisher, alarm_list, forecast_documents
from services.twin.report import log
from twin_core.twin.bounds import MAX_FORECAST_HORIZON_S, MAX_FORECAST_STEP_S, check_forecast_span
from twin_core.twin.fleet import FleetTwin, Plan

MAX_WAITING = 256
"""Fresh and what-if forecasts that may wait for the batcher; more are refused ("busy")."""


def _param(query: zenoh.Query, name: str) -> float | None:
    """A numeric selector parameter, or None; ValueError naming it if it is not one."""
    text = query.parameters.get(name)
    if text is None or text == "":
        return None
    try:
        value = float(text)
    except ValueError:
        raise ValueError(f"parameter {name}={text!r} is not a number") from None
    if not (value > 0 and np.isfinite(value)):
        raise ValueError(f"parameter {name}={text!r} must be a positive number")
    # the same ceilings as a WhatIfRequest's and REST's (a horizon of 1e9 s is the
    # horizon's fault, not the step's)
    most = {"horizon_s": MAX_FORECAST_HORIZON_S, "step_s": MAX_FORECAST_STEP_S}.get(name)
    if most is not None and value > most:
        raise ValueError(f"{name}: must be at most {most:g} s, got {value:g}")
    return value


@dataclass
class WhatIf:
    """A fresh or what-if forecast asked for, waiting to be computed."""

    query: zenoh.Query
    boilers: list[int]
    horizon_s: float | None
    step_s: float | None
    plan: Plan | None


class WhatIfBatcher:
    """Computes the forecasts queries ask for on a thread of its own, the ones waiting
    together: queries with the same horizon, step and planned valves become the rows of
    one batched FleetTwin.forecast (one row per boiler and plan), so thirty what-ifs cost
    little more than one. Each query is answered and finalized here."""

    def __init__(
        self, twin: FleetTwin, keys: list[str], out: TextIO, capacity: int = MAX_WAITING
    ) -> None:
        self._twin, self._keys, self._out = twin, keys, out
        self.capacity, self.refused = capacity, 0
        self._queue: deque[WhatIf | None] = deque()
        self._wake = threading.Event()
        self._thread = threading.Thread(target=self._run, name="what-if", daemon=True)
        self._thread.start()

    def submit(self, item: WhatIf) -> bool:
        """Queue ``item``; False (counted in ``refused``) when ``capacity`` wait already."""
        if len(self._queue) >= self.capacity:
            self.refused += 1
            return False
        self._queue.append(item)
        self._wake.set()
        return True

    def close(self) -> None:
        self._queue.append(None)
        self._wake.set()
        self._thread.join(10.0)

    def _run(self) -> None:
        while True:
            self._wake.wait()
            self._wake.clear()
            items: list[WhatIf] = []
            while self._queue:
                item = self._queue.popleft()
                if item is None:
                    self._answer_all(items)
                    return
                items.append(item)
            self._answer_all(items)

    def _answer_all(self, items: list[WhatIf]) -> None:
        groups: dict[tuple[Any, ...], list[WhatIf]] = {}
        for it in items:
            planned = tuple(sorted(it.plan)) if it.plan else ()
            groups.setdefault((it.horizon_s, it.step_s, planned), []).append(it)
        for group in groups.values():
            try:
                self._answer(group)
            except Exception as err:  # reported to every asker of the group
                if not isinstance(err, ValueError):
                    log(f"what-if: internal error {err!r}", self._out)
                body = json.dumps(
                    {"error": str(err) if isinstance(err, ValueError) else "internal error"}
                )
                for it in group:
                    it.query.reply_err(body.encode(), encoding=JSON)
            finally:
                for it in group:
                    it.query.drop()  # type: ignore[no-untyped-call]

    def _answer(self, group: list[WhatIf]) -> None:
        twin = self._twin
        rows = [(it, i) for it in group for i in it.boilers]
        idx = np.array([i for _, i in rows], dtype=np.int64)
        first = group[0]
        plans = [it.plan for it, _ in rows] if first.plan else None
        fc = twin.forecast(
            idx,
            horizon_s=first.horizon_s,
            step_s=first.step_s,
            plans=[p for p in plans if p is not None] if plans else None,
        )
        # all made before any is sent: an error answers every query of the group alike
        docs = list(forecast_documents(fc, twin.model, twin.rating, twin.limits, idx))
        for (it, i), doc in zip(rows, docs, strict=True):
            it.query.reply(self._keys[i], doc, encoding=JSON)


def matching(selector: str, table: dict[str, int]) -> list[int]:
    """The boilers (values of ``table``, by key) a query's key expression asks for."""
    if selector in table:
        return [table[selector]]
    ke = zenoh.KeyExpr(selector)
    return [i for k, i in table.items() if ke.intersects(zenoh.KeyExpr(k))]


class Queries:
    """Answers the queries on states, forecasts and alarms; ``count`` counts them.

    Handlers run on zenoh's threads: one must not die, so an unexpected error is logged
    and answered as an internal error. ``lock`` is held while an alarm command changes
    the alarms, which the loop changes too."""

    def __init__(
        self,
        twin: FleetTwin,
        keys: KeySpace,
        boilers: list[BoilerId],
        pub: Publisher,
        whatifs: WhatIfBatcher,
        alarms: AlarmPublisher,
        lock: threading.Lock,
        out: TextIO,
        plans: Plans | None = None,
    ) -> None:
        """``plans``: the voyage plans, whose keys' gets these answer too."""
        self._twin, self._keys, self._boilers = twin, keys, boilers
        self._plans = plans
        self._pub, self._whatifs, self._alarms = pub, whatifs, alarms
        self._lock, self._out = lock, out
        self._states = {keys.state(b): i for i, b in enumerate(boilers)}
        self._forecasts = {keys.forecast(b): i for i, b in enumerate(boilers)}
        self._alarm_lists = {keys.alarm_list(b): i for i, b in enumerate(boilers)}
        self.count = 0

    def declare(self, session: zenoh.Session, vessel: str, entities: ExitStack) -> None:
        """The queryables of the vessel's boilers, undeclared when ``entities`` closes."""
        keys = self._keys
        for selector, handler in (
            (keys.states(vessel=vessel), self.on_state),
            (keys.forecasts(vessel=vessel), self.on_forecast),
            (keys.alarm_lists(vessel=vessel), self.on_alarms),
            (keys.plans(vessel=vessel), self.on_plan),
        ):
            entities.enter_context(session.declare_queryable(selector, handler))

    def on_state(self, query: zenoh.Query) -> None:
        self.count += 1
        with query:
            for i in matching(str(query.key_expr), self._states):
                doc = self._pub.latest_state[i]
                if doc is not None:
                    query.reply(self._pub.state_keys[i], doc, encoding=JSON)

    def on_forecast(self, query: zenoh.Query) -> None:
        self.count += 1
        try:
            deferred = self._answer_forecast(query)
        except Exception as err:  # a zenoh thread must not die; the asker hears why
            log(f"forecast query: internal error {err!r}", self._out)
            query.reply_err(json.dumps({"error": "internal error"}).encode(), encoding=JSON)
            deferred = False
        if not deferred:
            query.drop()  # type: ignore[no-untyped-call]  # answered: finalize it now

    def _answer_forecast(self, query: zenoh.Query) -> bool:
        """Answer at once, or hand a fresh forecast to the batcher (True)."""
        try:
            horizon, step = _param(query, "horizon_s"), _param(query, "step_s")
            plan: Mapping[str, tuple[Sequence[float], Sequence[float]]] | None = None
            if query.payload is not None and len(query.payload.to_bytes()):
                check_encoding(query.encoding)
                req = decode(query.payload.to_bytes(), WhatIfRequest)
                horizon = horizon or req.horizon_s
                step = step or req.step_s
                plan = {str(s): (p.times_s, p.values) for s, p in req.inputs.items()}
            if horizon is not None or step is not None:  # the core's bounds, named at once
                cfg = self._twin.config
                check_forecast_span(horizon or cfg.horizon_s, step or cfg.forecast_step_s)
        except (ValueError, DecodeError) as err:
            query.reply_err(json.dumps({"error": str(err)}).encode(), encoding=JSON)
            return False
        hits = matching(str(query.key_expr), self._forecasts)
        if horizon is None and step is None and plan is None:
            for i in hits:
                doc = self._pub.latest_forecast[i]
                if doc is not None:
                    query.reply(self._pub.forecast_keys[i], doc, encoding=JSON)
            return False
        ready_hits = [i for i in hits if self._twin.initialized[i]]
        if not ready_hits:
            if hits:
                query.reply_err(b'{"error": "no estimate yet for this boiler"}', encoding=JSON)
            return False
        if not self._whatifs.submit(WhatIf(query, ready_hits, horizon, step, plan)):
            busy = {"error": f"busy: {self._whatifs.capacity} forecasts wait already; ask again"}
            query.reply_err(json.dumps(busy).encode(), encoding=JSON)
            return False
        return True

    def on_alarms(self, query: zenoh.Query) -> None:
        self._guarded(query, "alarms", self._answer_alarms)

    def on_plan(self, query: zenoh.Query) -> None:
        if self._plans is not None:
            plans = self._plans
            hits = matching(str(query.key_expr), plans.index)
            if hits:  # none of ours: another group's (services.twin.groups), or nobody's
                self._guarded(query, "plan", lambda q: plans.answer(q, hits))
                return
        query.drop()  # type: ignore[no-untyped-call]

    def _guarded(self, query: zenoh.Query, what: str, work: Callable[[zenoh.Query], None]) -> None:
        """``work(query)``, then the query finalized; an unexpected error logged and
        answered as an internal error (a zenoh thread must not die; the asker hears why)."""
        self.count += 1
        with query:
            try:
                work(query)
            except Exception as err:
                log(f"{what} query: internal error {err!r}", self._out)
                query.reply_err(json.dumps({"error": "internal error"}).encode(), encoding=JSON)

    def _answer_alarms(self, query: zenoh.Query) -> None:
        """An alarm list without a payload (``all=1``: normal ones too), else an
        AlarmCommand for one boiler, answered with the events it published."""
        twin, boilers = self._twin, self._boilers
        hits = matching(str(query.key_expr), self._alarm_lists)
        if not hits:  # none of ours: another group's (services.twin.groups), or nobody's
            return
        payload = query.payload.to_bytes() if query.payload is not None else b""
        if not payload:
            include = query.parameters.get("all") in ("1", "true")
            for i in hits:
                doc = alarm_list(twin, i, include)
                query.reply(self._keys.alarm_list(boilers[i]), doc, encoding=JSON)
            return
        try:
            check_encoding(query.encoding)
            cmd = decode(payload, AlarmCommand)
            if len(hits) != 1:
                raise ValueError("a command is for one boiler: give its key, not a wildcard")
            with self._lock:
                tr = twin.command(
                    hits[0], cmd.alarm, cmd.action, cmd.user, cmd.comment, cmd.shelve_s
                )
                published = self._alarms([tr])
        except (ValueError, DecodeError) as err:
            field = getattr(err, "field", None)
            body = {"error": str(err), "field": field}
            query.reply_err(json.dumps(body).encode(), encoding=JSON)
            return
        for _, ev in published:  # on the queried key: a reply must match the query
            query.reply(self._keys.alarm_list(boilers[hits[0]]), encode(ev), encoding=JSON)
