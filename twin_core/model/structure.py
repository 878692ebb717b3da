"""A model's causal structure, derived from its term table, and its feedback loops.

The structure is never typed in: every link comes from a term, a time constant, an
integration, an output function or a governor of the model as defined
(``twin_core.model.terms``), so a change to an equation changes the diagram with it.

Links follow the sign convention of system-dynamics causal diagrams: ``+`` if raising
the cause raises the effect (a rate of change, a state, an output, a valve), ``−``
otherwise. The rules, applied to ``tau · d(state)/dt = Σ sign · Π factor**power``:

- each factor of a term links to the equation's rate ``d{state}_dt`` with the sign of
  the term as written (times the sign of the factor's power: a divisor is ``−``);
- the time constant ``tau`` links to the rate with sign ``−`` (it slows the rate);
- each rate links to its state by integration, ``+``;
- an input that enters through its rate links to that rate, ``mu_p → dmu_p_dt``, ``+``;
- when terms give one (cause, rate) pair both signs, the one link carries the sign of
  the partial derivative of the rate at the model's operating point;
- each output is linked from the states and inputs it depends on, with the sign of the
  finite-difference partial derivative of ``output_fn`` at the operating point;
- each governed input is linked from the variable it regulates with sign ``−`` (error =
  setpoint − measured, positive gain).

A feedback loop is an elementary cycle of the links; its polarity is the product of
their signs: ``+`` reinforcing, ``−`` balancing (self-regulating).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from types import MappingProxyType
from typing import Any, Literal

import networkx as nx
import numpy as np

from twin_core.model.models import Model, get_model
from twin_core.model.scenario import Pid, Scenario, measured_of
from twin_core.model.terms import Equation, FactorKind, rate_name

NodeKind = Literal["state", "rate", "input", "input_rate", "parameter", "output"]
Via = Literal[
    "term", "time_constant", "integration", "input_rate", "operating_point", "output", "governor"
]

NODE_KINDS: tuple[NodeKind, ...] = (
    "state",
    "rate",
    "input",
    "input_rate",
    "parameter",
    "output",
)

_KIND_OF_FACTOR: dict[FactorKind, NodeKind] = {
    FactorKind.STATE: "state",
    FactorKind.INPUT: "input",
    FactorKind.STATE_RATE: "rate",
    FactorKind.INPUT_RATE: "input_rate",
    FactorKind.PARAM: "parameter",
}

UNSET_VALUE = 1.0
"""Operating value of a state or input the model gives none for (1 = nominal, relative)."""

OUTPUT_STEP = 1e-6
"""Relative step of the central differences through ``output_fn``."""

OUTPUT_NEGLIGIBLE = 1e-9
"""An output sensitivity below this fraction of the largest one is no link."""

CANCEL_TOLERANCE = 1e-12
"""A partial derivative below this fraction of its terms' magnitudes has no sign."""


def _sign_char(sign: int) -> str:
    return "+" if sign > 0 else "-"


@dataclass(frozen=True)
class Link:
    """A causal link ``source → target`` with sign +1 or −1.

    ``via`` says which rule made it (not part of equality): ``term``, ``time_constant``,
    ``integration``, ``input_rate``, ``operating_point`` (terms of both signs, resolved
    by the partial derivative), ``output`` or ``governor``.
    """

    source: str
    target: str
    sign: int
    via: Via = field(default="term", compare=False)

    def __post_init__(self) -> None:
        if self.sign not in (-1, 1):
            raise ValueError(f"link sign must be +1 or -1, got {self.sign}")

    def to_text(self) -> str:
        return f"{self.source} --({_sign_char(self.sign)})--> {self.target}"


@dataclass(frozen=True)
class Loop:
    """A feedback loop: distinct nodes in link order (the last links back to the first)."""

    nodes: tuple[str, ...]
    polarity: int

    @property
    def kind(self) -> str:
        return "reinforcing" if self.polarity > 0 else "balancing"

    def to_text(self) -> str:
        path = " -> ".join((*self.nodes, self.nodes[0]))
        return f"({_sign_char(self.polarity)}) {self.kind}: {path}"


