"""A restarted twin resumes what it had learned (twin_core.twin.resume): restarted during
faults it raises no alarm the unrestarted run does not, and forgets none that is active.

Each voyage is a fleet of four boilers, each with its own fault (tests/restarts.py):
level transmitter A biased by −300 mm, a 10 % steam leak, the feed pump at half its flow,
half the fuel's effect lost. Each is restarted twice while its faults are active, the
twin down for a few seconds (the samples of that time lost), and compared for 40 s
with the twin that ran on. Without the snapshot (the alarms alone restored, as before),
the same restarts raise FLAME_FAILURE, FUEL_LOSS, PT_BIAS, LT_DISAGREE and STEAM_LEAK on
the biased boiler and forget LT_A_BIAS (bench/restart.py prints both).
"""

from __future__ import annotations

import numpy as np
import pytest

from tests.restarts import WARMUP_S, active, run
from twin_core.model.rating import SIGNALS
from twin_core.twin import resume as rs
from twin_core.twin import step as ts
from twin_core.twin.fleet import FleetTwin, TwinConfig

VOYAGES = [
    # seed, onset, (restart time, gap) × 2
    (5, 30.0, ((70.0, 2.0), (110.0, 8.0))),
    (11, 45.0, ((85.0, 5.0), (125.0, 3.0))),
    (23, 60.0, ((100.0, 8.0), (140.0, 1.0))),
]
WINDOW_S = 40.0


@pytest.mark.slow
@pytest.mark.timeout(300)
@pytest.mark.parametrize(("seed", "onset", "restarts"), VOYAGES)
def test_a_restart_during_faults_raises_nothing_new_and_forgets_nothing(
    seed: int, onset: float, restarts: tuple[tuple[float, float], ...]
) -> None:
    _, done = run(seed, onset, restarts, WINDOW_S)
    for r in done:
        # the faults' alarms were up when the twin went down (the feed pump's is slow to
        # rise on some voyages)
        faults = {b for b, a in r.active_at_restart if a in FAULT_ALARMS}
        assert faults >= {0, 1, 3}, (r.at_s, sorted(r.active_at_restart))
        assert r.twin.restart.resumed.all() and not r.twin.restart.fresh.any()
        assert r.false_alarms == set(), (r.at_s, sorted(r.false_alarms))
        assert r.forgotten == set(), (r.at_s, sorted(r.forgotten))


FAULT_ALARMS = frozenset({"LT_A_BIAS", "STEAM_LEAK", "FEED_LOSS", "FUEL_LOSS"})


@pytest.mark.slow
@pytest.mark.timeout(300)
def test_a_restarted_gateway_is_a_fresh_start_whose_warm_up_keeps_the_alarms() -> None:
    """The gateway restarted with the twin (a new epoch): no boiler resumes; during the
    warm-up no alarm is raised or cleared but by a transmitter's own reading (or
    suppressed by design while such an alarm is active: PRED_PAL while PAL is), and every
    fault's alarm is still active at its end."""
    at, gap = 90.0, 4.0
    _, (r,) = run(5, 40.0, ((at, gap),), WARMUP_S + 1.0, resume=False, new_epoch=True)
    assert r.twin.restart.fresh.all() and not r.twin.restart.resumed.any()
    start = at + gap
    warm = [tr for t, tr in r.transitions if t < start + WARMUP_S]
    direct = {"LAL_A", "LALL_A", "LAL_B", "LALL_B", "PAH", "PAL"}
    suppressed = {"PRED_PAH", "PRED_PAL"}  # by PAH and PAL (suppressed_by)
    by_direct = [tr for tr in warm if tr.alarm in suppressed and tr.cause.endswith("suppress")]
    assert [tr for tr in warm if tr.alarm not in direct and tr not in by_direct] == []
    assert {(b, a) for b, a in r.active_at_restart if a in FAULT_ALARMS} <= active(r.twin)


def _fed(twin: FleetTwin, t0: float, seconds: float) -> None:
    _fed_rows(twin, list(range(twin.n)), t0, seconds)


