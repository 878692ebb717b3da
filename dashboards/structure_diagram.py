"""A causal-loop diagram of a derived structure (twin_core.model.structure), as SVG or PNG.

Layout, left to right: inputs (and the rates of inputs that enter through their rate),
the states' rates of change, the states, the outputs; one row per state. Each rate's
coefficients sit in a row above it. Links are coloured by sign (blue +, red −) and
labelled with it; integration links are thick, governor links dashed and bowed
outward. The loops are listed under the diagram.
"""

from __future__ import annotations

from collections import defaultdict
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt
import networkx as nx
from matplotlib.lines import Line2D
from matplotlib.patches import Patch

from twin_core.model.structure import NODE_KINDS, Link, NodeKind, Structure
from twin_core.model.terms import rate_name

Position = tuple[float, float]

KIND_COLOURS: dict[NodeKind, str] = {
    "state": "#f6c85f",
    "rate": "#9fd8cb",
    "input": "#c5b0d5",
    "input_rate": "#e3d7ee",
    "parameter": "#e8e8e8",
    "output": "#ffb482",
}
KIND_LABELS: dict[NodeKind, str] = {
    "state": "state",
    "rate": "rate of change",
    "input": "input (valve)",
    "input_rate": "rate of an input",
    "parameter": "parameter",
    "output": "output",
}
SIGN_COLOURS = {1: "#1f5fbf", -1: "#c62828"}

ROW_GAP = 4.2
X_INPUT, X_INPUT_RATE, X_RATE, X_STATE, X_OUTPUT = 0.0, 2.0, 5.0, 8.0, 10.5
PARAM_RISE, PARAM_SPACING = 1.5, 0.9
MIN_GAP = 1.1


def _spread(wanted: list[tuple[float, str]]) -> dict[str, float]:
    """Vertical positions near the wanted ones, top to bottom, at least MIN_GAP apart."""
    out: dict[str, float] = {}
    last = float("inf")
    for y, name in sorted(wanted, key=lambda w: (-w[0], w[1])):
        y = min(y, last - MIN_GAP)
        out[name] = y
        last = y
    if out:  # re-centre the column on its wanted mean
        shift = sum(y for y, _ in wanted) / len(wanted) - sum(out.values()) / len(out)
        out = {n: y + shift for n, y in out.items()}
    return out


def layout(structure: Structure) -> dict[str, Position]:
    """Deterministic positions: one row per state, columns by kind."""
    kinds = structure.nodes
    states = [n for n, k in kinds.items() if k == "state"]
    row = {s: -i * ROW_GAP for i, s in enumerate(states)}
    pos: dict[str, Position] = {}
    for s in states:
        pos[s] = (X_STATE, row[s])
        pos[rate_name(s)] = (X_RATE, row[s])
    targets: dict[str, list[str]] = defaultdict(list)
    sources: dict[str, list[str]] = defaultdict(list)
    for ln in structure.links:
        targets[ln.source].append(ln.target)
        sources[ln.target].append(ln.source)

    def mean_row(names: list[str]) -> float:
        ys = [pos[n][1] for n in names if n in pos]
        return sum(ys) / len(ys) if ys else 0.0

    # Inputs at the mean height of what they act on; an input's rate beside it.
    inputs = [n for n, k in kinds.items() if k == "input"]
    for u, y in _spread([(mean_row(targets[u]), u) for u in inputs]).items():
        pos[u] = (X_INPUT, y)
    input_rates = [(pos[u][1], rate_name(u)) for u in inputs if rate_name(u) in kinds]
    for r, y in _spread(input_rates).items():
        pos[r] = (X_INPUT_RATE, y)
    outputs = [n for n, k in kinds.items() if k == "output"]
    for y_name, y in _spread([(mean_row(sources[o]), o) for o in outputs]).items():
        pos[y_name] = (X_OUTPUT, y)

    # Coefficients in a row above the rate they act on, with a gap in the middle
    # for the links that arrive from above.
    by_rate: dict[str, list[str]] = defaultdict(list)
    for n, k in kinds.items():
        if k == "parameter":
            by_rate[min(targets[n], key=lambda t: pos[t][1]) if targets[n] else ""].append(n)
    for rate, params in by_rate.items():
        x0, y0 = pos.get(rate, (X_RATE, 0.0))
        half = (len(params) + 1) // 2
        for i, name in enumerate(params):
            slot = i - half + (0.0 if i < half else 1.0)  # …, −2, −1, (gap), +1, +2, …
            pos[name] = (x0 + slot * PARAM_SPACING, y0 + PARAM_RISE)
    return pos


def _bend(ln: Link, pos: dict[str, Position], centre: float) -> float:
    """The arc3 curvature of a link: governors bow outward, others curve slightly."""
    if ln.via == "governor":
        (x1, y1), (x2, _) = pos[ln.source], pos[ln.target]
        outward = 1.0 if y1 >= centre else -1.0
        return 0.45 * outward * (1.0 if x2 < x1 else -1.0)
    return 0.18


def _arc_peak(ln: Link, pos: dict[str, Position], centre: float) -> Position:
    """The point of a link's arc farthest from its chord (arc3: half the control offset)."""
    (x1, y1), (x2, y2) = pos[ln.source], pos[ln.target]
    rad = _bend(ln, pos, centre)
    return ((x1 + x2) / 2 + 0.5 * rad * (y2 - y1), (y1 + y2) / 2 - 0.5 * rad * (x2 - x1))


