"""Voyage store benchmark: bytes per boiler-hour, CPU per sample at 1,000 boilers, and a
day of one boiler queried at 1-minute resolution.

    .venv/bin/python bench/store.py            # about 17 minutes at a load of 10 on 2 cores
    .venv/bin/python bench/store.py --quick    # 200 boilers, about 5 minutes

1. Content. The simulator's fleet (services.sensors.service.build: a voyage's demand,
   sensor noise and quantization) runs through the twin as the service runs it
   (``FleetTwin``: offer every step's samples, advance, a state of every boiler updated,
   a forecast of the fleet every second of sensor time), for ``--gen-boilers`` boilers
   over ``--seconds`` of sensor time. The rows the twin's store gets (samples with
   verdicts, states, forecasts) are kept, and so are the bus documents it publishes
   (TwinState, Forecast: services/twin/publishing.py).
2. Size. Those rows written by ``TwinStore`` into a store (compacted per partition, as
   at the end of a run), and the same states and forecasts as the ndjson recorder's lines
   (services/recorder: one line per document), per boiler-hour.
3. Write cost at 1,000 boilers. The captured rows tiled to ``--boilers`` boilers (each
   boiler a copy of one generated boiler, in its own partition), for ``--write-seconds``
   of sensor time: the CPU of ``TwinStore``'s calls on the twin's threads, and of the
   writer (Arrow tables, Parquet, zstd), run on this thread to count it, per sample taken
   in. Against it, in the same run, the recorder ashore taking the same fleet's state and
   forecast documents: ndjson only, and ndjson with ``--store`` (services.store.bus).
4. Query. A day of one boiler's samples (the generated boiler's, repeated to 24 h) in
   one file (a compacted day) and in one file per 10 s flush (a day the writer never
   compacted); the per-minute mean, min and max of the drum pressure through DuckDB
   (``VoyageStore``), the first query on a fresh connection and the median of 5 after.

Nothing here asserts; it prints a table (bench/README.md).
"""

from __future__ import annotations

import argparse
import dataclasses
import itertools
import shutil
import statistics
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np
import orjson

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from services.bus import BoilerId  # noqa: E402
from services.recorder.service import Recorder  # noqa: E402
from services.recorder.settings import RecorderSettings  # noqa: E402
from services.sensors.service import build  # noqa: E402
from services.sensors.settings import SensorSettings  # noqa: E402
from services.store import RunInfo, StoreWriter, VoyageStore, new_run_id  # noqa: E402
from services.store.twin import TwinStore  # noqa: E402
from services.store.writer import FLUSH_EVERY_S  # noqa: E402
from services.twin.publishing import (  # noqa: E402
    FORECAST_SIGNALS,
    Crossings,
    forecast_documents,
    state_documents,
)
from twin_core.plant.onboard import fleet_step  # noqa: E402
from twin_core.twin.estimation import Estimate  # noqa: E402
from twin_core.twin.fleet import FleetTwin, TwinConfig  # noqa: E402
from twin_core.twin.forecast import engineering_bands  # noqa: E402

QUERY = """
SELECT floor(t_s / 60) AS minute, avg(value) AS mean, min(value) AS lo, max(value) AS hi
FROM samples
WHERE vessel = 'aurora' AND boiler = 'b1' AND date = DATE '2027-01-01'
  AND signal = 'drum_pressure'
GROUP BY minute ORDER BY minute
"""
DAY_WALL_S = 1_798_761_600.0  # 2027-01-01T00:00:00Z: a day not over while the bench runs


@dataclasses.dataclass
class Captured:
    """What a twin of ``boilers`` gave its store, call by call, and its bus documents."""

    boilers: int
    seconds: float
    calls: list[tuple[str, tuple[Any, ...]]]
    state_docs: list[tuple[int, bytes]]
    forecast_docs: list[tuple[int, bytes]]