def test_a_snapshot_goes_through_its_arrays_and_refuses_another_fleet() -> None:
    twin = FleetTwin(2, TwinConfig(lateness_s=0.0))
    _fed(twin, 0.0, 3.0)
    learned = twin.learned()
    again = rs.from_arrays(rs.to_arrays(learned), FleetTwin(2).learned())
    for path, a in rs.to_arrays(learned).items():
        assert np.array_equal(a, rs.to_arrays(again)[path], equal_nan=True), path
    with pytest.raises(rs.SnapshotError, match=r"snapshot's filter.t_s is float64\[2\]"):
        rs.from_arrays(rs.to_arrays(learned), FleetTwin(3).learned())
    arrays = rs.to_arrays(learned)
    arrays.pop("diagnostics.balances.baseline")
    with pytest.raises(rs.SnapshotError, match=r"snapshot has no diagnostics\.balances\.baseline"):
        rs.from_arrays(arrays, learned)
    p = twin.params
    assert rs.fingerprint(p, ["a/b1", "a/b2"]) == rs.fingerprint(p, ["a/b1", "a/b2"])
    assert rs.fingerprint(p, ["a/b1", "a/b2"]) != rs.fingerprint(p, ["a/b1", "a/b3"])
    other = ts.twin_params(2, TwinConfig(model="bell_astrom"))
    assert rs.fingerprint(other, ["a/b1", "a/b2"]) != rs.fingerprint(p, ["a/b1", "a/b2"])


def test_each_boiler_resumes_at_its_first_samples_if_its_stream_and_gap_fit() -> None:
    """b1 comes back on the same stream 5 s later: resumed, its filter predicted over the
    gap; b2 on a new epoch: afresh, warming up; a snapshot taken before b3 is heard again
    keeps b3's rows as the snapshot held them; b3 after more than max_gap_s: afresh."""
    twin = FleetTwin(3, TwinConfig(lateness_s=0.0))
    _fed(twin, 0.0, 10.0)
    snap = twin.learned()
    again = FleetTwin(3, TwinConfig(lateness_s=0.0))
    again.arm(snap, 20.0, 30.0)
    _fed_rows(again, [0], 15.0, 1.0)
    _fed_rows(again, [1], 15.0, 1.0, epoch=7)
    r = again.restart
    assert r.resumed.tolist() == [True, False, False] and r.fresh.tolist() == [False, True, False]
    assert r.judge_from_s[1] == pytest.approx(45.0) and r.judge_from_s[0] == -np.inf
    assert again.since_s[0] == twin.since_s[0] and again.since_s[1] == pytest.approx(15.0)
    assert again.status()[:2] == ["ok", "initializing"]
    later = again.learned()
    assert later.filter.t_s[2] == snap.filter.t_s[2] and later.initialized[2]
    _fed_rows(again, [2], 40.0, 1.0)
    assert again.restart.fresh[2] and again.restart.learned is None


def _fed_rows(twin: FleetTwin, rows: list[int], t0: float, seconds: float, epoch: int = 0) -> None:
    values = np.array([16.0, 0.0, 0.0, 50.0, 50.0, 50.0, 10.0])
    k = len(SIGNALS)
    for step in range(round(seconds * 10)):
        t = t0 + 0.1 * step
        b, j = np.repeat(np.array(rows), k), np.tile(np.arange(k), len(rows))
        seq = np.full(len(b), round(t * 10))
        twin.offer_many(b, j, np.full(len(b), t), seq, values[j], None, np.full(len(b), epoch))
        twin.advance()


def test_merge_rows_takes_every_leaf_of_the_rows_asked_for() -> None:
    a, b = FleetTwin(3).learned(), FleetTwin(3, TwinConfig(lateness_s=0.0))
    _fed(b, 0.0, 1.0)
    mask = np.array([True, False, True])
    out = rs.merge_rows(mask, a, b.learned())
    for path, x in rs.to_arrays(out).items():
        if x.ndim:
            assert np.array_equal(x[mask], rs.to_arrays(a)[path][mask], equal_nan=True), path
            assert np.array_equal(x[~mask], rs.to_arrays(b.learned())[path][~mask], equal_nan=True)
    with pytest.raises(ValueError, match="over 2"):
        rs.merge_rows(np.array([True, False]), a, b.learned())
