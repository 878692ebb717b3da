"""Replay benchmark: how fast the twin runs again over a recorded voyage, against real time.

    .venv/bin/python bench/replay.py            # about 4 minutes on 2 cores
    .venv/bin/python bench/replay.py --quick    # shorter voyages

For each fleet size, a voyage of the simulated fleet (twin_core.plant.onboard, the
readings `boiler-twin sensors` makes: 10 Hz pressure and levels, 2 Hz valves and steam
flow, one scan of the fleet every 0.1 s) is written as a data logger's CSV; then

1. ``csv``: `replay` of the CSV (through the live intake: each scan's batch documents
   decoded as received from zenoh), writing a store;
2. ``store``: `replay` of that store's run (the path a live run's store takes: offer by
   offer, round by round), with no recording; ``store, fc 10 s``: the same with a
   forecast every 10 s of fleet time instead of the live twin's every 1 s
   (``--set forecast_every_s=10``: predictive alarms then move by up to 10 s);
3. ``core``: in the same run, the core alone over the same rounds (FleetTwin.offer_many
   and advance, no store, no forecast), the floor a replay cannot go below.

Each row prints sensor seconds per wall second (× real time), µs per sample and the
share of the replay's time the core takes. The issue's aims: ≥ 1,000× for one boiler,
≥ 100× for 100 boilers.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.csv as pacsv

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from bench.calibrate import logged  # noqa: E402
from services.sensors.service import build  # noqa: E402
from services.sensors.settings import SensorSettings  # noqa: E402
from services.twin.replay import Overrides, replay  # noqa: E402
from twin_core.model.rating import SIGNALS, UNITS  # noqa: E402
from twin_core.twin.fleet import FleetTwin, TwinConfig  # noqa: E402


def voyage_csv(path: Path, boilers: int, seconds: float, seed: int = 5) -> int:
    """A simulated fleet's voyage as a data logger's CSV; the number of rows."""
    setup = build(SensorSettings(boilers=boilers, seed=seed))
    cols = logged(setup.fleet, setup.state, setup.noise_rng, setup.faults, seconds)
    names = [f"b{i + 1}" for i in range(boilers)]
    b, j = cols["b"], cols["j"]
    signals = [SIGNALS[k] for k in range(len(SIGNALS))]
    table = pa.table(
        {
            "t_s": np.round(cols["t"], 6),
            "vessel": pa.DictionaryArray.from_arrays(np.zeros(len(b), np.int32), ["aurora"]),
            "boiler": pa.DictionaryArray.from_arrays(b.astype(np.int32), names),
            "signal": pa.DictionaryArray.from_arrays(j.astype(np.int32), signals),
            "value": np.round(cols["v"], 4),
            "unit": pa.DictionaryArray.from_arrays(j.astype(np.int32), [UNITS[s] for s in signals]),
            "seq": cols["seq"],
        }
    )
    text = pa.string()
    plain = [(f.name, text if pa.types.is_dictionary(f.type) else f.type) for f in table.schema]
    table = table.cast(pa.schema(plain))
    pacsv.write_csv(table, path)
    return table.num_rows


def core_only(store_samples: Path, boilers: int) -> float:
    """Wall seconds of the core alone over the store's offers and rounds."""
    from services.store import VoyageStore
    from services.twin.replay import batches

    store = VoyageStore(store_samples)
    try:
        run = store.query("SELECT run FROM runs WHERE role = 'replay'").column("run")[0].as_py()
        twin = FleetTwin(boilers, TwinConfig(lateness_s=0.2))
        names = [f"b{i + 1}" for i in range(boilers)]
        offers = list(batches(store, run, "aurora", names, twin.aligner.source_code))
    finally:
        store.close()
    started = time.perf_counter()
    previous = None
    for rnd, _, batch, _ in offers:
        if previous is not None and rnd != previous:
            twin.advance(defer_diagnostics=True)
            if rnd - previous > 1:
                twin.diagnose_pending()
        previous = rnd
        twin.offer_many(*batch)
    twin.advance()
    return time.perf_counter() - started


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true")
    args = parser.parse_args()
    sizes = [(1, 120.0), (10, 60.0), (100, 20.0)] if args.quick else [
        (1, 600.0), (10, 300.0), (100, 120.0), (1000, 20.0)]  # fmt: skip
    print("## Replay speed (× real time: sensor s per wall s)\n")
    print("| boilers | sensor s | samples | csv × | store × | store, fc 10 s × | core × "
          "| store µs/sample | core share |")  # fmt: skip
    print("|---:|---:|---:|---:|---:|---:|---:|---:|---:|")
    quiet = open("/dev/null", "w")  # noqa: SIM115 (the replays' warnings, not the table)
    for n, seconds in sizes:
        with tempfile.TemporaryDirectory() as tmp:
            d = Path(tmp)
            rows = voyage_csv(d / "voyage.csv", n, seconds)
            no_rrd = Overrides(settings={"rrd": None})
            csv_run = replay(d / "voyage.csv", d / "a", overrides=no_rrd, out=quiet)
            store_run = replay(d / "a" / "store", d / "b", overrides=no_rrd, out=quiet)
            sparse = Overrides(settings={"rrd": None, "forecast_every_s": 10.0})
            sparse_run = replay(d / "a" / "store", d / "c", overrides=sparse, out=quiet)
            core_s = core_only(d / "a" / "store", n)
            sim = store_run.sensor_time_s
            print(
                f"| {n:,} | {sim:.0f} | {rows:,} | {csv_run.speed:,.0f} | {store_run.speed:,.0f} "
                f"| {sparse_run.speed:,.0f} | {sim / core_s:,.0f} "
                f"| {store_run.wall_s / rows * 1e6:.1f} "
                f"| {core_s / store_run.wall_s:.2f} |",
                flush=True,
            )
            assert store_run.samples == rows == csv_run.samples, (store_run.samples, rows)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
