"""twin_core.twin.step: the pure step of the twin, and FleetTwin held to it.

As filterpy tests its KalmanFilter class against its procedural form: on a seeded voyage
with faults, the holder and the functions, fed the same samples the same way, reach the
same state (array for array), the same updates and the same alarm transitions.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Iterator, Mapping
from typing import Any

import numpy as np
import pytest

from services.sensors.service import build
from services.sensors.settings import SensorSettings, parse_fault_spec
from twin_core.plant.onboard import fleet_step
from twin_core.twin import step as ts
from twin_core.twin.alarms import AlarmError
from twin_core.twin.fleet import FleetTwin
from twin_core.twin.stream import StreamAligner

N = 4
CONFIG = ts.TwinConfig(lateness_s=0.15, horizon_s=60.0)
"""A lateness window of one scan and a half: samples wait in the aligner between calls,
and a release can hold two times of a boiler (two rounds)."""

FAULTS = (
    "bias:level_b,start=3,magnitude=-300,boiler=b2",
    "stuck:drum_pressure,start=3,boiler=b3",
    "nan:level_a,start=6,end=9,boiler=b4",
)


def _leaves(x: object, path: str = "") -> Iterator[tuple[str, object]]:
    """Every leaf of a state, by path: arrays copied, so a later change to one shows."""
    if isinstance(x, np.ndarray):
        yield path, x.copy()
    elif dataclasses.is_dataclass(x) and not isinstance(x, type):
        for f in dataclasses.fields(x):
            yield from _leaves(getattr(x, f.name), f"{path}.{f.name}")
    elif isinstance(x, StreamAligner):
        for name, v in sorted(vars(x).items()):
            yield from _leaves(v, f"{path}.{name}")
    elif isinstance(x, Mapping):
        yield f"{path}.keys", sorted(x, key=repr)
        for k in sorted(x, key=repr):
            yield from _leaves(x[k], f"{path}[{k!r}]")
    elif isinstance(x, list | tuple):
        yield f"{path}.len", len(x)
        for i, v in enumerate(x):
            yield from _leaves(v, f"{path}[{i}]")
    else:
        yield path, x


def assert_same(a: object, b: object) -> None:
    """a and b alike leaf for leaf: arrays of one dtype and shape, equal (NaN = NaN)."""
    la, lb = list(_leaves(a)), list(_leaves(b))
    assert [p for p, _ in la] == [p for p, _ in lb]
    for (path, x), (_, y) in zip(la, lb, strict=True):
        if isinstance(x, np.ndarray):
            assert isinstance(y, np.ndarray) and x.dtype == y.dtype, path
            assert np.array_equal(x, y, equal_nan=x.dtype.kind in "fc"), path
        else:
            assert x == y, path


def _drains(seconds: float, seed: int = 4) -> Iterator[tuple[int, ts.Samples]]:
    """A seeded voyage of N boilers with the FAULTS, scan by scan, each scan cut in
    drains as a service's queue cuts it: whole, or a few boilers then the rest."""
    faults = tuple(parse_fault_spec(f) for f in FAULTS)
    setup = build(SensorSettings(boilers=N, duration_s=seconds, seed=seed, faults=faults))
    fleet, state, rng = setup.fleet, setup.state, setup.noise_rng
    for k in range(round(seconds / fleet.dt_s)):
        state, s = fleet_step(fleet, state, rng, setup.faults)
        rows, cols = np.nonzero(s.emitted)
        # cut at 0 (whole), 1 (a round of one boiler: its rows stepped alone) or 3 boilers
        cut = (0, 1, 3)[k % 3]
        for part in (rows < cut, rows >= cut) if cut else (rows >= 0,):
            r, c = rows[part], cols[part]
            if len(r):
                yield k, ts.Samples(r, c, np.full(len(r), s.t_s), s.seq[r, c], s.value[r, c])


def _lockstep(seconds: float) -> tuple[FleetTwin, ts.TwinState, list[Any]]:
    """The holder and the functions fed alike, deferring diagnostics as the service does;
    every few scans a forecast's crossings are taken in, and the first alarm raised is
    acknowledged. Checked equal after every call; what each call returned."""
    twin = FleetTwin(N, CONFIG)
    p = twin.params
    state = ts.initial_state(p)
    assert_same(twin.value, state)
    seen: list[Any] = []
    acked = False
    for k, samples in _drains(seconds):
        # now and then a drain comes twice (duplicates), or two scans before a round
        for _ in range(2 if k % 30 == 7 else 1):
            codes = twin.offer_many(
                samples.boiler, samples.signal, samples.t_s, samples.seq, samples.value
            )
            state, pure_codes = ts.offer(state, samples, p)
            assert np.array_equal(codes, pure_codes)
        if k % 40 == 19:
            continue
        upd = twin.advance(defer_diagnostics=True)
        state, pure_upd = ts.advance(state, p, defer_diagnostics=True)
        assert_same(upd, pure_upd)
        seen.append(upd)
        if k % 2:
            trs = twin.diagnose_pending()
            state, pure_trs = ts.diagnose_pending(state, p)
            assert trs == pure_trs
            seen.append(trs)
        if k % 50 == 49 and twin.initialized.all():
            fc = twin.forecast()
            assert_same(fc, ts.forecast(state, p))
            idx = np.arange(N)
            twin.set_crossings(fc, idx)
            state = ts.set_crossings(state, p, fc, idx)
        raised = [tr for u in seen if isinstance(u, ts.Update) for tr in u.transitions]
        if not acked and raised:
            first = raised[0]
            tr = twin.command(first.boiler, first.alarm, "ack", "op", "seen")
            state, pure_tr = ts.command(state, p, first.boiler, first.alarm, "ack", "op", "seen")
            assert tr == pure_tr
            seen.append(tr)
            acked = True
        assert_same(twin.value, state)
    return twin, state, seen


