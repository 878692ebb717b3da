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
"""

from __future__ import annotations

import json
import math
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field, replace
from importlib import resources
from types import MappingProxyType
from typing import Final, Literal, get_args

import numpy as np
from numpy.typing import NDArray
from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

FloatArray = NDArray[np.float64]
BoolArray = NDArray[np.bool_]
IntArray = NDArray[np.int8]

Kind = Literal["process", "predictive", "sensor", "diagnostic", "system"]
Comparison = Literal["<", "<=", ">", ">="]
Priority = Literal["low", "medium", "high", "critical"]
PRIORITIES: Final[tuple[str, ...]] = get_args(Priority)
Action = Literal["ack", "shelve", "unshelve", "remove_from_service", "return_to_service"]
ACTIONS: Final[tuple[str, ...]] = get_args(Action)

# annunciation states (the bank's ``state`` codes)
NORMAL, UNACK, ACKED, RTN_UNACK = 0, 1, 2, 3
ANNUNCIATION: Final[tuple[str, ...]] = ("normal", "unack", "acked", "rtn_unack")
MODES: Final[tuple[str, ...]] = ("shelved", "suppressed", "out_of_service")
STATES: Final[tuple[str, ...]] = ANNUNCIATION + MODES
"""Every published state: the schema's AlarmState literal, in the same order."""

DEFAULT_MAX_SHELVE_S: Final = 8 * 3600.0
DEFAULT_FIRST_OUT_WINDOW_S: Final = 30.0


class AlarmError(ValueError):
    """A definition or command that cannot be applied; ``field`` names the part at fault."""

    def __init__(self, field: str, message: str) -> None:
        self.field = field
        super().__init__(f"{field}: {message}")


# -- definitions (data) -----------------------------------------------------------------


class AlarmDef(BaseModel):
    """One alarm: what it compares, its set point and its behaviour, and its message.

    ``message`` may use ``{value}`` and ``{limit}`` (format specs allowed, e.g.
    ``{value:.0f}``): the condition value at the change and the set point.
    """

    model_config = ConfigDict(extra="forbid", frozen=True)

    tag: str = Field(min_length=1, max_length=64, pattern=r"^[A-Za-z0-9_.\-]+$")
    kind: Kind
    signal: str = Field(min_length=1, description="the condition value it compares")
    comparison: Comparison
    setpoint: float
    unit: str = ""
    priority: Priority
    deadband: float = Field(default=0.0, ge=0.0)
    on_delay_s: float = Field(default=0.0, ge=0.0)
    off_delay_s: float = Field(default=0.0, ge=0.0)
    message: str = Field(min_length=1, max_length=500)
    suppress_when_secured: bool = False
    max_shelve_s: float = Field(default=DEFAULT_MAX_SHELVE_S, gt=0.0)

    @model_validator(mode="after")
    def _finite(self) -> AlarmDef:
        for name in ("setpoint", "deadband", "on_delay_s", "off_delay_s", "max_shelve_s"):
            if not math.isfinite(getattr(self, name)):
                raise ValueError(f"{name} must be finite")
        try:
            self.message.format(value=0.0, limit=0.0)
        except (KeyError, IndexError, ValueError) as exc:
            raise ValueError(f"message template: {exc!r} (use only {{value}}, {{limit}})") from None
        return self

    def text(self, value: float | None, limit: float | None) -> str:
        """The message with the value and limit filled in ("?" where unknown)."""
        v: object = value if value is not None and math.isfinite(value) else _UNKNOWN
        lim: object = limit if limit is not None and math.isfinite(limit) else _UNKNOWN
        return self.message.format(value=v, limit=lim)


class _Unknown:
    """Formats as "?" under any format spec (a value that is not known)."""

    def __format__(self, spec: str) -> str:
        return "?"


_UNKNOWN: Final = _Unknown()


