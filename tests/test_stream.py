"""Late, out-of-order, duplicated and missing samples: each has its defined treatment."""

from __future__ import annotations

import numpy as np
from hypothesis import example, given, settings
from hypothesis import strategies as st

from twin_core.twin.stream import CODES, REJECTED, Sample, StreamAligner, StreamPolicy, Verdict


def sample(t: float, seq: int, boiler: int = 0, signal: int = 0, value: float = 1.0) -> Sample:
    return Sample(t, boiler, signal, seq, value)


def test_out_of_order_samples_within_the_window_are_applied_in_time_order() -> None:
    a = StreamAligner(1, 1, StreamPolicy(lateness_s=0.5))
    assert a.offer(sample(0.2, 2)) is Verdict.ACCEPTED
    assert a.offer(sample(0.1, 1)) is Verdict.OUT_OF_ORDER
    assert a.offer(sample(0.9, 3)) is Verdict.ACCEPTED
    released = a.release()
    assert [s.seq for s in released] == [1, 2]  # 0.9 waits for the window
    assert a.pending == 1 and a.missed[0, 0] == 0


def test_duplicates_too_late_and_future_samples_are_rejected_and_counted() -> None:
    a = StreamAligner(1, 1, StreamPolicy(lateness_s=0.1, max_future_s=10))
    a.offer(sample(1.0, 1))
    assert a.offer(sample(1.0, 1)) is Verdict.DUPLICATE
    a.offer(sample(2.0, 2))
    a.release()  # applies 1.0
    assert a.offer(sample(0.5, 0)) is Verdict.TOO_LATE
    assert a.offer(sample(500.0, 3)) is Verdict.FUTURE
    assert a.counts["duplicate"] == 1 and a.counts["too_late"] == 1 and a.counts["future"] == 1


def test_a_sequence_gap_counts_missed_samples() -> None:
    a = StreamAligner(1, 1)
    a.offer(sample(0.1, 1))
    a.offer(sample(0.5, 5))
    assert a.missed[0, 0] == 3


def test_a_signal_holds_its_value_ages_and_goes_stale() -> None:
    a = StreamAligner(2, 2, StreamPolicy(lateness_s=0.0, stale_after_s=1.0))
    a.offer(sample(1.0, 0, boiler=0, signal=0, value=7.0))
    a.release()
    age, stale = a.quality(1.5)
    assert age[0, 0] == 0.5 and not stale[0, 0]
    assert stale[0, 1] and stale[1, 0]  # never seen
    age, stale = a.quality(3.0)
    assert stale[0, 0] and a.last_value[0, 0] == 7.0


def test_each_boiler_runs_on_its_own_clock() -> None:
    a = StreamAligner(2, 1, StreamPolicy(lateness_s=0.5))
    a.offer(sample(10.0, 0, boiler=0))
    a.offer(sample(1.0, 0, boiler=1))
    a.offer(sample(1.1, 1, boiler=1))
    assert [s.boiler for s in a.release()] == [0] or a.pending == 3  # nothing old enough yet
    a.offer(sample(11.0, 1, boiler=0))
    a.offer(sample(2.0, 2, boiler=1))
    got = a.release()
    assert [(s.boiler, s.t_s) for s in got] == [(1, 1.0), (1, 1.1), (0, 10.0)]


@settings(max_examples=200, deadline=None)
@given(
    st.lists(
        st.tuples(st.floats(0, 100, allow_nan=False), st.integers(0, 50), st.integers(0, 2)),
        max_size=80,
    )
)
def test_every_sample_is_accounted_for_and_release_is_in_time_order(
    arrivals: list[tuple[float, int, int]],
) -> None:
    a = StreamAligner(1, 3, StreamPolicy(lateness_s=1.0))
    released: list[Sample] = []
    for t, seq, sig in arrivals:
        a.offer(sample(t, seq, signal=sig))
        released += a.release()
    released += a.flush()
    times = [s.t_s for s in released]
    assert times == sorted(times)
    rejected = sum(a.counts[v.value] for v in REJECTED)
    assert len(released) + rejected == len(arrivals)
    assert np.all(a.missed >= 0)


def test_with_a_fleet_clock_a_lagging_boiler_is_too_late_beyond_the_window() -> None:
    a = StreamAligner(2, 1, StreamPolicy(lateness_s=0.5))
    a.offer(sample(10.0, 0, boiler=0))
    a.offer(sample(9.8, 0, boiler=1))
    got = a.release(fleet_clock_s=10.0)  # horizon 9.5: nothing yet
    assert got == []
    got = a.release(fleet_clock_s=10.4)  # horizon 9.9
    assert [(s.boiler, s.t_s) for s in got] == [(1, 9.8)]
    assert a.offer(sample(9.7, 1, boiler=0)) is Verdict.TOO_LATE


@settings(max_examples=150, deadline=None)
@given(
    st.lists(
        st.tuples(
            st.floats(0, 100, allow_nan=False),
            st.integers(0, 200),
            st.integers(0, 2),
            st.integers(0, 1),
        ),
        max_size=60,
    ),
    st.integers(1, 7),
)
# found by hypothesis in a make test run on 2026-12-18: a sample older than its signal's newest,
# at the same time as another signal's, was held after it (the batch held each pass's
# samples together), and released out of arrival order
@example(arrivals=[(0.5, 2, 1, 1), (0.5, 0, 1, 1), (0.5, 1, 2, 1)], chunk=3)
def test_a_batch_is_judged_as_the_same_samples_offered_one_by_one(
    arrivals: list[tuple[float, int, int, int]], chunk: int
) -> None:
    # a future check far off: within a batch the clock moves once, not per sample
    policy = StreamPolicy(lateness_s=1.0, max_future_s=1000.0)
    one, many = (StreamAligner(2, 3, policy) for _ in range(2))
    singly = [one.offer(sample(t, q, boiler=b, signal=j)) for t, q, j, b in arrivals]
    batched: list[Verdict] = []
    for k in range(0, len(arrivals), chunk):
        part = arrivals[k : k + chunk]
        codes = many.offer_many(
            np.array([b for *_, b in part], dtype=np.int64),
            np.array([j for _, _, j, _ in part], dtype=np.int64),
            np.array([t for t, *_ in part]),
            np.array([q for _, q, _, _ in part], dtype=np.int64),
            np.ones(len(part)),
        )
        batched += [CODES[c] for c in codes]
    assert singly == batched
    assert np.array_equal(one.missed, many.missed)
    assert [(s.t_s, s.seq) for s in one.flush()] == [(s.t_s, s.seq) for s in many.flush()]
