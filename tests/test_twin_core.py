"""twin_core.twin.fleet: samples in rounds, per-boiler clocks, status, forecasts of a subset."""

from __future__ import annotations

import functools

import numpy as np
import pytest

from services.sensors.service import build
from services.sensors.settings import SensorSettings, parse_fault_spec
from tests.twin_truth import fed_scans
from twin_core.model.rating import SIGNALS
from twin_core.plant.onboard import fleet_step, true_values
from twin_core.plant.sensors import Samples
from twin_core.twin import diagnostics as dg
from twin_core.twin import step as ts
from twin_core.twin.alarms import Transition
from twin_core.twin.fleet import FleetTwin, TwinConfig

ALL = np.arange(len(SIGNALS))
VALUES = np.array([16.0, 0.0, 0.0, 50.0, 50.0, 50.0, 10.0])
"""A steady reading of each signal, in SIGNALS order."""


def feed(
    twin: FleetTwin, n: int, seconds: float, signals: np.ndarray = ALL, t0: float = 0.0
) -> None:
    for k in range(round(seconds * 10)):
        t = t0 + 0.1 * k
        b = np.repeat(np.arange(n), len(signals))
        j = np.tile(signals, n)
        seq = np.full(len(b), round(t * 10))
        twin.offer_many(b, j, np.full(len(b), t), seq, VALUES[j])
        twin.advance()


def test_the_estimate_tracks_a_simulated_fleet_well_inside_the_sensor_noise() -> None:
    n, seconds = 4, 120.0
    setup = build(SensorSettings(boilers=n, duration_s=seconds, seed=3))
    twin = FleetTwin(n, TwinConfig(lateness_s=0.0))
    errors = []
    scans = fed_scans(twin, setup, round(seconds / setup.fleet.dt_s))
    for k, (read, _, _) in enumerate(scans):
        truth = true_values(setup.fleet, read.plant, read.valve)
        if k > 300:  # after 30 s
            e = twin.engineering(twin.estimate())
            errors.append([e["drum_pressure"][0] - truth[:, 0], e["drum_level"][0] - truth[:, 1]])
    rms = np.sqrt(np.mean(np.square(errors), axis=(0, 2)))
    # measured here: 0.006 bar against 0.024, 0.8 mm against 4.0 (noise and quantization)
    assert rms[0] < 0.5 * twin.sensor_std["drum_pressure"]
    assert rms[1] < 0.5 * twin.sensor_std["level_a"]
    assert twin.status() == ["ok"] * n


def test_each_boiler_keeps_its_own_clock_and_starts_at_its_first_sample() -> None:
    twin = FleetTwin(2, TwinConfig(lateness_s=0.0))
    feed(twin, 1, 2.0)  # only b1
    assert twin.initialized.tolist() == [True, False]
    t_b1 = twin.state.t_s[0]
    # b2 starts later at its own time; b1 does not move
    twin.offer_many(
        np.array([1, 1]),
        np.array([0, 1]),
        np.array([50.0, 50.0]),
        np.array([0, 0]),
        np.array([16.0, 0.0]),
    )
    upd = twin.advance()
    assert upd.boilers.tolist() == [1] and twin.state.t_s.tolist() == [t_b1, 50.0]
    assert twin.status() == ["initializing", "initializing"]


def test_two_times_of_one_boiler_in_one_release_are_two_rounds() -> None:
    twin = FleetTwin(1, TwinConfig(lateness_s=0.0))
    b, j = np.zeros(2, dtype=np.int64), np.zeros(2, dtype=np.int64)
    twin.offer_many(b, j, np.array([0.2, 0.1]), np.array([2, 1]), np.array([16.0, 16.0]))
    upd = twin.advance()
    assert upd.rounds == 2 and upd.samples == 2 and twin.state.t_s[0] == 0.2


def test_status_follows_what_the_estimate_is_built_from() -> None:
    twin = FleetTwin(1, TwinConfig(lateness_s=0.0, stale_after_s=2.0, settle_s=5.0))
    feed(twin, 1, 10.0)
    assert twin.status() == ["ok"]
    feed(twin, 1, 3.0, signals=np.array([0, 3, 4, 5]), t0=10.0)  # levels and flow stop
    assert twin.status() == ["degraded"]
    assert twin.ages()[0, 1] > 2.0
    feed(twin, 1, 3.0, signals=np.array([3, 4, 5]), t0=13.0)  # only the valves
    assert twin.status() == ["stale"]


