"""Simulation benchmark: the project's engine against the peers a user would pick.

    .venv/bin/python bench/simulate.py            # full run, about 3 minutes on 2 cores
    .venv/bin/python bench/simulate.py --quick    # smaller fleets, for a smoke run

Prints boiler-steps per second on the paper scenario's closed loop (two PI governors,
steam pulse) for fleets of 1, 100 and 10,000 boilers: twin_core's compiled exact
discretization, a plain numpy RK4 (vectorized over boilers), scipy's solve_ivp looping
over boilers at an accuracy matched to ours, and PySD running a Vensim model of the same
equations. All are measured in this run, so the ratios hold on a noisy machine. Then the
wall time of one paper scenario run (40,000 steps at dt = 0.01 s).

Accuracy is the largest |φK − reference| on a 1 s grid, the reference being a
tight-tolerance solve_ivp of the continuous closed loop. twin_core's governors are
sampled at dt, as a digital governor is; that, not the plant (stepped exactly), is its
difference from the continuous reference.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from bench import peers  # noqa: E402
from twin_core.model.scenario import Scenario, builtin  # noqa: E402
from twin_core.model.simulate import simulate  # noqa: E402

GRID = np.arange(0.0, 400.0001, 1.0)


def best_of(fn: Callable[[], object], repeat: int) -> float:
    """The fastest of ``repeat`` timed calls [s]."""
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return min(times)


def paper(duration_s: float = 400.0, output_dt_s: float | None = None) -> Scenario:
    return builtin("paper").model_copy(
        update={"duration_s": duration_s, "output_dt_s": output_dt_s}
    )


def error_of(t_s: np.ndarray, phi_k: np.ndarray, ref: np.ndarray) -> float:
    return float(np.abs(peers.sample_at(t_s, phi_k, GRID) - ref).max())


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="smaller fleets and fewer repeats")
    args = ap.parse_args()
    repeat = 2 if args.quick else 3
    big = 1_000 if args.quick else 10_000
    ref = peers.reference_fine(GRID)["phi_k"]

    # accuracies on the paper scenario, one boiler
    tr = simulate(paper())  # also compiles (cached) the kernel
    ours_err = error_of(tr.time_s, tr["phi_k"][:, 0], ref)
    rk4 = peers.rk4_fleet(1, 0.01)
    rk4_err = error_of(rk4["t_s"], rk4["phi_k"][:, 0], ref)
    rtol, ivp_err = 1e-3, np.inf
    for rtol in (1e-3, 1e-4, 1e-5, 1e-6, 1e-7, 1e-8):  # loosest that is at least as accurate
        ivp = peers.solve_ivp_fleet(1, rtol=rtol, atol=rtol * 1e-3, t_eval_dt=1.0)
        ivp_err = error_of(ivp["t_s"], ivp["phi_k"][:, 0], ref)
        if ivp_err <= ours_err:
            break

    rows: list[tuple[str, int, float, float, str]] = []  # engine, fleet, steps/s, error, note

    def add(
        engine: str, fleet: int, duration: float, seconds: float, err: float, note: str
    ) -> None:
        rows.append((engine, fleet, fleet * duration / 0.01 / seconds, err, note))

    for fleet in (1, 100, big):
        duration = 400.0 if fleet <= 100 else 40.0
        s = paper(duration, output_dt_s=1.0)
        sec = best_of(lambda s=s, fleet=fleet: simulate(s, batch=fleet), repeat)
        add("twin_core (exact, numba)", fleet, duration, sec, ours_err, f"{duration:g} s")
    for fleet in (1, 100, big):
        duration = 400.0 if fleet == 1 else (40.0 if fleet <= 100 else 4.0)
        sec = best_of(lambda f=fleet, d=duration: peers.rk4_fleet(f, 0.01, d, record_every=100), 1)
        add("numpy RK4 dt=0.01", fleet, duration, sec, rk4_err, f"{duration:g} s")
    for fleet in (1, 100) if args.quick else (1, 100, big):
        n = fleet
        sec = best_of(
            lambda n=n: peers.solve_ivp_fleet(n, rtol=rtol, atol=rtol * 1e-3, t_eval_dt=1.0), 1
        )
        add(f"scipy solve_ivp RK45 rtol={rtol:g}, loop", fleet, 400.0, sec, ivp_err, "400 s")
    model, load_s = peers.load_pysd_model()
    res, _, pysd_s = peers.pysd_paper(0.01, model=model)
    pysd_err = error_of(res["t_s"], res["phi_k"][:, 0], ref)
    add("PySD (Vensim model, Euler dt=0.01)", 1, 400.0, pysd_s, pysd_err, f"+{load_s:.2f} s load")

    ours = {f: r[2] for r in rows if r[0].startswith("twin_core") for f in [r[1]]}
    print("\nboiler-steps per second, paper closed loop (dt = 0.01 s)\n")
    print(
        f"{'engine':42s} {'fleet':>6s} {'boiler-steps/s':>15s} {'vs twin_core':>13s} "
        f"{'|dphi_k| vs ref':>16s}  note"
    )
    for engine, fleet, rate, err, note in rows:
        ratio = rate / ours[fleet]
        print(f"{engine:42s} {fleet:6d} {rate:15.3e} {ratio:13.4f} {err:16.1e}  {note}")

    # wall time of one paper scenario run
    warm = best_of(lambda: simulate(paper()), 5)
    cold_code = (
        "import time; t=time.perf_counter();"
        "from twin_core.model.scenario import builtin;"
        "from twin_core.model.simulate import simulate;"
        "t1=time.perf_counter(); simulate(builtin('paper')); t2=time.perf_counter();"
        "print(t1-t, t2-t1)"
    )
    out = subprocess.run(
        [sys.executable, "-c", cold_code], capture_output=True, text=True, check=True
    )
    imp_s, cold_s = (float(v) for v in out.stdout.split())
    print("\none paper scenario run (40,000 steps at dt = 0.01 s, every step kept)\n")
    print(f"  twin_core, warm (best of 5):            {warm * 1e3:8.1f} ms")
    print(f"  twin_core, first call in a new process: {cold_s * 1e3:8.1f} ms", end="")
    print(f"  (+{imp_s * 1e3:.0f} ms imports)")
    print(f"  PySD run (model already loaded):        {pysd_s * 1e3:8.1f} ms", end="")
    print(f"  (+{load_s * 1e3:.0f} ms load)")
    print(f"  PySD / twin_core warm:                  {pysd_s / warm:8.0f} x")
    print(f"  PySD / twin_core first call:            {pysd_s / cold_s:8.1f} x")


if __name__ == "__main__":
    main()
