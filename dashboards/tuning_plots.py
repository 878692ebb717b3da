"""Before and after a governor tuning: each scenario's pressure and level under the
current, the SIMC and the tuned gains, in engineering units, one PNG."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt

from twin_core.model.rating import Rating, to_engineering
from twin_core.model.simulate import Trajectory

STYLES = {"current": ("#888888", "-"), "simc": ("#1f77b4", "--"), "tuned": ("#d62728", "-")}


def write_before_after(
    runs: Sequence[Mapping[str, Trajectory]], rating: Rating, path: Path, model_name: str
) -> Path:
    """``runs[k][gains]``: scenario k's trajectory under each set of gains."""
    from twin_core.model.models import get_model

    model = get_model(model_name)
    fig, axes = plt.subplots(2, len(runs), figsize=(6 * len(runs), 6), squeeze=False)
    for k, by_gains in enumerate(runs):
        for name, traj in by_gains.items():
            cols = {n: traj[n] for n in traj.names}
            eng = to_engineering(model, rating, cols)
            color, style = STYLES.get(name, ("black", "-"))
            axes[0][k].plot(traj.time_s, eng["drum_pressure"][:, 0], style, color=color, label=name)
            axes[1][k].plot(traj.time_s, eng["level_a"][:, 0], style, color=color, label=name)
        first = next(iter(by_gains.values()))
        axes[0][k].set_title(first.scenario)
        axes[0][k].set_ylabel("drum pressure [bar(g)]")
        axes[1][k].set_ylabel("drum level [mm from NWL]")
        axes[1][k].set_xlabel("time [s]")
        axes[0][k].legend(loc="best")
        for ax in axes[:, k]:
            ax.grid(True, alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