@dataclass(frozen=True)
class Structure:
    """The causal links of one model, with or without its governors, and their loops."""

    model: str
    nodes: Mapping[str, NodeKind] = field(hash=False)
    links: tuple[Link, ...]
    loops: tuple[Loop, ...]
    governors: Mapping[str, str] = field(default_factory=lambda: MappingProxyType({}), hash=False)

    def link(self, source: str, target: str) -> Link | None:
        """The link ``source → target``, or None."""
        return next((ln for ln in self.links if (ln.source, ln.target) == (source, target)), None)

    def graph(self) -> nx.DiGraph:
        """The links as a networkx DiGraph: node attribute ``kind``, edge ``sign``, ``via``."""
        g = nx.DiGraph()
        for name, kind in self.nodes.items():
            g.add_node(name, kind=kind)
        for ln in self.links:
            g.add_edge(ln.source, ln.target, sign=ln.sign, via=ln.via)
        return g

    def to_json(self) -> dict[str, Any]:
        """``{"links": [{"from", "to", "sign"}], "loops": [{"nodes", "polarity"}], ...}``."""
        return {
            "model": self.model,
            "governors": dict(self.governors),
            "nodes": [{"name": n, "kind": k} for n, k in self.nodes.items()],
            "links": [
                {"from": ln.source, "to": ln.target, "sign": _sign_char(ln.sign)}
                for ln in self.links
            ],
            "loops": [
                {"nodes": list(lp.nodes), "polarity": _sign_char(lp.polarity)} for lp in self.loops
            ],
        }

    def to_text(self) -> str:
        """Links one per line, then loops with their polarity, for the CLI."""
        if self.governors:
            closed = ", ".join(f"{u} <- {m}" for u, m in self.governors.items())
            head = f"causal structure of {self.model}, governors closed ({closed})"
        else:
            head = f"causal structure of {self.model}, plant alone"
        notes = {"operating_point": "sign at the operating point", "output": "output"}
        lines = [head, "", f"links ({len(self.links)}):"]
        for ln in self.links:
            note = notes.get(ln.via)
            lines.append(f"  {ln.to_text()}" + (f"  ({note})" if note else ""))
        lines += ["", f"loops ({len(self.loops)}):"]
        lines += [f"  {lp.to_text()}" for lp in self.loops] or ["  none"]
        return "\n".join(lines) + "\n"


# --- derivation ----------------------------------------------------------------------


def _operating_point(model: Model, p: Mapping[str, float]) -> dict[str, float]:
    """Values of every factor name at the model's nominal operating point.

    States from ``default_initial``, inputs from ``operating_u`` (``UNSET_VALUE`` where
    the model gives none), parameters from ``p``, rates of change 0 (steady state).
    """
    d = model.definition
    point = {s: float(model.default_initial.get(s, UNSET_VALUE)) for s in d.states}
    point.update({u: float(model.operating_u.get(u, UNSET_VALUE)) for u in d.inputs})
    point.update({rate_name(v): 0.0 for v in (*d.states, *d.inputs)})
    point.update({k: float(v) for k, v in p.items()})
    return point


def _power(value: float, power: float) -> float:
    """``value**power``, nan where it is undefined (0 to a negative power, say)."""
    with np.errstate(all="ignore"):
        return float(np.power(np.float64(value), power))