def _limits(structure: Structure, pos: dict[str, Position], centre: float) -> tuple[float, ...]:
    """(x_lo, x_hi, y_lo, y_hi): the nodes and every arc's peak, with a margin."""
    extent = list(pos.values()) + [_arc_peak(ln, pos, centre) for ln in structure.links]
    x_lo, x_hi = min(x for x, _ in extent) - 1.2, max(x for x, _ in extent) + 1.2
    y_lo, y_hi = min(y for _, y in extent) - 0.6, max(y for _, y in extent) + 0.6
    return x_lo, x_hi, y_lo, y_hi


def _draw_links(
    ax: Any, g: Any, structure: Structure, pos: dict[str, Position], centre: float
) -> None:
    """Each link an arc coloured by its sign, with its sign on it."""
    for ln in structure.links:
        connection = f"arc3,rad={_bend(ln, pos, centre)}"
        faint = ln.via in ("term", "time_constant") and structure.nodes[ln.source] == "parameter"
        nx.draw_networkx_edges(
            g,
            pos,
            edgelist=[(ln.source, ln.target)],
            ax=ax,
            edge_color=SIGN_COLOURS[ln.sign],
            style="dashed" if ln.via == "governor" else "solid",
            width=2.6 if ln.via == "integration" else 1.3,
            arrows=True,
            arrowstyle="-|>",
            arrowsize=14,
            connectionstyle=connection,
            node_size=2600,
            alpha=0.5 if faint else 0.9,
        )
        nx.draw_networkx_edge_labels(
            g,
            pos,
            edge_labels={(ln.source, ln.target): "+" if ln.sign > 0 else "\u2212"},
            ax=ax,
            font_size=11,
            font_weight="bold",
            font_color=SIGN_COLOURS[ln.sign],
            connectionstyle=connection,
            label_pos=0.3 if ln.via == "governor" else 0.5,
            rotate=False,
            bbox={"boxstyle": "circle,pad=0.1", "fc": "white", "ec": "none", "alpha": 0.9},
        )


def _draw_nodes(ax: Any, g: Any, structure: Structure, pos: dict[str, Position]) -> None:
    """Each variable a box coloured by its kind (states square)."""
    for kind in NODE_KINDS:
        names = [n for n, k in structure.nodes.items() if k == kind]
        nx.draw_networkx_labels(
            g,
            pos,
            labels={n: n for n in names},
            ax=ax,
            font_size=10 if kind != "parameter" else 9,
            font_family="monospace",
            bbox={
                "boxstyle": "square,pad=0.45" if kind == "state" else "round,pad=0.35",
                "fc": KIND_COLOURS[kind],
                "ec": "#555555",
                "lw": 1.4 if kind == "state" else 0.8,
            },
        )


def _draw_notes(notes: Any, structure: Structure, loop_lines: list[str]) -> None:
    """The legend and the list of feedback loops below the diagram."""
    handles: list[Patch | Line2D] = [
        Patch(fc=KIND_COLOURS[k], ec="#555555", label=KIND_LABELS[k])
        for k in NODE_KINDS
        if k in structure.nodes.values()
    ]
    handles += [
        Line2D([], [], color=SIGN_COLOURS[1], lw=1.6, label="+ link (same direction)"),
        Line2D([], [], color=SIGN_COLOURS[-1], lw=1.6, label="\u2212 link (opposite direction)"),
        Line2D([], [], color="#444444", lw=2.6, label="integration (rate \u2192 state)"),
    ]
    if structure.governors:
        handles.append(Line2D([], [], color="#444444", lw=1.3, ls="--", label="governor"))
    notes.legend(handles=handles, loc="upper right", fontsize=9, ncols=2, frameon=False)
    notes.text(
        0.0,
        1.0,
        "Feedback loops\n" + "\n".join(loop_lines),
        transform=notes.transAxes,
        va="top",
        ha="left",
        fontsize=9,
        family="monospace",
    )
    notes.set_axis_off()


def draw(structure: Structure, path: Path | str) -> Path:
    """Write the diagram to ``path``; the suffix (.svg or .png) picks the format."""
    path = Path(path)
    if path.suffix.lower() not in (".svg", ".png"):
        raise ValueError(f"{path}: the diagram is written as .svg or .png")
    g = structure.graph()
    pos = layout(structure)
    node_ys = [y for _, y in pos.values()]
    centre = (max(node_ys) + min(node_ys)) / 2
    x_lo, x_hi, y_lo, y_hi = _limits(structure, pos, centre)

    # Equal aspect (arc3 bends in display space), so the figure takes the data's shape.
    loop_lines = [lp.to_text() for lp in structure.loops] or ["no feedback loop"]
    width_in = 13.0
    diagram_in = width_in * (y_hi - y_lo) / (x_hi - x_lo)
    notes_in = max(1.5, 0.19 * (len(loop_lines) + 1) + 0.3)
    fig = plt.figure(figsize=(width_in, diagram_in + notes_in + 0.5))
    grid = fig.add_gridspec(2, 1, height_ratios=[diagram_in, notes_in], hspace=0.02)
    ax, notes = fig.add_subplot(grid[0]), fig.add_subplot(grid[1])
    _draw_links(ax, g, structure, pos, centre)
    _draw_nodes(ax, g, structure, pos)
    closed = ", ".join(f"{u} \u2190 {m}" for u, m in structure.governors.items())
    ax.set_title(
        f"Causal structure of {structure.model}: "
        + (f"governors closed ({closed})" if closed else "plant alone"),
        fontsize=13,
    )
    ax.set_xlim(x_lo, x_hi)
    ax.set_ylim(y_lo, y_hi)
    ax.set_aspect("equal")
    ax.set_axis_off()
    _draw_notes(notes, structure, loop_lines)
    path.parent.mkdir(parents=True, exist_ok=True)
    with matplotlib.rc_context({"svg.fonttype": "none"}):  # SVG text stays text
        fig.savefig(path, dpi=110, bbox_inches="tight")
    plt.close(fig)
    return path
