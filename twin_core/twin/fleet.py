"""The twin of a fleet as an object: ``FleetTwin`` holds one ``TwinState`` and advances it
with the pure functions of twin_core.twin.step, which says what each one does.

    offer(sample)            twin_core.twin.stream: time order, duplicates, lateness, gaps
    advance()                released samples → rounds of the Kalman filter, then each
                             round's diagnostics and alarms (or, deferred,
                             diagnose_pending() after the states are published)
    forecast(...)            twin_core.twin.forecast from the current estimates

tests/test_twin_step.py holds it to the functions, state for state.

No clock and no I/O: time is the samples' own, as everywhere in the core.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import fields
from typing import Any

import numpy as np

from twin_core.model.terms import FloatArray
from twin_core.twin import alarms as al
from twin_core.twin import diagnostics as dg
from twin_core.twin import estimation as est
from twin_core.twin import step as ts
from twin_core.twin.estimation import FilterState
from twin_core.twin.forecast import Forecast
from twin_core.twin.resume import Learned, Restart
from twin_core.twin.step import (
    STATUS,
    Counters,
    LimitSpec,
    Plan,
    TwinConfig,
    TwinParams,
    TwinState,
    Update,
    default_limits,
)
from twin_core.twin.stream import CODES, StreamAligner, Verdict

__all__ = [
    "STATUS",
    "Counters",
    "FleetTwin",
    "LimitSpec",
    "Plan",
    "TwinConfig",
    "TwinParams",
    "TwinState",
    "Update",
    "default_limits",
]


class FleetTwin:
    """The estimate of every boiler of a fleet, advanced by its samples.

    The state is kept field by field, and each method stores only the fields its pure
    function changed: a service that offers samples on one thread while an alarm command
    or a forecast's crossings come on another loses neither (as when each lived in an
    attribute of its own). Calls that change the same field must not overlap.
    """

    def __init__(self, n_boilers: int, config: TwinConfig | None = None) -> None:
        self.params: TwinParams = ts.twin_params(n_boilers, config)
        p = self.params
        self.config, self.n, self.model, self.rating = p.config, p.n, p.model, p.rating
        self.sensor_std, self.fp, self.dp, self.table = p.sensor_std, p.fp, p.dp, p.table
        self.limits, self.alarms_on = p.limits, p.config.alarms
        first = ts.initial_state(p)
        self._fields: dict[str, Any] = {f.name: getattr(first, f.name) for f in fields(first)}

    @property
    def value(self) -> TwinState:
        """The whole state, as the pure functions take it."""
        return TwinState(**self._fields)

    def _keep(self, old: TwinState, new: TwinState) -> None:
        """Store the fields of ``new`` that are not those of ``old``."""
        for name in ts.FIELDS:
            v = getattr(new, name)
            if v is not getattr(old, name):
                self._fields[name] = v

    # -- the state, field by field (as the services and tests read it) -------------------

    @property
    def state(self) -> FilterState:
        """The filter's state (the estimate of every boiler at its own time)."""
        return self._fields["filter"]

    @property
    def aligner(self) -> StreamAligner:
        return self._fields["aligner"]

    @property
    def initialized(self) -> np.ndarray:
        return self._fields["initialized"]

    @property
    def forecastable(self) -> np.ndarray:
        """(b,) started and every valve heard (twin_core.twin.step.forecastable)."""
        return ts.forecastable(self.value)

    @property
    def since_s(self) -> FloatArray:
        return self._fields["since_s"]

    @property
    def ds(self) -> dg.DiagnosticState:
        return self._fields["diagnostics"]

    @property
    def bank(self) -> al.AlarmBank:
        return self._fields["bank"]

    @property
    def exclude(self) -> np.ndarray:
        return self._fields["exclude"]

    @property
    def crossing_abs(self) -> FloatArray:
        return self._fields["crossing_abs"]

    @property
    def counters(self) -> Counters:
        return self._fields["counters"]

    # -- samples in ------------------------------------------------------------------------

    def offer(self, boiler: int, signal: int, t_s: float, seq: int, value: float) -> Verdict:
        """Take one arriving sample (value NaN: received but unusable)."""
        code = self.offer_many(
            np.array([boiler]),
            np.array([signal]),
            np.array([t_s]),
            np.array([seq]),
            np.array([value]),
        )
        return CODES[int(code[0])]

    def offer_many(
        self,
        boiler: np.ndarray,
        signal: np.ndarray,
        t_s: FloatArray,
        seq: np.ndarray,
        value: FloatArray,
        source: np.ndarray | None = None,
        epoch: np.ndarray | None = None,
    ) -> np.ndarray:
        """Take arriving samples as arrays, in arrival order; verdict codes (stream.CODES).
        ``source`` (codes of ``aligner.source_code``) and ``epoch``: the gateway's."""
        old = self.value
        samples = ts.Samples(boiler, signal, t_s, seq, value, source, epoch)
        new, codes = ts.offer(old, samples, self.params)
        self._keep(old, new)
        return codes

    def advance(self, *, defer_diagnostics: bool = False) -> Update:
        """Apply every sample the lateness window releases (``step.advance``)."""
        old = self.value
        new, update = ts.advance(old, self.params, defer_diagnostics=defer_diagnostics)
        self._keep(old, new)
        return update

    def diagnose_pending(self) -> tuple[al.Transition, ...]:
        """The diagnostics and alarms of a round that ``advance`` deferred, if any."""
        old = self.value
        new, transitions = ts.diagnose_pending(old, self.params)
        self._keep(old, new)
        return transitions

    # -- alarms ----------------------------------------------------------------------------

    def command(
        self,
        boiler: int,
        alarm: str,
        action: str,
        user: str,
        comment: str | None = None,
        shelve_s: float | None = None,
    ) -> al.Transition:
        """An operator's action on one alarm at the boiler's time; AlarmError if refused."""
        old = self.value
        new, tr = ts.command(old, self.params, boiler, alarm, action, user, comment, shelve_s)
        self._keep(old, new)
        return tr

    def restore(self, rows: Sequence[al.Restored]) -> None:
        """Alarm states from a journal (the last transition of each alarm)."""
        old = self.value
        self._keep(old, ts.restore(old, self.params, rows))

    def learned(self) -> Learned:
        """What the twin has learned of each boiler, for a snapshot (``ts.learned_of``)."""
        return ts.learned_of(self.value)

    def arm(self, learned: Learned | None, max_gap_s: float, warmup_s: float) -> None:
        """A restarted twin: resume each boiler from ``learned`` at its first samples
        where it fits, else start it afresh with a warm-up (twin_core.twin.resume)."""
        old = self.value
        self._keep(old, ts.arm(old, learned, max_gap_s, warmup_s))

    @property
    def restart(self) -> Restart:
        """How each boiler started after a restart (twin_core.twin.resume.Restart)."""
        return self._fields["restart"]

    def watch(
        self, silent_s: FloatArray, journal_fault: bool, t_s: float
    ) -> tuple[al.Transition, ...]:
        """The system alarms on what the shell sees in wall-clock time (ts.watch)."""
        old = self.value
        new, trs = ts.watch(old, self.params, silent_s, journal_fault, t_s)
        self._keep(old, new)
        return tuple(trs)

    def comm_lost(self) -> np.ndarray:
        """(b,) the boilers whose feed is lost (their COMM_LOSS alarm is active)."""
        return ts.comm_lost(self.value, self.params)

    def set_crossings(self, fc: Forecast, boilers: np.ndarray) -> None:
        """Take a forecast's limit crossings for the predictive alarms."""
        old = self.value
        self._keep(old, ts.set_crossings(old, self.params, fc, boilers))

    # -- what the twin knows -------------------------------------------------------------

    def status(self) -> list[str]:
        """Each boiler's status, from its samples' ages and how long it has been watched."""
        return self.quality()[0]

    def ages(self) -> FloatArray:
        """Sensor-time age (b, signals) of each signal's last applied sample."""
        return self.quality()[1]

    def quality(self) -> tuple[list[str], FloatArray]:
        """``status()`` and ``ages()`` from one look at the samples' ages."""
        return ts.quality(self.value, self.params)

    def estimate(self, rows: np.ndarray | None = None) -> est.Estimate:
        """The estimate of every boiler, or of the boilers ``rows`` (in that order)."""
        return ts.estimate(self.value, self.params, rows)

    def engineering(
        self, e: est.Estimate, rows: np.ndarray | None = None
    ) -> dict[str, tuple[FloatArray, FloatArray]]:
        """Drum pressure, level and steam flow (mean, std) in engineering units (b,), of
        an estimate of every boiler or of the boilers ``rows``."""
        return ts.engineering(self.params, e, rows)

    def forecast(
        self,
        boilers: Sequence[int] | np.ndarray | None = None,
        *,
        horizon_s: float | None = None,
        step_s: float | None = None,
        plan: Plan | None = None,
        plans: Sequence[Plan] | None = None,
    ) -> Forecast:
        """Forecast the given boilers (default all) from their current estimates
        (``step.forecast``: plan, plans)."""
        return ts.forecast(
            self.value,
            self.params,
            boilers,
            horizon_s=horizon_s,
            step_s=step_s,
            plan=plan,
            plans=plans,
        )
