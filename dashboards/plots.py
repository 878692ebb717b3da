"""The study's plots of an offline run, as PNG files (matplotlib, headless)."""

from __future__ import annotations

from pathlib import Path

import matplotlib
import numpy as np

matplotlib.use("Agg")
import matplotlib.pyplot as plt

from dashboards.plot_specs import LABELS, PLOTS
from twin_core.model.simulate import Trajectory

MAX_PLOT_POINTS = 4000


def _decimated(traj: Trajectory, col: str, boiler: int) -> tuple[np.ndarray, np.ndarray]:
    """At most about MAX_PLOT_POINTS points, keeping every step's extremes visible."""
    t, y = traj.time_s, traj[col][:, boiler]
    stride = max(1, len(t) // MAX_PLOT_POINTS)
    if stride == 1:
        return t, y
    n = len(t) // stride * stride
    blocks = y[:n].reshape(-1, stride)
    # min and max of each block, in time order, so jumps and peaks survive
    lo, hi = blocks.argmin(axis=1), blocks.argmax(axis=1)
    first = np.minimum(lo, hi) + np.arange(0, n, stride)
    second = np.maximum(lo, hi) + np.arange(0, n, stride)
    idx = np.append(np.column_stack([first, second]).ravel(), len(t) - 1)
    return t[idx], y[idx]


def write_plots(traj: Trajectory, out_dir: Path, boiler: int = 0) -> list[Path]:
    """One PNG per plot of the trajectory's model; returns the paths written."""
    paths = []
    for spec in PLOTS[traj.model]:
        fig, ax = plt.subplots(figsize=(8, 3.6), dpi=110)
        for col in spec.columns:
            ax.plot(*_decimated(traj, col, boiler), label=LABELS.get(col, col), lw=1.6)
        ax.set_title(f"{spec.title} — scenario {traj.scenario}")
        ax.set_xlabel("time [s]")
        ax.set_ylabel(spec.ylabel)
        ax.grid(True, alpha=0.3)
        if len(spec.columns) > 1:
            ax.legend(loc="best")
        fig.tight_layout()
        path = out_dir / f"{spec.stem}.png"
        fig.savefig(path)
        plt.close(fig)
        paths.append(path)
    return paths


def write_overview(traj: Trajectory, path: Path, boiler: int = 0) -> Path:
    """The study's four plots in one 2×2 figure (the README's picture)."""
    specs = PLOTS[traj.model][:4]
    fig, axes = plt.subplots(2, 2, figsize=(11, 6.5), dpi=100, sharex=True)
    for ax, spec in zip(axes.flat, specs, strict=True):
        for col in spec.columns:
            ax.plot(*_decimated(traj, col, boiler), label=LABELS.get(col, col), lw=1.5)
        ax.set_title(spec.title)
        ax.set_ylabel(spec.ylabel)
        ax.grid(True, alpha=0.3)
        if len(spec.columns) > 1:
            ax.legend(loc="best")
    for ax in axes[-1]:
        ax.set_xlabel("time [s]")
    fig.suptitle(f"Scenario {traj.scenario} ({traj.model} model)")
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return path