def test_the_holder_and_the_functions_reach_the_same_states_updates_and_alarms() -> None:
    twin, state, seen = _lockstep(25.0)
    updates = [u for u in seen if isinstance(u, ts.Update)]
    alarms = {tr.alarm for u in updates for tr in u.transitions}
    alarms |= {tr.alarm for trs in seen if isinstance(trs, tuple) for tr in trs}
    # what the run went through: faults raised alarms, an operator acknowledged one,
    # rounds of a few boilers and releases of two times, unusable samples
    assert {"LALL_B", "PT_STUCK"} <= alarms, alarms
    assert any(getattr(s, "cause", None) == "ack" for s in seen)
    assert any(u.rounds > 1 for u in updates)
    assert twin.aligner.counts["duplicate"] > 0
    assert any(0 < len(u.boilers) <= ts.ROWS_STEPPED_ALONE * N for u in updates)
    assert state.counters.unusable > 0 and state.counters.diagnosed > 0
    assert state.aligner.pending > 0  # the lateness window holds samples at the end
    assert twin.status() == ts.quality(state, twin.params)[0]
    assert_same(twin.estimate(np.array([2, 0])), ts.estimate(state, twin.params, np.array([2, 0])))


@pytest.fixture(scope="module")
def midway() -> tuple[ts.TwinParams, ts.TwinState, ts.Samples]:
    """The functions' state after 12 s of the faulty voyage (a round's diagnostics
    waiting, samples in the lateness window), and the next drain's samples."""
    p = ts.twin_params(N, CONFIG)
    state = ts.initial_state(p)
    drains = _drains(13.0)
    for k, samples in drains:
        if k == 120:
            return p, state, samples
        state, _ = ts.step(state, samples, p, defer_diagnostics=True)
    raise AssertionError("the voyage ended early")


def test_the_pure_step_leaves_its_state_as_it_was(
    midway: tuple[ts.TwinParams, ts.TwinState, ts.Samples],
) -> None:
    p, state, samples = midway
    assert state.pending is not None and state.aligner.pending > 0
    before = list(_leaves(state))
    one, upd1 = ts.step(state, samples, p)
    two, upd2 = ts.step(state, samples, p)
    assert_same(one, two)
    assert_same(upd1, upd2)
    assert upd1.samples > 0 and upd1.transitions == upd2.transitions
    assert_same(before, list(_leaves(state)))
    # and every other function likewise
    ts.set_crossings(state, p, ts.forecast(state, p), np.arange(N))
    ts.diagnose_pending(state, p)
    ts.quality(state, p)
    assert_same(before, list(_leaves(state)))


def test_an_alarm_command_through_the_functions_equals_the_holders() -> None:
    twin, state, _ = _lockstep(8.0)
    p = twin.params
    raised = np.argwhere(state.bank.published() == 1)  # unack
    assert len(raised), "the faults raised no alarm yet"
    b, a = (int(x) for x in raised[0])
    tag = p.table.defs[a].tag
    tr = twin.command(b, tag, "shelve", "op", "known fault", 60.0)
    state, pure_tr = ts.command(state, p, b, tag, "shelve", "op", "known fault", 60.0)
    assert tr == pure_tr and tr.state == "shelved"
    assert_same(twin.value, state)
    # refused alike, and nothing changes
    with pytest.raises(AlarmError) as held:
        twin.command(b, tag, "shelve", "op", None, 60.0)
    with pytest.raises(AlarmError) as pure:
        ts.command(state, p, b, tag, "shelve", "op", None, 60.0)
    assert str(held.value) == str(pure.value)
    assert_same(twin.value, state)


