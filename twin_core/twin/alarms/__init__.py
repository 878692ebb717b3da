"""Alarms: definitions as data and the ISA-18.2 / IEC 62682 lifecycle, vectorized over boilers.

An alarm definition (``AlarmDef``, data: ``twin_core/data/alarms/{model}.json``) compares one
named *condition value* (a measured level, a diagnostic score, a forecast's time to a
limit; see twin_core.twin.diagnostics) with a set point:

    raw active   = v ≷ set point                        (comparison "<", "<=", ">", ">=")
    stays active = v ≷ set point ∓ deadband             (hysteresis: clears only past the band)
    active       = raw held for on_delay_s; cleared after off_delay_s of raw clear

A NaN value carries no information: the alarm keeps its state and its timers restart.
The debounced condition drives the annunciation state of ISA-18.2:

    normal ──active──▶ unack ──ack──▶ acked ──clear──▶ normal
                         │ clear                       ▲
                         ▼                             │
                      rtn_unack ──ack─────────────────┘      (active again → unack)

and three operator or design modes that take an alarm off the display while its
condition is still tracked: ``shelved`` (by a named user, with an expiry),
``suppressed`` (by design: level alarms while the boiler is secured) and
``out_of_service``. Leaving a mode re-annunciates an alarm whose condition is active
(unack) and returns the others to normal. The published state is the mode if one
applies (out_of_service > shelved > suppressed), else the annunciation state.

First-out: of the alarms of one boiler that activate within ``first_out_window_s`` of
each other (one upset raising several alarms), the first — on a tie, the one of highest
priority, then the first defined — is marked ``first_out`` until it returns to normal.

State in, state out: ``evaluate(table, bank, values, t_s, secured)`` and
``command(table, bank, boiler, tag, action, user, comment, t_s, shelve_s)`` return the new
``AlarmBank`` and the ``Transition``s, which the shell journals and then publishes as
``AlarmEvent`` messages. The per-tick path has no Python loop over boilers or alarms;
transitions are built only where a state changed.

The parts: ``definitions`` (alarm sets, limits, priorities: data), ``lifecycle`` (the
bank of states, the per-tick evaluation, transitions), ``commands`` (operator actions),
``status`` (lists of states, restore from a journal) and ``performance`` (rates,
floods, chattering, stale alarms). Every public name is importable from here.
"""

from __future__ import annotations

from twin_core.twin.alarms.commands import ACTIONS, Action, command
from twin_core.twin.alarms.definitions import (
    DEFAULT_FIRST_OUT_WINDOW_S,
    DEFAULT_MAX_SHELVE_S,
    PRIORITIES,
    AlarmDef,
    AlarmError,
    AlarmSet,
    AlarmTable,
    BoolArray,
    Comparison,
    FloatArray,
    IntArray,
    Kind,
    Priority,
    alarm_table,
    builtin_alarm_set,
    parse_alarm_set,
)
from twin_core.twin.alarms.lifecycle import (
    ACKED,
    ANNUNCIATION,
    MODES,
    NORMAL,
    RTN_UNACK,
    STATES,
    UNACK,
    AlarmBank,
    Operator,
    Transition,
    evaluate,
    initial_bank,
    raw_condition,
)
from twin_core.twin.alarms.performance import (
    CHATTER_COUNT,
    CHATTER_WINDOW_S,
    FLOOD_COUNT,
    FLOOD_WINDOW_S,
    STALE_AFTER_S,
    Flood,
    Performance,
    performance,
)
from twin_core.twin.alarms.status import Restored, Status, restore, statuses

__all__ = [
    "ACKED",
    "ACTIONS",
    "ANNUNCIATION",
    "CHATTER_COUNT",
    "CHATTER_WINDOW_S",
    "DEFAULT_FIRST_OUT_WINDOW_S",
    "DEFAULT_MAX_SHELVE_S",
    "FLOOD_COUNT",
    "FLOOD_WINDOW_S",
    "MODES",
    "NORMAL",
    "PRIORITIES",
    "RTN_UNACK",
    "STALE_AFTER_S",
    "STATES",
    "UNACK",
    "Action",
    "AlarmBank",
    "AlarmDef",
    "AlarmError",
    "AlarmSet",
    "AlarmTable",
    "BoolArray",
    "Comparison",
    "FloatArray",
    "Flood",
    "IntArray",
    "Kind",
    "Operator",
    "Performance",
    "Priority",
    "Restored",
    "Status",
    "Transition",
    "alarm_table",
    "builtin_alarm_set",
    "command",
    "evaluate",
    "initial_bank",
    "parse_alarm_set",
    "performance",
    "raw_condition",
    "restore",
    "statuses",
]