def generate(boilers: int, seconds: float) -> Captured:
    """The simulator's fleet through the twin, every store call and document kept."""
    setup = build(SensorSettings(boilers=boilers, duration_s=seconds, seed=7, demand="voyage"))
    fleet, fs, rng = setup.fleet, setup.state, setup.noise_rng
    twin = FleetTwin(boilers, TwinConfig(model="seed"))
    calls: list[tuple[str, tuple[Any, ...]]] = []
    sdocs: list[tuple[int, bytes]] = []
    fdocs: list[tuple[int, bytes]] = []
    next_fc = 0.0
    for _ in range(round(seconds / fleet.dt_s)):
        fs, s = fleet_step(fleet, fs, rng, setup.faults)
        b, j = np.nonzero(s.emitted)
        if not len(b):
            continue
        t, q, v = np.full(len(b), s.t_s), s.seq[b, j], s.value[b, j]
        src, ep = np.zeros(len(b), dtype=np.int64), np.ones(len(b), dtype=np.int64)
        codes = twin.offer_many(b, j, t, q, v, src, ep)
        calls.append(("samples", ((b, j, t, q, v, src, ep), codes)))
        upd = twin.advance()
        calls.append(("advanced", ()))
        due = upd.boilers[twin.initialized[upd.boilers]]
        if len(due):
            e = twin.estimate(due)
            eng = twin.engineering(e, due)
            status, ages = twin.quality()
            st = [status[i] for i in due]
            calls.append(("states", (twin.state.t_s[due].copy(), due, e, eng, st)))
            docs = state_documents(
                twin.state.t_s[due], twin.model, np.arange(len(due)), e, eng, st, ages[due]
            )
            sdocs += list(zip(due.tolist(), docs, strict=True))
        if s.t_s >= next_fc and twin.forecastable.any():
            next_fc = s.t_s + 1.0
            idx = np.flatnonzero(twin.forecastable)
            fc = twin.forecast(idx)
            bands = engineering_bands(fc, twin.model, twin.rating)
            calls.append(("forecasts", (fc, bands, idx)))
            docs = forecast_documents(fc, twin.model, twin.rating, twin.limits, idx, bands)
            fdocs += list(zip(idx.tolist(), docs, strict=True))
    return Captured(boilers, seconds, calls, sdocs, fdocs)


def _tile(x: np.ndarray, reps: int, axis: int = 0) -> np.ndarray:
    shape = [1] * x.ndim
    shape[axis] = reps
    return np.tile(x, shape)


def replay_calls(cap: Captured, store: TwinStore, reps: int, seconds: float) -> int:
    """The captured calls, each boiler's rows repeated ``reps`` times as other boilers,
    up to ``seconds`` of sensor time; the samples taken in."""
    g, samples = cap.boilers, 0
    shift = (np.arange(reps) * g)[:, None]
    for kind, args in cap.calls:
        if kind == "samples":
            (b, j, t, q, v, src, ep), codes = args
            if t[0] > seconds:
                break
            bb = (b[None, :] + shift).reshape(-1)
            rest = [_tile(a, reps) for a in (j, t, q, v, src, ep)]
            store.samples((bb, *rest), _tile(codes, reps), {0: "bench"})
            samples += len(bb)
        elif kind == "advanced":
            store.advanced()
        elif kind == "states":
            t, due, e, eng, st = args
            dd = (due[None, :] + shift).reshape(-1)
            ee = Estimate(e.names, _tile(e.mean, reps), _tile(e.cov, reps))
            eng2 = {k: (_tile(m, reps), _tile(s, reps)) for k, (m, s) in eng.items()}
            store.states(_tile(t, reps), dd, "seed", ee, eng2, st * reps)
        else:
            fc, bands, idx = args
            ii = (idx[None, :] + shift).reshape(-1)
            f2 = dataclasses.replace(
                fc,
                t0_s=_tile(fc.t0_s, reps),
                mean=_tile(fc.mean, reps, 1),
                std=_tile(fc.std, reps, 1),
                crossings=(),
                demand_psd=None if fc.demand_psd is None else _tile(fc.demand_psd, reps),
            )
            b2 = {k: tuple(_tile(a, reps, 1) for a in v) for k, v in bands.items()}
            store.forecasts(f2, b2, FORECAST_SIGNALS, ii, Crossings(f2, [], ii))
    return samples


def size(cap: Captured, root: Path, forecast_every_s: float) -> dict[str, float]:
    """Bytes per boiler-hour: the twin's store per kind, and the ndjson recorder's lines."""
    writer = StoreWriter(root / "store", RunInfo(new_run_id(), "bench"), background=False)
    names = [BoilerId("aurora", f"b{i + 1}") for i in range(cap.boilers)]
    replay_calls(cap, TwinStore(writer, names, forecast_every_s), 1, 1e18)
    writer.close()
    hours = cap.boilers * cap.seconds / 3600.0
    out = {
        kind: sum(f.stat().st_size for f in (root / "store" / kind).rglob("*.parquet")) / hours
        for kind in ("samples", "states", "forecasts")
    }
    head = len(orjson.dumps({"key": "fleet/aurora/b1/twin/state", "received_unix_s": 1.797e9}))
    out["ndjson_states"] = sum(len(d) + head + 8 for _, d in cap.state_docs) / hours
    out["ndjson_forecasts"] = sum(len(d) + head + 8 for _, d in cap.forecast_docs) / hours
    return out