def test_the_api_docs_what_if_answers_alike_at_steps_2_and_20(
    midway: tuple[ts.TwinParams, ts.TwinState, ts.Samples],
) -> None:
    """docs/api.md's what-if (the steam valve at 40 % now, 80 % from 30 s, 60 s ahead) at
    output steps 2 and 20 s: the same values where their times coincide (before the
    forecast had its own step the level at step 20 swung 2 → −83 → 103 → −165 mm); and a
    feed trip's limit crossings alike at both steps, sought at every governor sample."""
    p, state, _ = midway
    plan = {"steam_valve": ((0.0, 30.0), (40.0, 80.0))}
    idx = np.arange(N)
    fine = ts.forecast(state, p, idx, horizon_s=60.0, step_s=2.0, plan=plan)
    coarse = ts.forecast(state, p, idx, horizon_s=60.0, step_s=20.0, plan=plan)
    np.testing.assert_allclose(coarse.lead_s, [0.0, 20.0, 40.0, 60.0])
    np.testing.assert_allclose(coarse.mean, fine.mean[::10], rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(coarse.std, fine.std[::10], rtol=1e-9, atol=1e-12)
    # and a what-if that crosses limits: the feed valve closed now
    trip = {"feed_valve": ((0.0,), (0.0,))}
    fine = ts.forecast(state, p, idx, horizon_s=60.0, step_s=2.0, plan=trip)
    coarse = ts.forecast(state, p, idx, horizon_s=60.0, step_s=20.0, plan=trip)
    assert len(coarse.crossings) == len(fine.crossings) > 0
    crossed = 0
    for a, b in zip(coarse.crossings, fine.crossings, strict=True):
        assert a.limit.name == b.limit.name
        for f in ("mean_s", "early_s", "late_s"):
            np.testing.assert_array_equal(getattr(a, f), getattr(b, f), err_msg=a.limit.name)
        # found between the reported times too: not only at 0, 20, 40, 60 s
        crossed += int(np.count_nonzero(~np.isnan(a.mean_s) & (a.mean_s % 20.0 > 0.5)))
    assert crossed > 0


def test_a_transmitter_at_its_range_end_is_named_by_range_and_left_out() -> None:
    """Level transmitter B biased by +700 mm reads +500 mm, its range end, clipped: the
    twin raises LT_B_RANGE (not BAD: the value is there), the estimate does not take the
    reading (the level stays with A, near its set point), and counts it unusable."""
    fault = parse_fault_spec("bias:level_b,start=3,magnitude=700,boiler=b1")
    setup = build(SensorSettings(boilers=1, duration_s=40.0, seed=9, faults=(fault,)))
    fleet, state, rng = setup.fleet, setup.state, setup.noise_rng
    twin = FleetTwin(1, CONFIG)
    raised = []
    for _ in range(round(30.0 / fleet.dt_s)):
        state, s = fleet_step(fleet, state, rng, setup.faults)
        rows, cols = np.nonzero(s.emitted)
        n = len(rows)
        twin.offer_many(rows, cols, np.full(n, s.t_s), s.seq[rows, cols], s.value[rows, cols])
        raised += [tr.alarm for tr in twin.advance().transitions if tr.is_activation]
    assert "LT_B_RANGE" in raised and "LT_B_BAD" not in raised
    level_mean, _ = twin.engineering(twin.estimate())["drum_level"]
    assert abs(float(level_mean[0])) < 30.0
    assert twin.value.counters.unusable > 0


def test_a_known_pressure_offset_is_taken_off_the_readings() -> None:
    """A transmitter reading 0.5 bar high from the start: a twin told so
    (``pressure_offset_bar``, a calibration's offset) estimates what a twin of a true
    transmitter does and raises the same; one not told believes the reading (an offset
    present from its start is not a fault it can see) and is 0.5 bar high."""
    setup = build(SensorSettings(boilers=1, duration_s=40.0, seed=23))
    fleet, state, rng = setup.fleet, setup.state, setup.noise_rng
    true, told, untold = (
        FleetTwin(1, CONFIG),
        FleetTwin(1, dataclasses.replace(CONFIG, pressure_offset_bar=0.5)),
        FleetTwin(1, CONFIG),
    )
    raised: dict[int, list[str]] = {id(t): [] for t in (true, told, untold)}
    for _ in range(round(30.0 / fleet.dt_s)):
        state, s = fleet_step(fleet, state, rng, setup.faults)
        rows, cols = np.nonzero(s.emitted)
        value = s.value[rows, cols]
        high = value + 0.5 * (cols == 0)  # SIGNALS[0]: drum_pressure
        for twin, v in ((true, value), (told, high), (untold, high)):
            twin.offer_many(rows, cols, np.full(len(rows), s.t_s), s.seq[rows, cols], v)
            raised[id(twin)] += [tr.alarm for tr in twin.advance().transitions if tr.is_activation]
    a, b = true.estimate(), told.estimate()
    assert np.allclose(a.mean, b.mean, rtol=0, atol=1e-9)
    assert np.allclose(a.cov, b.cov, rtol=0, atol=1e-12)
    assert raised[id(told)] == raised[id(true)]
    pressure = [t.engineering(t.estimate())["drum_pressure"][0][0] for t in (true, untold)]
    assert abs(pressure[1] - pressure[0] - 0.5) < 0.02, pressure