class _Expand(BaseModel):
    """A family of definitions, one per item: ``{sig}``/``{tag}`` in text fields."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    for_each: dict[str, str] = Field(min_length=1, description="signal → its short tag")
    setpoints: dict[str, float] = Field(default_factory=dict, description="per-item set point")
    alarm: dict[str, object]


class _File(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)

    model: str
    description: str = ""
    first_out_window_s: float = Field(default=DEFAULT_FIRST_OUT_WINDOW_S, ge=0.0)
    alarms: list[dict[str, object]]
    families: list[_Expand] = Field(default_factory=list)


@dataclass(frozen=True)
class AlarmSet:
    """The alarm definitions of one model, in a fixed order (their index in a bank)."""

    model: str
    defs: tuple[AlarmDef, ...]
    first_out_window_s: float = DEFAULT_FIRST_OUT_WINDOW_S
    description: str = ""

    def __post_init__(self) -> None:
        tags = [d.tag for d in self.defs]
        dup = sorted({t for t in tags if tags.count(t) > 1})
        if dup:
            raise AlarmError("tag", f"defined twice: {dup[0]!r}")
        if not self.defs:
            raise AlarmError("alarms", "an alarm set needs at least one alarm")

    @property
    def tags(self) -> tuple[str, ...]:
        return tuple(d.tag for d in self.defs)

    def index(self, tag: str) -> int:
        try:
            return self.tags.index(tag)
        except ValueError:
            raise AlarmError("alarm", f"no alarm {tag!r}; alarms: {list(self.tags)}") from None

    @property
    def signals(self) -> tuple[str, ...]:
        """The condition values the set reads, each once, in first-use order."""
        return tuple(dict.fromkeys(d.signal for d in self.defs))


def _fill(value: object, sig: str, tag: str) -> object:
    if isinstance(value, str):
        return value.replace("{sig}", sig).replace("{tag}", tag)
    return value


def parse_alarm_set(doc: object, where: str = "alarms") -> AlarmSet:
    """Validate a definitions document (see twin_core/data/alarms/*.json)."""
    try:
        f = _File.model_validate(doc)
        defs: list[AlarmDef] = []
        for i, a in enumerate(f.alarms):
            defs.append(_def(a, f"{where}.alarms.{i}"))
        for i, fam in enumerate(f.families):
            unknown = sorted(set(fam.setpoints) - set(fam.for_each))
            if unknown:
                raise AlarmError(
                    f"{where}.families.{i}.setpoints", f"{unknown[0]!r} not in for_each"
                )
            for sig, short in fam.for_each.items():
                body = {k: _fill(v, sig, short) for k, v in fam.alarm.items()}
                if sig in fam.setpoints:
                    body["setpoint"] = fam.setpoints[sig]
                defs.append(_def(body, f"{where}.families.{i}[{sig}]"))
        return AlarmSet(f.model, tuple(defs), f.first_out_window_s, f.description)
    except ValidationError as exc:
        err = exc.errors()[0]
        loc = ".".join(str(p) for p in err["loc"])
        raise AlarmError(f"{where}.{loc}" if loc else where, err["msg"]) from None


def _def(body: Mapping[str, object], where: str) -> AlarmDef:
    try:
        return AlarmDef.model_validate(body)
    except ValidationError as exc:
        err = exc.errors()[0]
        loc = ".".join(str(p) for p in err["loc"])
        tag = body.get("tag", "?")
        raise AlarmError(f"{where}({tag}).{loc}" if loc else where, err["msg"]) from None


def builtin_alarm_set(model: str) -> AlarmSet:
    """The default definitions of a model (``seed`` or ``bell_astrom``), from package data."""
    path = resources.files("twin_core").joinpath(f"data/alarms/{model}.json")
    if not path.is_file():
        raise AlarmError("model", f"no alarm definitions for model {model!r}")
    return parse_alarm_set(json.loads(path.read_text()), f"alarms[{model}]")


# -- the per-boiler table ---------------------------------------------------------------

_OVERRIDABLE: Final = ("setpoint", "deadband", "on_delay_s", "off_delay_s")


@dataclass(frozen=True)
class AlarmTable:
    """An alarm set laid out over a fleet: per-boiler limits (b, a), each alarm's column
    in the condition values, and the constants of each definition (a,)."""

    alarms: AlarmSet
    signals: tuple[str, ...]  # names of the condition-value columns
    column: NDArray[np.intp]  # (a,) each alarm's column in the values
    sign: FloatArray  # (a,) +1 for a high alarm (> / >=), −1 for a low one
    strict: BoolArray  # (a,) > or <
    priority: NDArray[np.int8]  # (a,) index in PRIORITIES
    suppressible: BoolArray  # (a,) suppressed by design while the boiler is secured
    setpoint: FloatArray  # (b, a)
    deadband: FloatArray
    on_delay_s: FloatArray
    off_delay_s: FloatArray

    @property
    def batch(self) -> int:
        return int(self.setpoint.shape[0])

    @property
    def defs(self) -> tuple[AlarmDef, ...]:
        return self.alarms.defs


def alarm_table(
    alarms: AlarmSet,
    batch: int,
    signals: Sequence[str] | None = None,
    overrides: Mapping[int, Mapping[str, Mapping[str, float]]] | None = None,
) -> AlarmTable:
    """Lay ``alarms`` out for ``batch`` boilers reading condition values named ``signals``
    (default: the set's own signals, in order).

    ``overrides`` changes limits per boiler: ``{boiler: {tag: {"setpoint": 12.5}}}``; any
    of setpoint, deadband, on_delay_s, off_delay_s.
    """
    if batch < 1:
        raise AlarmError("batch", f"need at least one boiler, got {batch}")
    names = tuple(signals) if signals is not None else alarms.signals
    missing = [d.signal for d in alarms.defs if d.signal not in names]
    if missing:
        raise AlarmError("signal", f"no condition value {missing[0]!r} among {list(names)}")
    defs = alarms.defs
    per = {f: np.tile([float(getattr(d, f)) for d in defs], (batch, 1)) for f in _OVERRIDABLE}
    for boiler, by_tag in (overrides or {}).items():
        if not (isinstance(boiler, int) and 0 <= boiler < batch):
            raise AlarmError("overrides", f"no boiler {boiler!r} in a fleet of {batch}")
        for tag, fields in by_tag.items():
            j = alarms.index(tag)
            for f, v in fields.items():
                if f not in _OVERRIDABLE:
                    raise AlarmError(f"overrides.{boiler}.{tag}.{f}", f"not one of {_OVERRIDABLE}")
                v = float(v)
                if not math.isfinite(v) or (f != "setpoint" and v < 0):
                    raise AlarmError(f"overrides.{boiler}.{tag}.{f}", f"bad value {v}")
                per[f][boiler, j] = v
    return AlarmTable(
        alarms=alarms,
        signals=names,
        column=np.array([names.index(d.signal) for d in defs], dtype=np.intp),
        sign=np.array([1.0 if d.comparison in (">", ">=") else -1.0 for d in defs]),
        strict=np.array([d.comparison in ("<", ">") for d in defs]),
        priority=np.array([PRIORITIES.index(d.priority) for d in defs], dtype=np.int8),
        suppressible=np.array([d.suppress_when_secured for d in defs]),
        setpoint=per["setpoint"],
        deadband=per["deadband"],
        on_delay_s=per["on_delay_s"],
        off_delay_s=per["off_delay_s"],
    )


# -- the bank (state) -------------------------------------------------------------------


@dataclass(frozen=True)
class Operator:
    """Who did what to one alarm last: acknowledged, shelved or removed it from service."""

    user: str
    comment: str | None
    t_s: float
    action: str


@dataclass(frozen=True)
class AlarmBank:
    """The state of every alarm of every boiler, (b, a) arrays.

    state: annunciation code (NORMAL, UNACK, ACKED, RTN_UNACK); active: the debounced
    condition; pending_since_s: when the raw condition started to differ from ``active``
    (NaN: it does not); shelved_until_s (NaN: not shelved); out_of_service; suppressed
    (by design, at the last evaluation); since_s: time of the last published change;
    first_out; value: the condition value at the last evaluation; last_active_s: when the
    boiler's latest activation happened (b,), for first-out. ``operators`` holds the last
    operator action per (boiler, alarm).
    """

    state: IntArray
    active: BoolArray
    pending_since_s: FloatArray
    shelved_until_s: FloatArray
    out_of_service: BoolArray
    suppressed: BoolArray
    since_s: FloatArray
    first_out: BoolArray
    value: FloatArray
    last_activation_s: FloatArray
    operators: Mapping[tuple[int, int], Operator] = field(
        default_factory=lambda: MappingProxyType({})
    )

    @property
    def shelved(self) -> BoolArray:
        return ~np.isnan(self.shelved_until_s)

    def published(self) -> NDArray[np.int8]:
        """The published state code (b, a): index into STATES."""
        code = self.state.astype(np.int8)
        code = np.where(self.suppressed, np.int8(STATES.index("suppressed")), code)
        code = np.where(self.shelved, np.int8(STATES.index("shelved")), code)
        return np.where(self.out_of_service, np.int8(STATES.index("out_of_service")), code)


def initial_bank(table: AlarmTable, t_s: float = 0.0) -> AlarmBank:
    """Every alarm normal, in service, nothing pending."""
    shape = (table.batch, len(table.defs))
    f = np.zeros(shape, dtype=bool)
    nan = np.full(shape, np.nan)
    return AlarmBank(
        state=np.zeros(shape, dtype=np.int8),
        active=f,
        pending_since_s=nan,
        shelved_until_s=nan.copy(),
        out_of_service=f.copy(),
        suppressed=f.copy(),
        since_s=np.full(shape, float(t_s)),
        first_out=f.copy(),
        value=nan.copy(),
        last_activation_s=np.full(table.batch, -np.inf),
    )


@dataclass(frozen=True)
class Transition:
    """One published change of one alarm of one boiler; the shell turns it into an
    AlarmEvent (same field names) after journaling it.

    cause: "condition" (the process), "ack", "shelve", "unshelve", "shelve_expired",
    "remove_from_service", "return_to_service", "suppress", "unsuppress".
    """

    boiler: int
    alarm: str
    state: str
    previous: str
    priority: str
    kind: str
    message: str
    t_s: float
    cause: str
    value: float | None = None
    limit: float | None = None
    user: str | None = None
    comment: str | None = None
    first_out: bool = False
    shelved_until_s: float | None = None

    @property
    def is_activation(self) -> bool:
        """A new alarm for the operator: into unack from normal or rtn_unack."""
        return self.state == "unack" and self.previous in ("normal", "rtn_unack", *MODES)


def _opt(x: float) -> float | None:
    return float(x) if math.isfinite(x) else None


def _transitions(
    table: AlarmTable,
    old: AlarmBank,
    new: AlarmBank,
    t_s: float,
    causes: NDArray[np.int8],
    user: str | None = None,
    comment: str | None = None,
) -> list[Transition]:
    before, after = old.published(), new.published()
    changed = np.argwhere((before != after) | (causes == _CAUSES.index("shelve")))
    out: list[Transition] = []
    for i, j in changed:
        d = table.defs[j]
        value, limit = _opt(float(new.value[i, j])), float(table.setpoint[i, j])
        cause = _CAUSES[int(causes[i, j])]
        until = new.shelved_until_s[i, j]
        out.append(
            Transition(
                boiler=int(i),
                alarm=d.tag,
                state=STATES[int(after[i, j])],
                previous=STATES[int(before[i, j])],
                priority=d.priority,
                kind=d.kind,
                message=d.text(value, limit),
                t_s=float(t_s),
                cause=cause,
                value=value,
                limit=limit,
                user=user,
                comment=comment,
                first_out=bool(new.first_out[i, j]),
                shelved_until_s=_opt(float(until)),
            )
        )
    return out


_CAUSES: Final[tuple[str, ...]] = (
    "condition",
    "ack",
    "shelve",
    "unshelve",
    "shelve_expired",
    "remove_from_service",
    "return_to_service",
    "suppress",
    "unsuppress",
)


# -- the per-tick evaluation ------------------------------------------------------------


def raw_condition(table: AlarmTable, values: FloatArray, active: BoolArray) -> BoolArray:
    """The condition with hysteresis (b, a): past the set point, or, for an alarm already
    active, not yet back past set point ∓ deadband. NaN values keep ``active``."""
    v = values[:, table.column]
    # d > 0 means "beyond the set point" in the alarm's direction
    d = table.sign * (v - table.setpoint) + np.where(active, table.deadband, 0.0)
    beyond = np.where(table.strict, d > 0.0, d >= 0.0)
    out: BoolArray = np.where(np.isnan(v), active, beyond)
    return out


def evaluate(
    table: AlarmTable,
    bank: AlarmBank,
    values: FloatArray,
    t_s: float,
    secured: BoolArray | None = None,
) -> tuple[AlarmBank, list[Transition]]:
    """Advance every alarm to sensor time ``t_s`` given the condition values (b, k) in the
    order of ``table.signals`` and whether each boiler is secured (b,)."""
    b, a = bank.state.shape
    if values.shape != (b, len(table.signals)):
        raise AlarmError("values", f"shape {values.shape}, expected {(b, len(table.signals))}")
    t = float(t_s)
    raw = raw_condition(table, values, bank.active)
    # on/off delays: the raw condition must differ from the debounced one for the delay
    differs = raw != bank.active
    pending = np.where(
        differs, np.where(np.isnan(bank.pending_since_s), t, bank.pending_since_s), np.nan
    )
    delay = np.where(raw, table.on_delay_s, table.off_delay_s)
    flip = differs & (t - pending >= delay - 1e-9)
    active = np.where(flip, raw, bank.active)
    pending = np.where(flip, np.nan, pending)
    rose, fell = flip & active, flip & ~active

    # shelving expires
    expired = bank.shelved & (bank.shelved_until_s <= t + 1e-9)
    shelved_until = np.where(expired, np.nan, bank.shelved_until_s)
    sec = np.zeros(b, dtype=bool) if secured is None else np.asarray(secured, dtype=bool)
    suppressed = sec[:, None] & table.suppressible[None, :]
    hidden_before = bank.shelved | bank.out_of_service | bank.suppressed
    hidden = ~np.isnan(shelved_until) | bank.out_of_service | suppressed
    revealed = hidden_before & ~hidden

    # the annunciation state: hidden alarms are held at normal; a revealed one is
    # re-annunciated if its condition is active
    s = bank.state
    s = np.where(rose & (s != ACKED), UNACK, s)
    s = np.where(fell & (s == UNACK), RTN_UNACK, s)
    s = np.where(fell & (s == ACKED), NORMAL, s)
    s = np.where(revealed, np.where(active, UNACK, NORMAL), s)
    s = np.where(hidden, NORMAL, s).astype(np.int8)
    activated = (s == UNACK) & (bank.state != UNACK) & ~hidden

    first_out, last_act = _first_out(table, bank, activated, s, t)
    causes = np.zeros((b, a), dtype=np.int8)
    causes = np.where(expired, _CAUSES.index("shelve_expired"), causes)
    causes = np.where(suppressed & ~bank.suppressed, _CAUSES.index("suppress"), causes)
    causes = np.where(~suppressed & bank.suppressed, _CAUSES.index("unsuppress"), causes)
    new = replace(
        bank,
        state=s,
        active=active,
        pending_since_s=pending,
        shelved_until_s=shelved_until,
        suppressed=suppressed,
        first_out=first_out,
        value=values[:, table.column].astype(np.float64),
        last_activation_s=last_act,
    )
    changed = new.published() != bank.published()
    new = replace(new, since_s=np.where(changed, t, bank.since_s))
    return new, _transitions(table, bank, new, t, causes.astype(np.int8))


def _first_out(
    table: AlarmTable, bank: AlarmBank, activated: BoolArray, state: NDArray[np.int8], t: float
) -> tuple[BoolArray, FloatArray]:
    """First-out flags after this tick's activations, and each boiler's last activation."""
    window = table.alarms.first_out_window_s
    any_act = activated.any(axis=1)
    opens = any_act & (t - bank.last_activation_s > window)
    # on a tie, the highest priority, then the first defined
    score = np.where(
        activated,
        table.priority[None, :].astype(np.int64) * 10_000 - np.arange(activated.shape[1]),
        -(10**9),
    )
    first = np.zeros_like(activated)
    rows = np.nonzero(opens)[0]
    first[rows, np.argmax(score[rows], axis=1)] = True
    keep = bank.first_out & (state != NORMAL)
    last = np.where(any_act, t, bank.last_activation_s)
    return keep | first, last


# -- operator commands ------------------------------------------------------------------


def command(
    table: AlarmTable,
    bank: AlarmBank,
    boiler: int,
    tag: str,
    action: str,
    user: str,
    t_s: float,
    comment: str | None = None,
    shelve_s: float | None = None,
) -> tuple[AlarmBank, Transition]:
    """Apply one operator action to one alarm; AlarmError naming the field otherwise.

    ack: unack → acked, rtn_unack → normal. shelve (comment and 0 < shelve_s ≤ the
    alarm's max_shelve_s required; re-shelving extends): any state in service → shelved.
    unshelve: shelved → its condition's state. remove_from_service (comment required):
    → out_of_service. return_to_service: out_of_service → its condition's state.
    """
    if action not in ACTIONS:
        raise AlarmError("action", f"unknown action {action!r}; actions: {list(ACTIONS)}")
    if not (isinstance(boiler, int) and 0 <= boiler < bank.state.shape[0]):
        raise AlarmError("boiler", f"no boiler {boiler!r} in a fleet of {bank.state.shape[0]}")
    if not isinstance(user, str) or not user.strip():
        raise AlarmError("user", "an operator action needs a named user")
    if not math.isfinite(t_s):
        raise AlarmError("t_s", f"must be finite, got {t_s}")
    j = table.alarms.index(tag)
    d = table.defs[j]
    i = boiler
    oos, shelved = bool(bank.out_of_service[i, j]), bool(bank.shelved[i, j])
    st = int(bank.state[i, j])
    state = bank.state.copy()
    until = bank.shelved_until_s.copy()
    out_of_service = bank.out_of_service.copy()
    first_out = bank.first_out.copy()
    now = STATES[int(bank.published()[i, j])]

    def refuse(why: str) -> AlarmError:
        return AlarmError("action", f"{action} {tag} of boiler {boiler}: {why} (it is {now})")

    if action == "ack":
        if oos or shelved or bank.suppressed[i, j] or st not in (UNACK, RTN_UNACK):
            raise refuse("nothing to acknowledge")
        state[i, j] = ACKED if st == UNACK else NORMAL
        if st == RTN_UNACK:
            first_out[i, j] = False
    elif action == "shelve":
        if oos:
            raise refuse("an alarm out of service cannot be shelved")
        if not comment or not comment.strip():
            raise AlarmError("comment", "shelving needs a reason")
        if shelve_s is None or not (math.isfinite(shelve_s) and 0 < shelve_s <= d.max_shelve_s):
            raise AlarmError("shelve_s", f"must be in (0, {d.max_shelve_s:g}] s, got {shelve_s}")
        until[i, j] = float(t_s) + float(shelve_s)
        state[i, j] = NORMAL
    elif action == "unshelve":
        if not shelved:
            raise refuse("not shelved")
        until[i, j] = np.nan
        if not oos and not bank.suppressed[i, j]:
            state[i, j] = UNACK if bank.active[i, j] else NORMAL
    elif action == "remove_from_service":
        if oos:
            raise refuse("already out of service")
        if not comment or not comment.strip():
            raise AlarmError("comment", "removing an alarm from service needs a reason")
        out_of_service[i, j] = True
        until[i, j] = np.nan
        state[i, j] = NORMAL
    else:  # return_to_service
        if not oos:
            raise refuse("not out of service")
        out_of_service[i, j] = False
        if not bank.suppressed[i, j]:
            state[i, j] = UNACK if bank.active[i, j] else NORMAL
    if state[i, j] == NORMAL:
        first_out[i, j] = False
    ops = dict(bank.operators)
    ops[(i, j)] = Operator(user.strip(), comment, float(t_s), action)
    new = replace(
        bank,
        state=state,
        shelved_until_s=until,
        out_of_service=out_of_service,
        first_out=first_out,
        operators=MappingProxyType(ops),
    )
    changed = new.published()[i, j] != bank.published()[i, j]
    if changed:
        since = bank.since_s.copy()
        since[i, j] = float(t_s)
        new = replace(new, since_s=since)
    causes = np.zeros(bank.state.shape, dtype=np.int8)
    causes[i, j] = _CAUSES.index(action)
    trs = _transitions(table, bank, new, t_s, causes, user.strip(), comment)
    mine = [tr for tr in trs if tr.boiler == i and tr.alarm == tag]
    # every action changes the published state, but for re-shelving, which extends it
    # (and is reported: the shelve cause is always a transition)
    assert mine, "an operator action always yields a transition"
    return new, mine[0]


# -- status and restore -----------------------------------------------------------------


@dataclass(frozen=True)
class Status:
    """One alarm's current lifecycle state, for lists (AlarmStatus on the bus)."""

    boiler: int
    alarm: str
    state: str
    priority: str
    kind: str
    message: str
    since_s: float
    active: bool
    first_out: bool
    value: float | None
    limit: float
    shelved_until_s: float | None
    acked_by: str | None
    comment: str | None


def statuses(
    table: AlarmTable, bank: AlarmBank, boiler: int, include_normal: bool = False
) -> list[Status]:
    """Every alarm of one boiler not in normal (or all of them), highest priority first."""
    pub = bank.published()[boiler]
    out: list[Status] = []
    for j, d in enumerate(table.defs):
        if pub[j] == NORMAL and not include_normal:
            continue
        op = bank.operators.get((boiler, j))
        value = _opt(float(bank.value[boiler, j]))
        limit = float(table.setpoint[boiler, j])
        out.append(
            Status(
                boiler=boiler,
                alarm=d.tag,
                state=STATES[int(pub[j])],
                priority=d.priority,
                kind=d.kind,
                message=d.text(value, limit),
                since_s=float(bank.since_s[boiler, j]),
                active=bool(bank.active[boiler, j]),
                first_out=bool(bank.first_out[boiler, j]),
                value=value,
                limit=limit,
                shelved_until_s=_opt(float(bank.shelved_until_s[boiler, j])),
                acked_by=op.user if op is not None and op.action == "ack" else None,
                comment=op.comment if op is not None else None,
            )
        )
    out.sort(key=lambda s: (-PRIORITIES.index(s.priority), s.since_s))
    return out


@dataclass(frozen=True)
class Restored:
    """One alarm's last known state, as a journal holds it, for ``restore``."""

    boiler: int
    alarm: str
    state: str
    since_s: float
    first_out: bool = False
    shelved_until_s: float | None = None
    user: str | None = None
    comment: str | None = None
    action: str | None = None


def restore(table: AlarmTable, rows: Iterable[Restored], t_s: float = 0.0) -> AlarmBank:
    """A bank with the states of ``rows`` (the last transition of each alarm), the others
    normal. An alarm restored active (unack, acked) keeps its condition active, so it
    clears through its deadband and off-delay like any other; a shelved one keeps its
    expiry; a suppressed one is re-derived at the next evaluation."""
    bank = initial_bank(table, t_s)
    state, active = bank.state.copy(), bank.active.copy()
    until, oos = bank.shelved_until_s.copy(), bank.out_of_service.copy()
    since, first = bank.since_s.copy(), bank.first_out.copy()
    suppressed = bank.suppressed.copy()
    ops: dict[tuple[int, int], Operator] = {}
    tags = {tag: j for j, tag in enumerate(table.alarms.tags)}
    for r in rows:
        if r.alarm not in tags or not 0 <= r.boiler < table.batch:
            continue  # an alarm no longer defined, or a boiler no longer served
        if r.state not in STATES:
            raise AlarmError("state", f"unknown state {r.state!r} of {r.alarm}")
        i, j = r.boiler, tags[r.alarm]
        since[i, j] = r.since_s
        first[i, j] = r.first_out
        if r.state in ANNUNCIATION:
            state[i, j] = ANNUNCIATION.index(r.state)
            active[i, j] = r.state in ("unack", "acked")
        elif r.state == "shelved":
            until[i, j] = r.shelved_until_s if r.shelved_until_s is not None else t_s
        elif r.state == "out_of_service":
            oos[i, j] = True
        else:
            suppressed[i, j] = True
        if r.user is not None:
            ops[(i, j)] = Operator(r.user, r.comment, r.since_s, r.action or "")
    return replace(
        bank,
        state=state,
        active=active,
        shelved_until_s=until,
        out_of_service=oos,
        since_s=since,
        first_out=first,
        suppressed=suppressed,
        operators=MappingProxyType(ops),
    )


# -- alarm performance (ISA-18.2 / EEMUA 191 figures) ------------------------------------

FLOOD_COUNT: Final = 10
"""A flood is more than this many activations within FLOOD_WINDOW_S."""
FLOOD_WINDOW_S: Final = 600.0
CHATTER_COUNT: Final = 3
"""An alarm chatters when it activates this many times or more within CHATTER_WINDOW_S."""
CHATTER_WINDOW_S: Final = 60.0
STALE_AFTER_S: Final = 24 * 3600.0
"""An alarm active for longer than this is stale."""


@dataclass(frozen=True)
class Flood:
    """A period in which every 10-minute window starting at an activation held a flood."""

    start_s: float
    end_s: float
    activations: int


@dataclass(frozen=True)
class Performance:
    """Alarm-system figures over [start_s, end_s] for the activations given.

    rate_per_10min: mean activations per 10 minutes; peak_per_10min: the most within
    any 10-minute window (starting at an activation); floods: the periods above the
    flood count; chattering: (source, most activations in any minute) of each alarm at
    or above the chatter count; stale: (source, active since) of alarms active longer
    than stale_after_s at end_s; most_frequent: (source, count, share) by count.
    """

    start_s: float
    end_s: float
    activations: int
    rate_per_10min: float
    peak_per_10min: int
    floods: tuple[Flood, ...]
    time_in_flood_s: float
    chattering: tuple[tuple[str, int], ...]
    stale: tuple[tuple[str, float], ...]
    most_frequent: tuple[tuple[str, int, float], ...]


def _window_counts(t: FloatArray, window_s: float) -> NDArray[np.intp]:
    """For sorted times t, how many fall in [t_i, t_i + window) for each i."""
    out: NDArray[np.intp] = np.searchsorted(t, t + window_s, side="left") - np.arange(t.size)
    return out


def performance(
    t_s: Sequence[float] | FloatArray,
    sources: Sequence[str],
    start_s: float,
    end_s: float,
    active_since: Iterable[tuple[str, float]] = (),
    *,
    flood_count: int = FLOOD_COUNT,
    flood_window_s: float = FLOOD_WINDOW_S,
    chatter_count: int = CHATTER_COUNT,
    chatter_window_s: float = CHATTER_WINDOW_S,
    stale_after_s: float = STALE_AFTER_S,
    top: int = 10,
) -> Performance:
    """The figures for activations at times ``t_s`` of alarms ``sources`` (a tag, or any
    name that tells alarms apart, e.g. "vessel/boiler/TAG"), and the alarms currently
    active with the time they became active (for stale alarms)."""
    if not (math.isfinite(start_s) and math.isfinite(end_s) and end_s >= start_s):
        raise AlarmError("window", f"need start_s <= end_s, got {start_s}, {end_s}")
    t = np.asarray(t_s, dtype=np.float64)
    if t.shape != (len(sources),):
        raise AlarmError("sources", f"{len(sources)} sources for {t.size} activation times")
    inside = (t >= start_s) & (t <= end_s)
    order = np.argsort(t[inside], kind="stable")
    t = t[inside][order]
    src = [s for s, k in zip(sources, inside, strict=True) if k]
    src = [src[k] for k in order]
    n = int(t.size)
    span = max(end_s - start_s, 1e-9)
    counts = _window_counts(t, flood_window_s) if n else np.zeros(0, dtype=np.intp)
    peak = int(counts.max()) if n else 0
    floods: list[Flood] = []
    flooded_s = 0.0
    for i in np.nonzero(counts > flood_count)[0]:
        lo, hi = float(t[i]), float(t[i + counts[i] - 1])
        if floods and lo <= floods[-1].end_s:
            lo = floods[-1].start_s
            floods.pop()
        k = int(np.searchsorted(t, hi, side="right") - np.searchsorted(t, lo, side="left"))
        floods.append(Flood(lo, hi, k))
    flooded_s = sum(f.end_s - f.start_s for f in floods)
    by: dict[str, list[float]] = {}
    for s, ti in zip(src, t, strict=True):
        by.setdefault(s, []).append(float(ti))
    chattering = []
    for s, times in by.items():
        c = int(_window_counts(np.asarray(times), chatter_window_s).max())
        if c >= chatter_count:
            chattering.append((s, c))
    chattering.sort(key=lambda x: (-x[1], x[0]))
    stale = sorted(
        ((s, float(since)) for s, since in active_since if end_s - since >= stale_after_s),
        key=lambda x: x[1],
    )
    freq = sorted(((s, len(v)) for s, v in by.items()), key=lambda x: (-x[1], x[0]))[:top]
    return Performance(
        start_s=float(start_s),
        end_s=float(end_s),
        activations=n,
        rate_per_10min=n * 600.0 / span,
        peak_per_10min=peak
        if flood_window_s == 600.0
        else int(_window_counts(t, 600.0).max())
        if n
        else 0,
        floods=tuple(floods),
        time_in_flood_s=float(flooded_s),
        chattering=tuple(chattering),
        stale=tuple(stale),
        most_frequent=tuple((s, c, c / n) for s, c in freq),
    )