def _rate_partial(eq: Equation, var: str, point: Mapping[str, float]) -> tuple[float, float]:
    """∂(rate)/∂var of ``tau·rate = Σ terms`` at a point, and the magnitude it came from."""
    dsum = 0.0
    scale = 0.0
    total = 0.0
    for t in eq.terms:
        value = float(t.sign)
        for name, power in t.factors:
            value *= _power(point[name], power)
        total += value
        power_of_var = sum(pw for name, pw in t.factors if name == var)
        if power_of_var == 0.0:
            continue
        # ∂/∂v (c · v^P) = P · c · v^(P−1)
        d = t.sign * power_of_var * _power(point[var], power_of_var - 1.0)
        for name, power in t.factors:
            if name != var:
                d *= _power(point[name], power)
        dsum += d
        scale += abs(d)
    if eq.tau is None:
        return dsum, scale
    tau = point[eq.tau]
    if var == eq.tau:
        # ∂/∂τ (S/τ) = S'/τ − S/τ²
        return dsum / tau - total / tau**2, scale / abs(tau) + abs(total) / tau**2
    return dsum / tau, scale / abs(tau)


def _output_partials(model: Model, point: Mapping[str, float]) -> np.ndarray:
    """Central differences of ``output_fn`` at the point: (n_outputs, n_states + n_inputs)."""
    d = model.definition
    n, m = len(d.states), len(d.inputs)
    z0 = np.array([point[s] for s in (*d.states, *d.inputs)])
    h = OUTPUT_STEP * np.maximum(1.0, np.abs(z0))
    z = np.tile(z0, (2 * (n + m), 1))
    idx = np.arange(n + m)
    z[2 * idx, idx] += h
    z[2 * idx + 1, idx] -= h
    y = np.asarray(model.output_fn(z[:, :n], z[:, n:]), dtype=np.float64)
    partial = (y[0::2] - y[1::2]) / (2.0 * h[:, None])  # (n + m, n_outputs)
    sensitivity = np.abs(partial) * np.maximum(1.0, np.abs(z0))[:, None]
    biggest = sensitivity.max(axis=0, initial=0.0)
    partial[sensitivity <= OUTPUT_NEGLIGIBLE * biggest] = 0.0
    return partial.T


def _governors(model: Model, governors: bool | Mapping[str, str]) -> dict[str, str]:
    """The governed inputs and what each regulates, in the model's input order."""
    if isinstance(governors, bool):
        if not governors:
            return {}
        mapping = model.default_measured
    else:
        mapping = governors
    measurable = (*model.states, *model.outputs)
    for u, measured in mapping.items():
        if u not in model.inputs:
            raise ValueError(
                f"governors.{u}: not an input of {model.name}; inputs: {list(model.inputs)}"
            )
        if measured not in measurable:
            raise ValueError(
                f"governors.{u}: {measured!r} is not a state or output of {model.name}; "
                f"measurable: {list(measurable)}"
            )
    return {u: mapping[u] for u in model.inputs if u in mapping}


def _rotate(cycle: list[str], states: tuple[str, ...]) -> tuple[str, ...]:
    """Start a cycle at its first state in state order, else at its smallest name."""
    in_cycle = [s for s in states if s in cycle]
    start = cycle.index(in_cycle[0] if in_cycle else min(cycle))
    return tuple(cycle[start:] + cycle[:start])


def find_loops(links: tuple[Link, ...], states: tuple[str, ...] = ()) -> tuple[Loop, ...]:
    """Elementary cycles of the links with their polarity, sorted by length then names."""
    g = nx.DiGraph()
    sign = {(ln.source, ln.target): ln.sign for ln in links}
    g.add_edges_from(sign)
    loops = []
    for cycle in nx.simple_cycles(g):
        nodes = _rotate(list(cycle), states)
        polarity = math.prod(
            sign[(a, b)] for a, b in zip(nodes, (*nodes[1:], nodes[0]), strict=True)
        )
        loops.append(Loop(nodes, polarity))
    return tuple(sorted(loops, key=lambda lp: (len(lp.nodes), lp.nodes)))


