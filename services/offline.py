"""Offline scenario runs: simulate, then write trajectory.csv, the plots and recording.rrd."""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from tqdm import tqdm

from dashboards.plots import write_overview, write_plots
from dashboards.recording import record_trajectory
from twin_core.model.scenario import Scenario
from twin_core.model.simulate import Trajectory, simulate


@dataclass(frozen=True)
class RunResult:
    trajectory: Trajectory
    csv: Path
    plots: list[Path]
    recording: Path
    simulate_s: float
    total_s: float


def write_csv(traj: Trajectory, path: Path, boiler: int = 0) -> Path:
    """``time_s`` then every state, input and output, one row per output sample."""
    table = np.column_stack([traj.time_s, traj.values[:, boiler, :]])
    header = ",".join(("time_s", *traj.names))
    np.savetxt(path, table, delimiter=",", header=header, comments="", fmt="%.10g")
    return path


def run_scenario(scenario: Scenario, out_dir: Path, show_progress: bool = True) -> RunResult:
    """Run a scenario offline and write its outputs into ``out_dir`` (created)."""
    out_dir.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    with tqdm(
        total=100,
        desc=f"simulating {scenario.name}",
        unit="%",
        delay=0.3,
        disable=not show_progress,
        leave=False,
    ) as bar:

        def progress(fraction: float) -> None:
            bar.update(round(100 * fraction) - bar.n)

        traj = simulate(scenario, progress=progress)
    t1 = time.perf_counter()
    csv = write_csv(traj, out_dir / "trajectory.csv")
    plots = [*write_plots(traj, out_dir), write_overview(traj, out_dir / "overview.png")]
    rrd = record_trajectory(traj, out_dir / "recording.rrd")
    return RunResult(traj, csv, plots, rrd, t1 - t0, time.perf_counter() - t0)
