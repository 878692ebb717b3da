"""The fault kinds: their names, targets and magnitudes (data), checked in one place.

This is the one list of fault kinds of the project: twin_core.plant.faults applies them,
twin_core.model.scenario validates scenario faults with it and the bus schema
(services/bus/schemas.py) takes ``FaultKind`` from here. What each kind does is in
twin_core.plant.faults and ``DESCRIPTIONS``.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Final, Literal, get_args

FaultKind = Literal[
    # sensor faults: the target is a signal
    "bias",
    "drift",
    "gain",
    "noise",
    "stuck",
    "spike",
    "dropout",
    "nan",
    # process faults: the target is an actuator (fuel, feed, steam)
    "actuator_stuck",
    "actuator_bias",
    "steam_leak",
    "leak",
    "feed_pump",
    "flame_failure",
    "fuel_loss",
    "fouling",
]
FAULT_KINDS: Final[tuple[str, ...]] = get_args(FaultKind)
SENSOR_FAULT_KINDS: Final[frozenset[str]] = frozenset(FAULT_KINDS[:8])
PROCESS_FAULT_KINDS: Final[frozenset[str]] = frozenset(FAULT_KINDS[8:])
ACTUATOR_FAULT_KINDS: Final[frozenset[str]] = frozenset({"actuator_stuck", "actuator_bias"})

ACTUATORS: Final[tuple[str, ...]] = ("fuel", "feed", "steam")
"""Targets of process faults; each is a valve and the model input it sets."""

FIXED_TARGET: Final[Mapping[str, str]] = {
    "steam_leak": "steam",
    "feed_pump": "feed",
    "flame_failure": "fuel",
    "fuel_loss": "fuel",
    "fouling": "fuel",
}
"""Process faults that act on one actuator only; their target may be left out."""

NO_MAGNITUDE: Final[frozenset[str]] = frozenset({"stuck", "dropout", "nan", "actuator_stuck"})
"""Kinds whose magnitude is unused."""

FRACTION_KINDS: Final[frozenset[str]] = frozenset({"feed_pump", "flame_failure", "fuel_loss"})
NON_NEGATIVE_KINDS: Final[frozenset[str]] = frozenset({"noise", "steam_leak", "leak", "fouling"})

DESCRIPTIONS: Final[Mapping[str, str]] = {
    "bias": "measured = true + magnitude [signal unit]",
    "drift": "measured = true + magnitude·(t − start_s) [signal unit per s]",
    "gain": "measured = true · magnitude",
    "noise": "extra noise N(0, magnitude²) [signal unit]",
    "stuck": "held at the last value before the onset",
    "spike": "outliers of +magnitude: the first sample, then 5 % of samples [signal unit]",
    "dropout": "no samples",
    "nan": "the value is NaN",
    "actuator_stuck": "the valve held at its position at the onset",
    "actuator_bias": "valve position = commanded + magnitude [fraction of travel]",
    "steam_leak": "extra steam draw of magnitude [fraction of the steam input]",
    "leak": "flow lost through the target: extra steam draw, or less feed or fuel",
    "feed_pump": "feed flow × (1 − magnitude), magnitude in [0, 1]",
    "flame_failure": "fuel effect × (1 − magnitude), magnitude in [0, 1]; 1 is a flame-out",
    "fuel_loss": "fuel effect × (1 − magnitude), magnitude in [0, 1]",
    "fouling": "fuel effect × (1 − magnitude·hours since onset), at least 0",
}


class FaultError(ValueError):
    """A fault definition that cannot be applied; ``field`` names the part at fault."""

    def __init__(self, field: str, message: str) -> None:
        self.field = field
        super().__init__(f"{field}: {message}")


def canonical_target(kind: str, target: str | None, signals: Sequence[str]) -> str:
    """The target a fault of ``kind`` acts on; FaultError naming the field otherwise.

    A sensor fault needs a signal of ``signals``; a process fault an actuator (fuel,
    feed, steam), which the kinds of FIXED_TARGET supply when it is left out.
    """
    if kind not in FAULT_KINDS:
        raise FaultError("kind", f"unknown fault kind {kind!r}; kinds: {list(FAULT_KINDS)}")
    if kind in SENSOR_FAULT_KINDS:
        if target is None or target not in signals:
            raise FaultError(
                "target",
                f"{kind} needs a signal as target, got {target!r}; signals: {list(signals)}",
            )
        return target
    fixed = FIXED_TARGET.get(kind)
    if fixed is not None:
        if target not in (None, "", fixed):
            raise FaultError("target", f"{kind} acts on {fixed}, not {target!r}")
        return fixed
    if target is None or target not in ACTUATORS:
        raise FaultError(
            "target",
            f"{kind} needs an actuator as target, got {target!r}; one of {list(ACTUATORS)}",
        )
    return target


def check_magnitude(kind: str, magnitude: float) -> float:
    """The magnitude if it suits the kind; FaultError naming ``magnitude`` otherwise."""
    if isinstance(magnitude, bool) or not isinstance(magnitude, int | float):
        raise FaultError("magnitude", f"must be a number, got {magnitude!r}")
    if not math.isfinite(magnitude):
        raise FaultError("magnitude", f"must be finite, got {magnitude}")
    if kind in FRACTION_KINDS and not 0.0 <= magnitude <= 1.0:
        raise FaultError("magnitude", f"{kind} takes a fraction in [0, 1], got {magnitude}")
    if kind in NON_NEGATIVE_KINDS and magnitude < 0.0:
        raise FaultError("magnitude", f"{kind} takes a magnitude >= 0, got {magnitude}")
    return float(magnitude)