def write_cost(
    cap: Captured, root: Path, boilers: int, seconds: float, forecast_every_s: float
) -> dict[str, float]:
    """CPU of the twin's store at ``boilers`` boilers: the calls, and the writer's work."""
    reps = boilers // cap.boilers
    writer = StoreWriter(
        root / "w", RunInfo(new_run_id(), "bench"), background=False, flush_rows=10**12
    )
    names = [BoilerId("aurora", f"b{i + 1}") for i in range(reps * cap.boilers)]
    store = TwinStore(writer, names, forecast_every_s)
    flush_cpu, calls_cpu, samples = 0.0, 0.0, 0
    step = FLUSH_EVERY_S  # a flush per minute of sensor time, as the writer's thread does
    for k in range(int(np.ceil(seconds / step))):
        c0 = time.process_time()
        window = _window(cap.calls, k * step, min((k + 1) * step, seconds))
        sub = dataclasses.replace(cap, calls=window)
        samples += replay_calls(sub, store, reps, 1e18)
        c1 = time.process_time()
        writer.flush()
        c2 = time.process_time()
        calls_cpu += c1 - c0
        flush_cpu += c2 - c1
    c0 = time.process_time()
    writer.close()
    flush_cpu += time.process_time() - c0
    return {
        "samples": samples,
        "calls_us": 1e6 * calls_cpu / samples,
        "writer_us": 1e6 * flush_cpu / samples,
    }


def _window(
    calls: list[tuple[str, tuple[Any, ...]]], t0: float, t1: float
) -> list[tuple[str, tuple[Any, ...]]]:
    """The calls whose sensor time falls in [t0, t1)."""
    out, now = [], 0.0
    for kind, args in calls:
        if kind == "samples":
            now = float(args[0][2][0])
        elif kind == "states":
            now = float(args[0][0])
        elif kind == "forecasts":
            now = float(args[0].t0_s[0])
        if t0 <= now < t1:
            out.append((kind, args))
    return out


KEYS = {"states": "state", "forecasts": "forecast"}


class _Sample:
    """A zenoh sample as the recorder reads one (key, payload, encoding, no source)."""

    class _Payload:
        def __init__(self, data: bytes) -> None:
            self.data = data

        def to_bytes(self) -> bytes:
            return self.data

    def __init__(self, key: str, data: bytes) -> None:
        self.key_expr, self.payload = key, self._Payload(data)
        self.encoding, self.source_info = "application/json", None


def recorder_cost(
    cap: Captured, root: Path, boilers: int, seconds: float, store: bool
) -> dict[str, float]:
    """CPU per document of the recorder ashore taking ``boilers`` boilers' states and
    forecasts for ``seconds``: ndjson only, or with its store too."""
    settings = RecorderSettings(out=root / "ndjson", store=(root / "store") if store else None)
    rec = Recorder(settings, out=sys.stderr)
    reps = boilers // cap.boilers
    docs = [("states", i, d) for i, d in cap.state_docs] + [
        ("forecasts", i, d) for i, d in cap.forecast_docs
    ]
    docs.sort(
        key=lambda x: (
            orjson.loads(x[2]).get("t_s") if x[0] == "states" else orjson.loads(x[2])["issued_t_s"]
        )
    )
    limit = [(k, i, d) for k, i, d in docs if _doc_t(k, d) < seconds]
    samples = [
        (
            k,
            _Sample(f"fleet/aurora/b{i + 1 + r * cap.boilers}/twin/{KEYS[k]}", d),
        )
        for k, i, d in limit
        for r in range(reps)
    ]
    c0 = time.process_time()
    for n, (kind, sample) in enumerate(samples):
        rec._take(kind, sample)  # type: ignore[arg-type]
        if n % 20_000 == 0:
            rec.flush()
    rec.flush()
    rec._close_files()
    if rec.store is not None:
        rec.store.close()
    cpu = time.process_time() - c0
    return {"documents": len(samples), "us_per_doc": 1e6 * cpu / len(samples)}


def _doc_t(kind: str, doc: bytes) -> float:
    d = orjson.loads(doc)
    return float(d["t_s"] if kind == "states" else d["issued_t_s"])


def query_day(cap: Captured, root: Path) -> list[dict[str, float]]:
    """A day of boiler 0's samples written as the twin would, a flush a minute: the
    query's times on the day's files as the writer keeps them while the day goes on
    (compacted by level), and on the one file of the day once it is over."""
    writer = StoreWriter(root, RunInfo(new_run_id(), "bench"), background=False, flush_rows=10**12)
    chunks = [a for k, a in cap.calls if k == "samples"]
    b = np.concatenate([c[0][0] for c in chunks])
    j, t, _, v = (np.concatenate([c[0][i] for c in chunks])[b == 0] for i in range(1, 5))
    reps = int(np.ceil(86_400.0 / cap.seconds))
    t_day = np.concatenate([t + r * cap.seconds for r in range(reps)])
    keep = t_day < 86_400.0
    t_day, j_day, v_day = t_day[keep], np.tile(j, reps)[keep], np.tile(v, reps)[keep]
    store = TwinStore(writer, [BoilerId("aurora", "b1")])
    cut = np.searchsorted(t_day, np.arange(0.0, 86_400.0 + 1, FLUSH_EVERY_S))
    zeros = np.zeros(len(t_day), dtype=np.int64)
    for a, z in itertools.pairwise(cut.tolist()):
        if z > a:
            taken = (
                zeros[a:z],
                j_day[a:z],
                t_day[a:z],
                np.arange(a, z),
                v_day[a:z],
                zeros[a:z],
                zeros[a:z] + 1,
            )
            store.samples(taken, zeros[a:z], {0: "bench"}, wall_s=DAY_WALL_S + float(t_day[a]))
            writer.flush()
    out = [_timed(root, len(t_day))]
    writer.close()
    out.append(_timed(root, len(t_day)))
    return out