def test_a_bad_value_counts_but_does_not_move_the_estimate() -> None:
    twin = FleetTwin(1, TwinConfig(lateness_s=0.0))
    feed(twin, 1, 5.0)
    before = twin.estimate().mean.copy()
    last = twin.state.t_s.copy()  # at the time of the last sample: no prediction either
    # the stream's next seq (49 was the last): a seq far ahead would be a seq jump, rejected
    twin.offer_many(np.array([0]), np.array([0]), last, np.array([50]), np.array([np.nan]))
    twin.advance()
    assert twin.counters.unusable == 1
    assert np.allclose(twin.estimate().mean, before)


def test_the_forecast_of_some_boilers_equals_their_rows_of_the_fleet_forecast() -> None:
    n = 5
    setup = build(SensorSettings(boilers=n, duration_s=30.0, seed=1))
    twin = FleetTwin(n, TwinConfig(lateness_s=0.0, horizon_s=120.0))
    for _ in fed_scans(twin, setup, 300):
        pass
    whole = twin.forecast()
    some = twin.forecast([3, 1])
    assert np.allclose(some.mean, whole.mean[:, [3, 1]]) and np.allclose(
        some.std, whole.std[:, [3, 1]]
    )
    for a, b in zip(some.crossings, whole.crossings, strict=True):
        assert np.array_equal(a.mean_s, b.mean_s[[3, 1]], equal_nan=True)
    # a plan holds the steam valve where it says; the other valves stay governed
    plan = twin.forecast([2], plan={"steam_valve": ([0.0, 60.0], [30.0, 90.0])}, step_s=5.0)
    assert plan.assumption == "plan+governors"
    steam = plan["mu_p"][0][:, 0]
    assert np.allclose(steam[plan.lead_s < 60], 0.3) and np.allclose(steam[plan.lead_s >= 60], 0.9)


def test_what_ifs_computed_together_equal_each_computed_alone() -> None:
    twin = FleetTwin(2, TwinConfig(lateness_s=0.0, horizon_s=120.0))
    feed(twin, 2, 10.0)
    p1 = {"steam_valve": ([0.0, 30.0], [40.0, 70.0])}
    p2 = {"steam_valve": ([0.0, 45.0, 90.0], [60.0, 20.0, 50.0])}
    together = twin.forecast([1, 0, 1], plans=[p1, p2, p2])
    for row, (boiler, plan) in enumerate(((1, p1), (0, p2), (1, p2))):
        alone = twin.forecast([boiler], plan=plan)
        assert np.allclose(together.mean[:, row], alone.mean[:, 0])
        assert np.allclose(together.std[:, row], alone.std[:, 0])


def _staggered_run(twin: FleetTwin, seconds: float, groups: int, defer: bool) -> list[object]:
    """A simulated fleet (at 20 s a pressure transmitter biased on b2, a steam leak on
    b5) whose samples reach the twin a group of boilers at a time, as drains of a
    service's queue do; the alarm transitions."""
    n = twin.n
    faults = (
        parse_fault_spec("bias:drum_pressure,start=20,magnitude=1.0,boiler=b2"),
        parse_fault_spec("steam_leak,start=20,magnitude=0.2,boiler=b5"),
    )
    setup = build(SensorSettings(boilers=n, duration_s=seconds, seed=5, faults=faults))
    fleet, state, rng = setup.fleet, setup.state, setup.noise_rng
    transitions: list[object] = []
    for _ in range(round(seconds / fleet.dt_s)):
        state, s = fleet_step(fleet, state, rng, setup.faults)
        for g in range(groups):
            rows, cols = np.nonzero(s.emitted)
            keep = rows % groups == g
            rows, cols = rows[keep], cols[keep]
            twin.offer_many(
                rows, cols, np.full(len(rows), s.t_s), s.seq[rows, cols], s.value[rows, cols]
            )
            upd = twin.advance(defer_diagnostics=defer)
            transitions += [(tr.boiler, tr.alarm, tr.state, tr.t_s) for tr in upd.transitions]
            if defer:
                transitions += [
                    (tr.boiler, tr.alarm, tr.state, tr.t_s) for tr in twin.diagnose_pending()
                ]
    return transitions


