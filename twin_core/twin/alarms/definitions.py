"""Alarm definitions as data: what each alarm compares, its set point, deadband, delays
and priority (``AlarmDef``, from ``twin_core/data/alarms/{model}.json``), one model's set
of them (``AlarmSet``), and the set laid out over a fleet with per-boiler limits
(``AlarmTable``)."""

from __future__ import annotations

import json
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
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

DEFAULT_MAX_SHELVE_S: Final = 8 * 3600.0
DEFAULT_FIRST_OUT_WINDOW_S: Final = 30.0


class AlarmError(ValueError):
    """A definition or command that cannot be applied; ``field`` names the part at fault."""

    def __init__(self, field: str, message: str) -> None:
        self.field = field
        super().__init__(f"{field}: {message}")


# -- definitions (data) -----------------------------------------------------------------


class _Unknown:
    """Formats as "?" under any format spec (a value that is not known)."""

    def __format__(self, spec: str) -> str:
        return "?"


_UNKNOWN: Final = _Unknown()
_NONE: Final[Mapping[str, float]] = MappingProxyType({})


def _known(x: float | None) -> object:
    return x if x is not None and math.isfinite(x) else _UNKNOWN


class AlarmDef(BaseModel):
    """One alarm: what it compares, its set point and its behaviour, and its message.

    ``message`` may use ``{value}`` and ``{limit}`` (format specs allowed, e.g.
    ``{value:.0f}``): the condition value at the change and the set point; and each name
    of ``evidence``, which maps a placeholder to another condition value shown with it
    (``{"feed": "process.feed_loss_fit_pct"}``: the message says why, with the figures
    the alarm was weighed against).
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
    message_unknown: str | None = Field(
        default=None,
        max_length=500,
        description="the message where the value is not known (a predictive alarm whose "
        "crossing is no longer forecast: not 'expected in ? s'); plain text",
    )
    evidence: dict[str, str] = Field(
        default_factory=dict,
        description="placeholder of the message → the condition value it shows",
    )
    suppress_when_secured: bool = False
    suppressed_by: tuple[str, ...] = Field(
        default=(),
        description="tags of alarms whose active condition suppresses this one by design "
        "(a predicted crossing of a limit says nothing while that limit's alarm is active)",
    )
    max_shelve_s: float = Field(default=DEFAULT_MAX_SHELVE_S, gt=0.0)

    @model_validator(mode="after")
    def _finite(self) -> AlarmDef:
        for name in ("setpoint", "deadband", "on_delay_s", "off_delay_s", "max_shelve_s"):
            if not math.isfinite(getattr(self, name)):
                raise ValueError(f"{name} must be finite")
        for name in self.evidence:
            if not name.isidentifier() or name in ("value", "limit"):
                raise ValueError(f"evidence placeholder {name!r}: not a name, or value/limit")
        try:
            self.message.format(value=0.0, limit=0.0, **dict.fromkeys(self.evidence, 0.0))
        except (KeyError, IndexError, ValueError) as exc:
            names = ", ".join(f"{{{n}}}" for n in ("value", "limit", *self.evidence))
            raise ValueError(f"message template: {exc!r} (use only {names})") from None
        return self

    def text(
        self, value: float | None, limit: float | None, evidence: Mapping[str, float] = _NONE
    ) -> str:
        """The message with the value, limit and evidence filled in ("?" where unknown)."""
        if self.message_unknown is not None and (value is None or not math.isfinite(value)):
            return self.message_unknown
        shown = {n: _known(evidence.get(n)) for n in self.evidence}
        return self.message.format(value=_known(value), limit=_known(limit), **shown)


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
        for d in self.defs:
            for by in d.suppressed_by:
                if by not in tags or by == d.tag:
                    raise AlarmError(f"{d.tag}.suppressed_by", f"no other alarm {by!r} in the set")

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
        """The condition values the set reads, each once, in first-use order: those the
        alarms compare, then those their messages show."""
        shown = (s for d in self.defs for s in d.evidence.values())
        return tuple(dict.fromkeys([*(d.signal for d in self.defs), *shown]))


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
    # (p,) pairs: alarm suppressed_of[k] is suppressed while alarm suppressor[k] is active
    suppressed_of: NDArray[np.intp]
    suppressor: NDArray[np.intp]
    setpoint: FloatArray  # (b, a)
    deadband: FloatArray
    on_delay_s: FloatArray
    off_delay_s: FloatArray
    evidence_column: NDArray[np.intp]  # (e,) the columns the messages show
    evidence: tuple[tuple[tuple[str, int], ...], ...]  # (a,) placeholder, index in those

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
    missing = [s for s in alarms.signals if s not in names]
    if missing:
        raise AlarmError("signal", f"no condition value {missing[0]!r} among {list(names)}")
    defs = alarms.defs
    shown = list(dict.fromkeys(s for d in defs for s in d.evidence.values()))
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
        suppressed_of=np.array(
            [i for i, d in enumerate(defs) for _ in d.suppressed_by], dtype=np.intp
        ),
        suppressor=np.array(
            [alarms.index(by) for d in defs for by in d.suppressed_by], dtype=np.intp
        ),
        setpoint=per["setpoint"],
        deadband=per["deadband"],
        on_delay_s=per["on_delay_s"],
        off_delay_s=per["off_delay_s"],
        evidence_column=np.array([names.index(s) for s in shown], dtype=np.intp),
        evidence=tuple(tuple((k, shown.index(s)) for k, s in d.evidence.items()) for d in defs),
    )
