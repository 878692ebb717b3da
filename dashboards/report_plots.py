"""The diagnosis report's plots, as SVG text to put inline in its HTML.

``boiler_svg`` draws one boiler's voyage: drum pressure and level estimates with their
90 % band, the hidden-disturbance estimates with theirs (in panels: additive ones
apart from gains), and a marker at each alarm
activation (coloured by priority, the first-out of each episode labelled). Text stays
text (searchable, selectable); each figure's ids are salted by its key, so several
figures live in one HTML page without their clip paths colliding.
"""

from __future__ import annotations

import io
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
from matplotlib.axes import Axes

BAND_Z = 1.6448536269514722
"""The half-width of a 90 % band in standard deviations."""

PRIORITY_COLOURS: Mapping[str, str] = {
    "critical": "#b10026",
    "high": "#e8590c",
    "medium": "#d4a106",
    "low": "#5c7cfa",
}


@dataclass(frozen=True)
class Series:
    """A mean over time with its standard deviation (same length), in ``unit``."""

    label: str
    unit: str
    t_s: np.ndarray
    mean: np.ndarray
    std: np.ndarray


@dataclass(frozen=True)
class Marker:
    """An alarm activation: time, tag, priority, and whether it is an episode's first-out."""

    t_s: float
    alarm: str
    priority: str
    first_out: bool


def _band(ax: Axes, s: Series, colour: str) -> None:
    lo, hi = s.mean - BAND_Z * s.std, s.mean + BAND_Z * s.std
    ax.fill_between(s.t_s, lo, hi, color=colour, alpha=0.22, linewidth=0)
    ax.plot(s.t_s, s.mean, color=colour, linewidth=1.2, label=f"{s.label} (90 % band)")


def _markers(ax: Axes, markers: Sequence[Marker], label: bool) -> None:
    for m in markers:
        colour = PRIORITY_COLOURS.get(m.priority, "#495057")
        ax.axvline(
            m.t_s,
            color=colour,
            linewidth=1.4 if m.first_out else 0.8,
            linestyle="-" if m.first_out else ":",
        )
        if label and m.first_out:
            ax.annotate(
                m.alarm,
                (m.t_s, 1.0),
                xycoords=("data", "axes fraction"),
                xytext=(2, -2),
                textcoords="offset points",
                va="top",
                fontsize=7,
                color=colour,
                rotation=90,
            )


def boiler_svg(
    key: str,
    title: str,
    pressure: Series,
    level: Series,
    disturbances: Sequence[tuple[str, Sequence[Series]]],
    markers: Sequence[Marker],
) -> str:
    """One boiler's figure as an ``<svg>`` element (no XML prolog); ``disturbances``
    are panels, each (its y label, its series)."""
    palette = ["#1f77b4", "#2ca02c", "#9467bd", "#8c564b", "#17becf", "#7f7f7f"]
    with plt.rc_context({"svg.fonttype": "none", "svg.hashsalt": key, "font.size": 8}):
        n = 2 + len(disturbances)
        fig, axes = plt.subplots(n, 1, figsize=(9.0, 2.1 * n), sharex=True, squeeze=False)
        axes = axes[:, 0]
        _band(axes[0], pressure, "#1f77b4")
        axes[0].set_ylabel(f"drum pressure [{pressure.unit}]")
        _band(axes[1], level, "#1f77b4")
        axes[1].set_ylabel(f"drum level [{level.unit}]")
        for ax, (ylabel, panel) in zip(axes[2:], disturbances, strict=True):
            for s, colour in zip(panel, palette, strict=False):
                _band(ax, s, colour)
            ax.set_ylabel(ylabel)
        axes[-1].set_xlabel("sensor time [s]")
        for i, ax in enumerate(axes):
            _markers(ax, markers, label=i == 0)
            ax.grid(True, alpha=0.3)
            ax.legend(loc="lower left", fontsize=7, framealpha=0.7)
        axes[0].set_title(title, fontsize=9, loc="left")
        fig.tight_layout()
        buf = io.StringIO()
        fig.savefig(buf, format="svg")
        plt.close(fig)
    text = buf.getvalue()
    return text[text.index("<svg") :]