def test_rounds_of_a_few_boilers_step_those_alone_and_change_nothing(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """A round with samples for few boilers steps only their rows, and deferring the
    diagnostics past the publication of the states: the same estimates (to rounding)
    and the same alarm transitions as stepping the whole fleet and diagnosing at once."""
    n, seconds = 6, 60.0
    fast = FleetTwin(n, TwinConfig(lateness_s=0.0))
    got = _staggered_run(fast, seconds, groups=3, defer=True)
    monkeypatch.setattr(ts, "ROWS_STEPPED_ALONE", 0.0)
    whole = FleetTwin(n, TwinConfig(lateness_s=0.0))
    want = _staggered_run(whole, seconds, groups=3, defer=False)
    np.testing.assert_allclose(fast.state.s, whole.state.s, rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(fast.state.P, whole.state.P, rtol=1e-10, atol=1e-15)
    assert got == want and len(got) >= 2, got


@functools.cache
def _run_split(split: str) -> tuple[list[tuple[object, ...]], FleetTwin]:
    """A faulty fleet's scans fed as the service does (rounds deferred, diagnosed after the
    states): each scan whole ("no"), or in two drains with no diagnosis between them
    ("joined") or with one ("apart": its first part's diagnostics ran before the rest came).
    Seeded, so each split runs once a session (cached): both split tests compare against
    the one whole run ("no"), and only read what it returns."""
    n, seconds = 6, 120.0
    faults = [
        parse_fault_spec("bias:level_b,start=20,magnitude=-300,boiler=b2"),
        parse_fault_spec("steam_leak,start=40,magnitude=0.1,boiler=b4"),
        parse_fault_spec("stuck:drum_pressure,start=30,boiler=b5"),
    ]
    setup = build(SensorSettings(boilers=n, duration_s=seconds, seed=2, faults=faults))
    fleet, state, rng = setup.fleet, setup.state, setup.noise_rng
    twin = FleetTwin(n, TwinConfig(lateness_s=0.0))
    seen: list[tuple[object, ...]] = []

    def note(transitions: tuple[Transition, ...]) -> None:
        seen.extend((tr.boiler, tr.alarm, tr.state, tr.previous) for tr in transitions)

    def take(rows: np.ndarray, cols: np.ndarray, s: Samples) -> None:
        t = np.full(len(rows), s.t_s)
        twin.offer_many(rows, cols, t, s.seq[rows, cols], s.value[rows, cols])
        note(twin.advance(defer_diagnostics=True).transitions)

    for k in range(round(seconds / fleet.dt_s)):
        state, s = fleet_step(fleet, state, rng, setup.faults)
        rows, cols = np.nonzero(s.emitted)
        first = rows < 1 + k % (n - 1)
        if split != "no":
            take(rows[first], cols[first], s)
            if split == "apart":
                note(twin.diagnose_pending())
            take(rows[~first], cols[~first], s)
        else:
            take(rows, cols, s)
        note(twin.diagnose_pending())
    return seen, twin


@pytest.mark.parametrize("split", ["joined", "apart"])
def test_a_scan_that_comes_in_two_drains_ends_as_if_it_came_whole(split: str) -> None:
    whole, one = _run_split("no")
    parts, two = _run_split(split)
    assert len(whole) >= 5 and parts == whole  # the same alarms, in the same order
    assert {a for _, a, _, _ in whole} >= {"LALL_B", "LT_B_BIAS", "PT_STUCK", "STEAM_LEAK"}
    assert np.allclose(two.state.s, one.state.s, rtol=0, atol=1e-9)
    assert np.array_equal(two.bank.published(), one.bank.published())
    assert np.array_equal(two.exclude, one.exclude)
    # the detectors too: each boiler's run on its own clock (on the fleet's, a boiler's
    # samples in a second tick at the same time weighed nothing, and 13 of their fields
    # ended otherwise, a balance statistic by 24)
    fields_two = dg.state_arrays(two.ds)
    for name, a in dg.state_arrays(one.ds).items():
        assert np.allclose(a, fields_two[name], rtol=0, atol=1e-9, equal_nan=True), name
    # every scan split (its first part 1 to 5 of the 6 boilers); joined, one tick a scan
    assert two.counters.rounds == 2 * one.counters.rounds
    ticks = one.counters.rounds if split == "joined" else two.counters.rounds
    assert two.counters.diagnosed == ticks and one.counters.diagnosed == one.counters.rounds


def test_a_later_round_or_one_on_the_same_boiler_waits_for_the_diagnostics_before_it() -> None:
    twin = FleetTwin(2, TwinConfig(lateness_s=0.0))
    feed(twin, 2, 2.0)  # both boilers up, every round diagnosed at once
    ticks = twin.counters.diagnosed

    def part(boiler: int, signals: list[int], t: float) -> None:
        b = np.full(len(signals), boiler)
        seq = np.full(len(b), round(t * 10))
        twin.offer_many(b, np.array(signals), np.full(len(b), t), seq, VALUES[signals])
        twin.advance(defer_diagnostics=True)

    part(0, [0, 1], 2.0)
    part(0, [2], 2.0)  # the same boiler: the first part is diagnosed before it
    part(1, [0, 1, 2], 2.1)  # a later time: likewise
    part(0, [0, 1, 2], 2.1)  # the rest of that scan: joins it
    twin.diagnose_pending()
    assert twin.counters.diagnosed - ticks == 3 and twin.counters.rounds == 20 + 4
