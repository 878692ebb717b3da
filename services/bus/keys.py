"""Every zenoh key expression of the project, built and parsed in one place.

All keys are rooted at a configurable prefix (default ``fleet``, see contract.md) and
name one boiler as ``{vessel}/{boiler}``. Every key has the same five-part shape::

    {prefix}/{vessel}/{boiler}/{kind}/{name}

| key                                       | kind     | name          |
|-------------------------------------------|----------|---------------|
| ``{prefix}/{v}/{b}/sensor/{signal}``      | sensor   | the signal    |
| ``{prefix}/{v}/{b}/sensor/alive``         | sensor   | ``alive``     |
| ``{prefix}/{v}/{b}/batch/sensor``         | batch    | ``sensor``    |
| ``{prefix}/{v}/{b}/twin/state``           | twin     | ``state``     |
| ``{prefix}/{v}/{b}/twin/forecast``        | twin     | ``forecast``  |
| ``{prefix}/{v}/{b}/twin/alive``           | twin     | ``alive``     |
| ``{prefix}/{v}/{b}/alarm/{alarm}``        | alarm    | the alarm tag |
| ``{prefix}/{v}/{b}/sim/fault``            | sim      | ``fault``     |
| ``{prefix}/{v}/{b}/sim/truth``            | sim      | ``truth``     |
| ``{prefix}/{v}/{b}/plan/demand``          | plan     | ``demand``    |

``sensor/alive`` is a liveliness token, declared by each gateway (the sensors service,
a real one) for every boiler it feeds; liveliness lives apart from publications, so a
subscriber to ``sensor/*`` never receives it, and no signal is named ``alive``.

Names (vessel, boiler, signal, alarm, each chunk of the prefix) are single zenoh chunks:
non-empty, none of ``/ * $ # ?``, no whitespace or control characters, and not starting
with ``@`` (zenoh treats such chunks as verbatim: ``*`` would not match them).
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import StrEnum
from typing import Annotated, NamedTuple

from pydantic import AfterValidator

__all__ = [
    "DEFAULT_PREFIX",
    "BoilerId",
    "KeyExprError",
    "KeyKind",
    "KeySpace",
    "ParsedKey",
    "validate_chunk",
]

DEFAULT_PREFIX = "fleet"

_FORBIDDEN = frozenset("/*$#?")


class KeyExprError(ValueError):
    """A name or key expression that the project's key scheme does not allow.

    ``part`` says which part is at fault ("vessel", "boiler", "signal", "alarm",
    "prefix", "kind", "name" or "key").
    """

    def __init__(self, part: str, value: str, problem: str) -> None:
        self.part = part
        self.value = value
        self.problem = problem
        super().__init__(f"bad {part} {value!r}: {problem}")


class KeyKind(StrEnum):
    """The fourth part of every key: which family of data it carries."""

    SENSOR = "sensor"
    BATCH = "batch"
    TWIN = "twin"
    ALARM = "alarm"
    SIM = "sim"
    PLAN = "plan"


# Families whose last part is a fixed word, and the words each allows.
_FIXED_NAMES: dict[KeyKind, frozenset[str]] = {
    KeyKind.BATCH: frozenset({"sensor"}),
    KeyKind.TWIN: frozenset({"state", "forecast", "alive", "alarms"}),
    KeyKind.SIM: frozenset({"fault", "truth"}),
    KeyKind.PLAN: frozenset({"demand"}),
}
# Families whose last part is a free name, and what that name is called.
_FREE_NAMES: dict[KeyKind, str] = {KeyKind.SENSOR: "signal", KeyKind.ALARM: "alarm"}


def validate_chunk(value: str, part: str) -> str:
    """Return ``value`` if it is a valid single key chunk, else raise KeyExprError.

    ``part`` names the value in the error ("vessel", "signal", ...).
    """
    if not isinstance(value, str):
        raise KeyExprError(part, repr(value), f"must be a string, not {type(value).__name__}")
    if not value:
        raise KeyExprError(part, value, "must not be empty")
    bad = sorted({c for c in value if c in _FORBIDDEN})
    if bad:
        shown = " ".join(bad)
        raise KeyExprError(part, value, f"must not contain {shown} (forbidden: / * $ # ?)")
    if any(c.isspace() for c in value):
        raise KeyExprError(part, value, "must not contain whitespace")
    if not value.isprintable():
        raise KeyExprError(part, value, "must not contain control characters")
    if value.startswith("@"):
        raise KeyExprError(part, value, "must not start with @ (a verbatim chunk in zenoh)")
    return value


def _validate_prefix(prefix: str) -> str:
    if not isinstance(prefix, str) or not prefix:
        raise KeyExprError("prefix", str(prefix), "must be a non-empty string")
    for chunk in prefix.split("/"):
        try:
            validate_chunk(chunk, "prefix")
        except KeyExprError as exc:
            raise KeyExprError("prefix", prefix, f"chunk {chunk!r}: {exc.problem}") from None
    return prefix


def validate_vessel(value: str) -> str:
    return validate_chunk(value, "vessel")


def validate_prefix(prefix: str) -> str:
    """``prefix`` if it is a valid key prefix (one or more chunks), else KeyExprError."""
    return _validate_prefix(prefix)


Vessel = Annotated[str, AfterValidator(validate_vessel)]
"""A vessel name as a pydantic field type (services' settings)."""
Prefix = Annotated[str, AfterValidator(validate_prefix)]
"""A key prefix as a pydantic field type."""


@dataclass(frozen=True, slots=True)
class BoilerId:
    """One boiler of the fleet; ``str()`` gives ``"vessel/boiler"``."""

    vessel: str
    boiler: str

    def __post_init__(self) -> None:
        validate_chunk(self.vessel, "vessel")
        validate_chunk(self.boiler, "boiler")

    def __str__(self) -> str:
        return f"{self.vessel}/{self.boiler}"

    @classmethod
    def parse(cls, text: str) -> BoilerId:
        """Parse ``"vessel/boiler"`` (the form ``str()`` gives)."""
        parts = text.split("/") if isinstance(text, str) else []
        if len(parts) != 2:
            raise KeyExprError("boiler id", str(text), "expected the form vessel/boiler")
        return cls(parts[0], parts[1])


class ParsedKey(NamedTuple):
    """A key taken apart: ``(vessel, boiler, kind, name)``."""

    vessel: str
    boiler: str
    kind: KeyKind
    name: str

    @property
    def boiler_id(self) -> BoilerId:
        return BoilerId(self.vessel, self.boiler)


@dataclass(frozen=True, slots=True)
class KeySpace:
    """Builds and parses every key expression under one prefix.

    >>> keys = KeySpace()
    >>> keys.sensor(BoilerId("aurora", "aux1"), "drum_level")
    'fleet/aurora/aux1/sensor/drum_level'
    """

    prefix: str = DEFAULT_PREFIX

    def __post_init__(self) -> None:
        _validate_prefix(self.prefix)

    # -- keys of one boiler -------------------------------------------------------

    def _key(self, boiler: BoilerId, kind: KeyKind, name: str) -> str:
        if not isinstance(boiler, BoilerId):
            raise TypeError(f"boiler must be a BoilerId, not {type(boiler).__name__}")
        return f"{self.prefix}/{boiler.vessel}/{boiler.boiler}/{kind.value}/{name}"

    def sensor(self, boiler: BoilerId, signal: str) -> str:
        """``{prefix}/{vessel}/{boiler}/sensor/{signal}``: one raw measurement."""
        return self._key(boiler, KeyKind.SENSOR, validate_chunk(signal, "signal"))

    def sensor_alive(self, boiler: BoilerId) -> str:
        """``{prefix}/{vessel}/{boiler}/sensor/alive``: liveliness token of a gateway
        feeding that boiler."""
        return self._key(boiler, KeyKind.SENSOR, "alive")

    def sensor_batch(self, boiler: BoilerId) -> str:
        """``{prefix}/{vessel}/{boiler}/batch/sensor``: several samples in one message."""
        return self._key(boiler, KeyKind.BATCH, "sensor")

    def state(self, boiler: BoilerId) -> str:
        """``{prefix}/{vessel}/{boiler}/twin/state``: the estimated state."""
        return self._key(boiler, KeyKind.TWIN, "state")

    def forecast(self, boiler: BoilerId) -> str:
        """``{prefix}/{vessel}/{boiler}/twin/forecast``: the latest forecast."""
        return self._key(boiler, KeyKind.TWIN, "forecast")

    def alive(self, boiler: BoilerId) -> str:
        """``{prefix}/{vessel}/{boiler}/twin/alive``: liveliness token of the twin."""
        return self._key(boiler, KeyKind.TWIN, "alive")

    def alarm_list(self, boiler: BoilerId) -> str:
        """``{prefix}/{vessel}/{boiler}/twin/alarms``: the twin's alarm list and commands."""
        return self._key(boiler, KeyKind.TWIN, "alarms")

    def alarm_lists(self, boiler: BoilerId | None = None, *, vessel: str | None = None) -> str:
        """The twins' alarm-list queryables: ``fleet/*/*/twin/alarms`` or narrower."""
        return self._selector(KeyKind.TWIN, "alarms", boiler, vessel)

    def alarm(self, boiler: BoilerId, alarm: str) -> str:
        """``{prefix}/{vessel}/{boiler}/alarm/{alarm}``: an alarm's state change."""
        return self._key(boiler, KeyKind.ALARM, validate_chunk(alarm, "alarm"))

    def fault(self, boiler: BoilerId) -> str:
        """``{prefix}/{vessel}/{boiler}/sim/fault``: fault injection into the simulator."""
        return self._key(boiler, KeyKind.SIM, "fault")

    def truth(self, boiler: BoilerId) -> str:
        """``{prefix}/{vessel}/{boiler}/sim/truth``: ground truth of injected faults."""
        return self._key(boiler, KeyKind.SIM, "truth")

    def plan(self, boiler: BoilerId) -> str:
        """``{prefix}/{vessel}/{boiler}/plan/demand``: the voyage plan of the boiler's steam
        demand (put, deleted and queried; the twin keeps the latest)."""
        return self._key(boiler, KeyKind.PLAN, "demand")

    # -- wildcard selectors -------------------------------------------------------

    def _selector(
        self, kind: KeyKind, name: str, boiler: BoilerId | None, vessel: str | None
    ) -> str:
        if boiler is not None and vessel is not None:
            raise ValueError("give either boiler or vessel, not both")
        if boiler is not None:
            where = f"{boiler.vessel}/{boiler.boiler}"
        elif vessel is not None:
            where = f"{validate_chunk(vessel, 'vessel')}/*"
        else:
            where = "*/*"
        return f"{self.prefix}/{where}/{kind.value}/{name}"

    def sensors(
        self,
        boiler: BoilerId | None = None,
        *,
        vessel: str | None = None,
        signal: str | None = None,
    ) -> str:
        """Sensors of the fleet (``fleet/*/*/sensor/*``), of one vessel, or of one boiler;
        ``signal`` narrows to one signal on every boiler selected."""
        name = "*" if signal is None else validate_chunk(signal, "signal")
        return self._selector(KeyKind.SENSOR, name, boiler, vessel)

    def sensor_alives(self, boiler: BoilerId | None = None, *, vessel: str | None = None) -> str:
        """Gateways' liveliness tokens: ``fleet/*/*/sensor/alive`` or narrower."""
        return self._selector(KeyKind.SENSOR, "alive", boiler, vessel)

    def sensor_batches(self, boiler: BoilerId | None = None, *, vessel: str | None = None) -> str:
        """Sensor batches: ``fleet/*/*/batch/sensor`` or narrower."""
        return self._selector(KeyKind.BATCH, "sensor", boiler, vessel)

    def states(self, boiler: BoilerId | None = None, *, vessel: str | None = None) -> str:
        """Twin states: ``fleet/*/*/twin/state`` or narrower."""
        return self._selector(KeyKind.TWIN, "state", boiler, vessel)

    def forecasts(self, boiler: BoilerId | None = None, *, vessel: str | None = None) -> str:
        """Forecasts: ``fleet/*/*/twin/forecast`` or narrower."""
        return self._selector(KeyKind.TWIN, "forecast", boiler, vessel)

    def alives(self, boiler: BoilerId | None = None, *, vessel: str | None = None) -> str:
        """Twin liveliness tokens: ``fleet/*/*/twin/alive`` or narrower."""
        return self._selector(KeyKind.TWIN, "alive", boiler, vessel)

    def alarms(
        self,
        boiler: BoilerId | None = None,
        *,
        vessel: str | None = None,
        alarm: str | None = None,
    ) -> str:
        """Alarm changes: ``fleet/*/*/alarm/*`` or narrower."""
        name = "*" if alarm is None else validate_chunk(alarm, "alarm")
        return self._selector(KeyKind.ALARM, name, boiler, vessel)

    def faults(self, boiler: BoilerId | None = None, *, vessel: str | None = None) -> str:
        """Fault commands: ``fleet/*/*/sim/fault`` or narrower."""
        return self._selector(KeyKind.SIM, "fault", boiler, vessel)

    def truths(self, boiler: BoilerId | None = None, *, vessel: str | None = None) -> str:
        """Fault ground truth: ``fleet/*/*/sim/truth`` or narrower."""
        return self._selector(KeyKind.SIM, "truth", boiler, vessel)

    def plans(self, boiler: BoilerId | None = None, *, vessel: str | None = None) -> str:
        """Voyage plans: ``fleet/*/*/plan/demand`` or narrower."""
        return self._selector(KeyKind.PLAN, "demand", boiler, vessel)

    def of_boiler(self, boiler: BoilerId) -> str:
        """Everything about one boiler: ``fleet/{vessel}/{boiler}/**``."""
        return f"{self.prefix}/{boiler.vessel}/{boiler.boiler}/**"

    def everything(self) -> str:
        """Everything under the prefix: ``fleet/**``."""
        return f"{self.prefix}/**"

    # -- parsing ------------------------------------------------------------------

    def parse(self, key: str) -> ParsedKey:
        """Take a concrete key apart into ``(vessel, boiler, kind, name)``.

        Raises KeyExprError naming the part at fault for anything that is not one of
        the keys this KeySpace builds (wildcards included: a selector is not a key).
        """
        if not isinstance(key, str):
            raise KeyExprError("key", repr(key), f"must be a string, not {type(key).__name__}")
        head = self.prefix + "/"
        if not key.startswith(head):
            raise KeyExprError("key", key, f"does not start with the prefix {head!r}")
        parts = key[len(head) :].split("/")
        if len(parts) != 4:
            raise KeyExprError(
                "key",
                key,
                f"expected {self.prefix}/{{vessel}}/{{boiler}}/{{kind}}/{{name}}, "
                f"got {len(parts)} parts after the prefix instead of 4",
            )
        vessel, boiler, kind_text, name = parts
        validate_chunk(vessel, "vessel")
        validate_chunk(boiler, "boiler")
        try:
            kind = KeyKind(kind_text)
        except ValueError:
            known = ", ".join(k.value for k in KeyKind)
            raise KeyExprError("kind", kind_text, f"not one of {known}") from None
        if kind in _FREE_NAMES:
            validate_chunk(name, _FREE_NAMES[kind])
        elif name not in _FIXED_NAMES[kind]:
            known = ", ".join(sorted(_FIXED_NAMES[kind]))
            raise KeyExprError("name", name, f"not one of {known} for kind {kind.value!r}")
        return ParsedKey(vessel, boiler, kind, name)