def _timed(root: Path, samples: int) -> dict[str, float]:
    files = len(list((root / "samples").rglob("*.parquet")))
    t0 = time.perf_counter()
    vs = VoyageStore(root)
    rows = vs.query(QUERY).num_rows
    cold = time.perf_counter() - t0
    warm = []
    for _ in range(5):
        t0 = time.perf_counter()
        vs.query(QUERY)
        warm.append(time.perf_counter() - t0)
    vs.close()
    return {
        "samples": samples,
        "files": files,
        "rows": rows,
        "cold_ms": 1e3 * cold,
        "warm_ms": 1e3 * statistics.median(warm),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--boilers", type=int, default=1000)
    ap.add_argument("--gen-boilers", type=int, default=4)
    ap.add_argument("--seconds", type=float, default=600.0)
    ap.add_argument("--write-seconds", type=float, default=60.0)
    args = ap.parse_args()
    if args.quick:
        args.seconds, args.write_seconds, args.boilers = 120.0, 60.0, 200
    tmp = Path(tempfile.mkdtemp(prefix="bench-store-"))
    try:
        t0 = time.perf_counter()
        cap = generate(args.gen_boilers, args.seconds)
        took = time.perf_counter() - t0
        print(
            f"generated {args.gen_boilers} boilers x {args.seconds:g} s of sensor time "
            f"in {took:.1f} s"
        )
        print("\nbytes per boiler-hour (the twin's store, compacted; ndjson: the recorder's lines)")
        for every in (0.0, 10.0):
            sz = size(cap, tmp / f"size{every:g}", every)
            total = sz["samples"] + sz["states"] + sz["forecasts"]
            print(
                f"  forecasts kept every {every:g} s (0: all): "
                f"samples {sz['samples'] / 1e6:.2f} MB, "
                f"states {sz['states'] / 1e6:.2f} MB, forecasts {sz['forecasts'] / 1e6:.2f} MB; "
                f"all {total / 1e6:.2f} MB"
            )
        print(
            f"  the recorder's ndjson: states {sz['ndjson_states'] / 1e6:.2f} MB, forecasts (all) "
            f"{sz['ndjson_forecasts'] / 1e6:.2f} MB"
        )
        for every in (10.0, 0.0):
            wc = write_cost(cap, tmp / f"write{every:g}", args.boilers, args.write_seconds, every)
            print(
                f"\nwrite cost at {args.boilers} boilers, {args.write_seconds:g} s of sensor time, "
                f"forecasts kept every {every:g} s ({int(wc['samples'])} samples, with their "
                "states and forecasts), CPU per sample:"
            )
            share = (wc["calls_us"] + wc["writer_us"]) * 38 * args.boilers / 1e6
            print(
                f"  twin's calls {wc['calls_us']:.2f} us, writer {wc['writer_us']:.2f} us: "
                f"{share:.2f} of a core at 38 samples/s per boiler"
            )
        ashore = max(args.boilers // 5, args.gen_boilers)
        print(
            f"\nthe recorder ashore, {ashore} boilers' states and every forecast over "
            f"{args.write_seconds:g} s of sensor time:"
        )
        for with_store in (False, True):
            shutil.rmtree(tmp / "rec", ignore_errors=True)
            rc = recorder_cost(cap, tmp / "rec", ashore, args.write_seconds, with_store)
            label = "ndjson + store" if with_store else "ndjson only"
            print(
                f"  {label:<15} {rc['us_per_doc']:.1f} us CPU per document ({int(rc['documents'])})"
            )
        print("\na day of one boiler, per-minute mean/min/max of the drum pressure (DuckDB):")
        for label, qd in zip(
            ("while the day goes on", "the day over"), query_day(cap, tmp / "day"), strict=True
        ):
            print(
                f"  {label:<22} {int(qd['files']):3d} files, {int(qd['samples'])} samples: "
                f"first {qd['cold_ms']:.0f} ms, then {qd['warm_ms']:.0f} ms "
                f"({int(qd['rows'])} minutes)"
            )
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    main()
