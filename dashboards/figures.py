"""The README's picture of the twin at work, made offline from the same core as the demo.

    .venv/bin/python -m dashboards.figures docs/img/twin.png

One boiler of the demo's fleet (the seed model, a voyage's steam demand) with a steam
leak of 8 % of rated steam from 300 s: its two level transmitters and the twin's level
estimate with its 90 % band, the leak the twin estimates against the truth, and the
moment the STEAM_LEAK alarm is raised. No zenoh here: the samples go straight from
twin_core.plant.onboard to twin_core.twin.fleet.FleetTwin, as they do over the bus.
"""

from __future__ import annotations

import sys
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from twin_core.model.rating import SIGNALS
from twin_core.model.scenario import builtin
from twin_core.plant.faults import make_fault
from twin_core.plant.onboard import build_fleet, fleet_step, initial_fleet_state, true_values
from twin_core.twin.fleet import FleetTwin, TwinConfig

BAND_Z = 1.6448536269514722
ONSET_S, LEAK, DURATION_S = 300.0, 0.08, 600.0


def twin_run(seed: int = 0) -> dict[str, np.ndarray | float]:
    fleet = build_fleet(builtin("in_port"), 1, np.random.default_rng(seed))
    fault = make_fault(
        "leak", "steam_leak", "steam", 0, ONSET_S, None, LEAK, signals=fleet.signals, batch=1
    )
    state, rng = initial_fleet_state(fleet), np.random.default_rng(seed + 1)
    twin = FleetTwin(1, TwinConfig(lateness_s=0.0))
    rec: dict[str, list[float]] = {k: [] for k in ("t", "a", "b", "mean", "std", "true", "leak")}
    alarm_s = float("nan")
    la, lb = SIGNALS.index("level_a"), SIGNALS.index("level_b")
    for _ in range(round(DURATION_S / fleet.dt_s)):
        truth = true_values(fleet, state.plant, state.valve)
        state, s = fleet_step(fleet, state, rng, (fault,))
        rows, cols = np.nonzero(s.emitted)
        twin.offer_many(
            rows, cols, np.full(len(rows), s.t_s), s.seq[rows, cols], s.value[rows, cols]
        )
        upd = twin.advance()
        if any(tr.alarm == "STEAM_LEAK" and tr.state == "unack" for tr in upd.transitions):
            alarm_s = s.t_s
        if not s.emitted[0, la]:
            continue
        e = twin.estimate()
        m, sd = twin.engineering(e)["drum_level"]
        leak, _ = e["d_leak"]
        rec["t"].append(s.t_s)
        rec["a"].append(float(s.value[0, la]))
        rec["b"].append(float(s.value[0, lb]))
        rec["mean"].append(float(m[0]))
        rec["std"].append(float(sd[0]))
        rec["true"].append(float(truth[0, la]))
        rec["leak"].append(float(leak[0]))
    out: dict[str, np.ndarray | float] = {k: np.asarray(v) for k, v in rec.items()}
    out["alarm_s"] = alarm_s
    return out


def twin_figure(path: Path) -> Path:
    r = twin_run()
    t, alarm = np.asarray(r["t"]), float(r["alarm_s"])
    fig, (ax1, ax2) = plt.subplots(2, 1, figsize=(9, 5.5), sharex=True, height_ratios=[2, 1])
    mean, std = np.asarray(r["mean"]), np.asarray(r["std"])
    ax1.plot(t, np.asarray(r["a"]), ".", ms=1.5, color="0.6", label="level transmitters A, B")
    ax1.plot(t, np.asarray(r["b"]), ".", ms=1.5, color="0.6")
    ax1.fill_between(t, mean - BAND_Z * std, mean + BAND_Z * std, color="C0", alpha=0.3)
    ax1.plot(t, mean, color="C0", lw=1.2, label="twin's estimate, 90 % band")
    ax1.plot(t, np.asarray(r["true"]), color="k", lw=0.8, ls="--", label="true level")
    ax1.set_ylabel("drum level [mm]")
    ax1.legend(loc="lower left", fontsize=8)
    ax2.plot(t, 100 * np.asarray(r["leak"]), color="C3", label="estimated steam leak")
    ax2.step([0, ONSET_S, t[-1]], [0, 100 * LEAK, 100 * LEAK], where="post", color="k", lw=0.8,
             ls="--", label="injected")  # fmt: skip
    ax2.set_ylabel("leak [% of rated steam]")
    ax2.set_xlabel("sensor time [s]")
    ax2.legend(loc="upper left", fontsize=8)
    for ax in (ax1, ax2):
        ax.axvline(ONSET_S, color="0.4", lw=0.8)
        if np.isfinite(alarm):
            ax.axvline(alarm, color="C3", lw=0.8)
    if np.isfinite(alarm):
        ax2.annotate(f"STEAM_LEAK alarm {alarm - ONSET_S:.0f} s after onset", (alarm, 2),
                     xytext=(8, 0), textcoords="offset points", fontsize=8, color="C3")  # fmt: skip
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


if __name__ == "__main__":
    print(twin_figure(Path(sys.argv[1] if len(sys.argv) > 1 else "docs/img/twin.png")))