def derive(
    model: Model,
    governors: bool | Mapping[str, str] = False,
    *,
    params: Mapping[str, float] | None = None,
) -> Structure:
    """The causal structure of ``model`` from its term table, and its feedback loops.

    ``governors``: False for the plant alone; True to close the model's default
    governors (``model.default_measured``); or a mapping governed input → the state or
    output it regulates (a scenario's PID inputs, see ``governors_of``). ``params``
    override nominal coefficients; they only matter where terms of both signs meet and
    the operating point decides.
    """
    d = model.definition
    p = model.param_set("nominal").with_overrides(params or {}, model.param_specs).values
    point = _operating_point(model, p)
    closed = _governors(model, governors)

    # (source, target) → the signed contributions, in order of first appearance.
    found: dict[tuple[str, str], list[tuple[int, Via]]] = {}
    equation_of: dict[str, Equation] = {}

    def add(source: str, target: str, sign: int, via: Via) -> None:
        found.setdefault((source, target), []).append((sign, via))

    for eq in d.equations:
        target = rate_name(eq.state)
        equation_of[target] = eq
        for t in eq.terms:
            for name, power in t.factors:
                if power != 0.0:
                    add(name, target, t.sign * (1 if power > 0 else -1), "term")
        if eq.tau is not None:
            add(eq.tau, target, -1, "time_constant")
    for s in d.states:
        add(rate_name(s), s, +1, "integration")
    used = {name for eq in d.equations for t in eq.terms for name, _ in t.factors}
    for u in d.inputs:
        if rate_name(u) in used:
            add(u, rate_name(u), +1, "input_rate")
    if model.outputs:
        partial = _output_partials(model, point)
        for j, y in enumerate(model.outputs):
            for i, v in enumerate((*d.states, *d.inputs)):
                if partial[j, i] != 0.0:
                    add(v, y, 1 if partial[j, i] > 0 else -1, "output")
    for u, measured in closed.items():
        add(measured, u, -1, "governor")

    links = []
    for (source, target), contributions in found.items():
        signs = {s for s, _ in contributions}
        if len(signs) == 1:
            links.append(Link(source, target, contributions[0][0], contributions[0][1]))
            continue
        # Terms of both signs: the sign of ∂(rate)/∂(source) at the operating point;
        # the first term's sign if they cancel there exactly.
        dr, scale = _rate_partial(equation_of[target], source, point)
        decided = math.isfinite(dr) and abs(dr) > CANCEL_TOLERANCE * scale
        sign = (1 if dr > 0 else -1) if decided else contributions[0][0]
        links.append(Link(source, target, sign, "operating_point"))

    nodes = _nodes(model, links)
    return Structure(
        model=model.name,
        nodes=MappingProxyType(nodes),
        links=tuple(links),
        loops=find_loops(tuple(links), d.states),
        governors=MappingProxyType(closed),
    )


def _nodes(model: Model, links: list[Link]) -> dict[str, NodeKind]:
    """Every state, rate, input and output, and the linked input rates and parameters."""
    d = model.definition
    linked = {ln.source for ln in links} | {ln.target for ln in links}
    names = [
        *d.states,
        *(rate_name(s) for s in d.states),
        *d.inputs,
        *(rate_name(u) for u in d.inputs if rate_name(u) in linked),
        *model.outputs,
        *(k for k in d.params if k in linked),
    ]
    return {n: "output" if n in model.outputs else _KIND_OF_FACTOR[d.kind(n)] for n in names}


def governors_of(scenario: Scenario) -> dict[str, str]:
    """A scenario's governed inputs and the variable each regulates."""
    return {
        name: measured_of(scenario, name)
        for name, spec in scenario.inputs.items()
        if isinstance(spec, Pid)
    }


def derive_for_scenario(scenario: Scenario) -> Structure:
    """The structure a scenario runs: its PID inputs closed, its coefficients."""
    model = get_model(scenario.model)
    values = model.param_set(scenario.param_set).with_overrides(scenario.params, model.param_specs)
    return derive(model, governors_of(scenario), params=values.values)
