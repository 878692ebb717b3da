"""Faults and the alarms that name them, explained through the model's causal structure.

A **cause** is where a fault enters the model: a process fault at the model input its
actuator sets (a steam leak draws more steam: ``mu_p`` up; a feed-pump failure passes
less feed: ``mu_v`` down), a sensor fault at the reading of the variable its signal
measures (``level_a`` reads ``phi_y``). The same cause is read off a fault truth (kind
and target, ``fault_cause``) and off a diagnosing alarm (the condition value it
compares, ``alarm_cause``, by the table ``CONDITION_CAUSES``), so an alarm **names** a
fault when their causes are the same: same entry, same kind, same direction.

The **causal chain** of a cause follows the links of the model's causal structure
(``twin_core.model.structure.derive`` with the governors closed; nothing typed in):
from a process fault's input, the shortest path to each state and output, each node carrying the
direction the fault moves it (the product of the link signs); then, from each state a
governor regulates, the governor's link to the input it moves in answer. From a
sensor fault's misread variable: the governors that regulate that variable and what
their answer moves. Parameters and input rates are not causes of a fault's effect and
are left out of the paths.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from itertools import pairwise
from typing import Final, Literal

import networkx as nx

from twin_core.model.fault_kinds import FIXED_TARGET, SENSOR_FAULT_KINDS
from twin_core.model.rating import SIGNALS, VARIABLE
from twin_core.model.structure import Structure
from twin_core.twin.alarms.definitions import AlarmDef

Where = Literal["process", "sensor"]

_LOSS: Final = -1
_GAIN: Final = +1
_HELD: Final = 0

PROCESS_DIRECTION: Final[Mapping[str, int]] = {
    "steam_leak": _GAIN,  # extra steam draw
    "feed_pump": _LOSS,
    "flame_failure": _LOSS,
    "fuel_loss": _LOSS,
    "fouling": _LOSS,
    "actuator_stuck": _HELD,
}
"""How each process fault moves its input (``leak``: more steam, less feed or fuel;
``actuator_bias``: the sign of its magnitude)."""

CONDITION_CAUSES: Final[Mapping[str, tuple[str, int]]] = {
    "process.leak_pct": ("steam", _GAIN),
    "process.feed_loss_pct": ("feed", _LOSS),
    "process.fuel_loss_pct": ("fuel", _LOSS),
    "process.fouling_pct_h": ("fuel", _LOSS),
    "fuel_valve.motion": ("fuel", _HELD),
    "feed_valve.motion": ("feed", _HELD),
}
"""The process diagnoses: condition value → (actuator, direction) it blames. A sensor
alarm's condition ``{signal}.{check}`` blames that signal; every other condition
(limits, forecasts, governor saturation, the pair's unblamed disagreement, the feed)
names a consequence or the system, no cause."""


@dataclass(frozen=True)
class Cause:
    """Where a fault enters the model: ``where`` process (``name`` an actuator, ``node``
    its model input, ``direction`` +1 / −1 / 0 held) or sensor (``name`` a signal,
    ``node`` the variable it reads, direction 0)."""

    where: Where
    name: str
    node: str
    direction: int

    def names(self, other: Cause) -> bool:
        """Whether the two are the same cause (an alarm naming a fault)."""
        return (self.where, self.name, self.direction) == (other.where, other.name, other.direction)


def _actuator(model: str, actuator: str, direction: int) -> Cause:
    return Cause("process", actuator, VARIABLE[model][f"{actuator}_valve"], direction)


def fault_cause(model: str, kind: str, target: str | None, magnitude: float = 0.0) -> Cause:
    """The cause of a fault truth of ``kind`` on ``target`` in ``model``. ValueError
    naming what is unknown."""
    if model not in VARIABLE:
        raise ValueError(f"model: unknown {model!r}; models: {sorted(VARIABLE)}")
    if kind in SENSOR_FAULT_KINDS:
        if target not in SIGNALS:
            raise ValueError(f"target: {kind} needs a signal, got {target!r}")
        return Cause("sensor", target, VARIABLE[model][target], _HELD)
    actuator = FIXED_TARGET.get(kind, target or "")
    if actuator not in ("fuel", "feed", "steam"):
        raise ValueError(f"target: {kind} needs an actuator (fuel, feed, steam), got {target!r}")
    if kind == "leak":
        direction = _GAIN if actuator == "steam" else _LOSS
    elif kind == "actuator_bias":
        direction = (magnitude > 0) - (magnitude < 0)
    elif kind in PROCESS_DIRECTION:
        direction = PROCESS_DIRECTION[kind]
    else:
        raise ValueError(f"kind: unknown fault kind {kind!r}")
    return _actuator(model, actuator, direction)


def alarm_cause(model: str, alarm: AlarmDef) -> Cause | None:
    """The cause an alarm blames (None: it names a consequence, see CONDITION_CAUSES)."""
    found = CONDITION_CAUSES.get(alarm.signal)
    if found is not None and alarm.kind == "diagnostic":
        return _actuator(model, *found)
    signal = alarm.signal.partition(".")[0]
    if alarm.kind == "sensor" and signal in SIGNALS:
        return Cause("sensor", signal, VARIABLE[model][signal], _HELD)
    return None


@dataclass(frozen=True)
class Step:
    """A node of a chain: the variable, the direction the cause moves it (+1, −1, 0:
    held or misread, its direction unknown), and the link that reached it (``sign``,
    ``via``; none at the chain's start)."""

    node: str
    direction: int
    sign: int = 0
    via: str = ""


Chain = tuple[Step, ...]

_PASSED_BY: Final = ("parameter", "input_rate")


def chains(structure: Structure, cause: Cause) -> tuple[Chain, ...]:
    """The causal chains of ``cause`` through ``structure`` (see the module), each from
    the cause's node; process: one per state or output reached (its governor's answer appended),
    sensor: one per governor regulating the misread variable. Empty where the node is
    not in the structure."""
    g = structure.graph()
    if cause.node not in g:
        return ()
    keep = [n for n, kind in structure.nodes.items() if kind not in _PASSED_BY]
    flow = g.subgraph(keep)
    plant = flow.edge_subgraph([(a, b) for a, b, v in flow.edges(data="via") if v != "governor"])
    governed = [(a, b) for a, b, v in flow.edges(data="via") if v == "governor"]
    if cause.where == "sensor":
        return tuple(
            _walk(flow, [cause.node, u], cause.direction)
            for measured, u in governed
            if measured == cause.node
        )
    reached = [n for n, kind in structure.nodes.items() if kind in ("state", "output")]
    out: list[Chain] = []
    for s in reached:
        if cause.node not in plant or s not in plant or not nx.has_path(plant, cause.node, s):
            continue
        path = nx.shortest_path(plant, cause.node, s)
        answer = [u for measured, u in governed if measured == s and u != cause.node]
        out.append(_walk(flow, path + answer[:1], cause.direction))
    return tuple(out)


def _walk(g: nx.DiGraph, path: list[str], direction: int) -> Chain:
    steps = [Step(path[0], direction)]
    for a, b in pairwise(path):
        sign = int(g.edges[a, b]["sign"])
        steps.append(Step(b, steps[-1].direction * sign, sign, str(g.edges[a, b]["via"])))
    return tuple(steps)


def signals_of(model: str) -> dict[str, tuple[str, ...]]:
    """Each model variable with the signals that measure it (seed: ``phi_y`` → level_a,
    level_b), for labelling a chain's nodes."""
    out: dict[str, list[str]] = {}
    for signal, variable in VARIABLE[model].items():
        out.setdefault(variable, []).append(signal)
    return {v: tuple(s) for v, s in out.items()}


@dataclass(frozen=True)
class Diagnosis:
    """What the alarms said after a fault's onset: the first activation of any alarm
    (``first``), and the first that names the fault (``naming``), each (t_s, tag) or
    None, with the naming alarm's delay after the onset (NaN: none named it)."""

    onset_s: float
    first: tuple[float, str] | None
    naming: tuple[float, str] | None

    @property
    def delay_s(self) -> float:
        return self.naming[0] - self.onset_s if self.naming is not None else float("nan")


def diagnosis(
    cause: Cause,
    onset_s: float,
    raised: Sequence[tuple[float, str]],
    causes: Mapping[str, Cause | None],
    until_s: float = float("inf"),
) -> Diagnosis:
    """The alarms ``raised`` (activations: time, tag) of the fault's boiler at or after
    ``onset_s`` and up to ``until_s``, read against the fault's ``cause``; ``causes``
    maps each tag to the cause it blames (``alarm_cause``)."""
    after = sorted((t, a) for t, a in raised if onset_s <= t <= until_s)
    naming = next(
        ((t, a) for t, a in after if (c := causes.get(a)) is not None and c.names(cause)), None
    )
    return Diagnosis(onset_s, after[0] if after else None, naming)
