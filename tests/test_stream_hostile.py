"""Restarted gateways, second sources, jumps and forged samples: the stream aligner's
defences (twin_core/twin/stream.py), each reproduced as reported in issue 13, and a
property over any short hostile burst."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from twin_core.twin.stream import CODES, REJECTED, Sample, StreamAligner, StreamPolicy, Verdict

POLICY = StreamPolicy(lateness_s=0.2)
K = POLICY.reanchor_after
ACCEPTED = (Verdict.ACCEPTED, Verdict.OUT_OF_ORDER)


def feed(a: StreamAligner, samples: list[Sample]) -> tuple[list[Verdict], list[Sample]]:
    """Offer each sample and release after each, as the twin does; verdicts, released."""
    verdicts, released = [], []
    for s in samples:
        verdicts.append(a.offer(s))
        released += a.release()
    return verdicts, released


def genuine(
    n: int, *, seq0: int = 0, t0: float = 0.0, period: float = 0.1, source: int = 1, epoch: int = 7
) -> list[Sample]:
    return [Sample(t0 + i * period, 0, 0, seq0 + i, 1000.0 + i, source, epoch) for i in range(n)]


def test_a_restarted_gateway_is_a_new_stream_accepted_at_once() -> None:
    a = StreamAligner(1, 1, POLICY)
    before, _ = feed(a, genuine(3000))  # 300 s
    # restarted: seq and sensor time from 0 again, a new epoch
    after, released = feed(a, genuine(100, epoch=8))
    assert set(before) == set(after) == {Verdict.ACCEPTED}
    assert a.counts["restart"] == 1 and a.restarts[0, 0] == 1
    times = [s.t_s for s in released] + [s.t_s for s in a.flush()]
    assert times == sorted(times) and times[-1] >= 300.0  # continues the boiler's time
    assert a.missed[0, 0] == 0 and a.counts["duplicate"] == 0


def test_a_gateway_restarted_without_an_epoch_re_anchors_after_k_samples() -> None:
    a = StreamAligner(1, 1, POLICY)
    feed(a, genuine(3000, epoch=0))
    after, _ = feed(a, genuine(100, epoch=0))  # an older gateway: no epoch in its payloads
    assert after[:K] == [Verdict.SEQ_JUMP] * K
    assert set(after[K:]) == {Verdict.ACCEPTED}
    assert a.counts["reanchor"] == 1 and a.reanchors[0, 0] == 1
    assert a.missed[0, 0] == 0 and not a.jumping[0, 0]


def test_the_largest_seq_does_not_make_genuine_samples_replays() -> None:
    a = StreamAligner(1, 1, POLICY)
    g = genuine(200)
    forged = Sample(g[99].t_s, 0, 0, 2**53 - 1, -300.0, 1, 7)
    verdicts, _ = feed(a, [*g[:100], forged, *g[100:]])
    assert verdicts[100] is Verdict.SEQ_JUMP
    assert set(verdicts[101:]) == {Verdict.ACCEPTED}
    assert int(a.missed.sum()) == 0


def test_samples_each_59_s_ahead_do_not_make_genuine_samples_too_late() -> None:
    a = StreamAligner(1, 1, POLICY)
    g = genuine(200)
    forged = [Sample(g[99].t_s + 59.0 * k, 0, 0, 100 + k, 0.0, 1, 7) for k in (1, 2, 3)]
    verdicts, _ = feed(a, [*g[:100], *forged, *g[100:]])
    assert verdicts[100:103] == [Verdict.FUTURE] * 3
    assert set(verdicts[103:]) == {Verdict.ACCEPTED}


def test_a_second_source_does_not_take_a_live_stream_over() -> None:
    a = StreamAligner(1, 1, POLICY)
    g = genuine(400)
    fake = [Sample(s.t_s, 0, 0, 10**12 + i, -300.0, 2, 1) for i, s in enumerate(g)]
    mixed = [s for pair in zip(g, fake, strict=True) for s in pair]
    verdicts, released = feed(a, mixed)
    assert set(verdicts[0::2]) == {Verdict.ACCEPTED}
    assert set(verdicts[1::2]) == {Verdict.FOREIGN_SOURCE}
    assert a.foreign[0, 0] == 400 and a.counts["takeover"] == 0
    assert all(s.value >= 1000.0 for s in released)


def test_a_second_source_takes_over_a_stream_whose_owner_went_silent() -> None:
    a = StreamAligner(1, 1, POLICY)
    feed(a, genuine(100))
    other = genuine(POLICY.takeover_after + 5, seq0=50, t0=10.0, source=2, epoch=1)
    verdicts, _ = feed(a, other)
    n = POLICY.takeover_after - 1
    assert verdicts[:n] == [Verdict.FOREIGN_SOURCE] * n
    assert set(verdicts[n:]) == {Verdict.ACCEPTED}
    assert a.counts["takeover"] == 1 and a.owner[0, 0] == 2


def test_a_stream_that_keeps_jumping_is_flagged() -> None:
    a = StreamAligner(1, 1, POLICY)
    t0, seq0 = 0.0, 0
    for _ in range(3):  # three clock corrections of an hour, 20 samples apart
        feed(a, genuine(20, seq0=seq0, t0=t0))
        t0, seq0 = t0 + 3600.0, seq0 + 20
    assert a.counts["reanchor"] == 2 and a.jumping[0, 0]
    # steady again: the last stream goes on
    feed(a, genuine(POLICY.steady_after, seq0=seq0, t0=t0 - 3600.0 + 2.0))
    assert not a.jumping[0, 0]


def test_a_resent_sample_is_a_duplicate_and_a_forged_one_with_its_seq_is_not() -> None:
    a = StreamAligner(1, 1, POLICY)
    g = genuine(10)
    feed(a, g)
    assert a.offer(g[5]) is Verdict.DUPLICATE
    forged = Sample(g[9].t_s, 0, 0, 11, -300.0, 1, 7)  # the next seq, a fake value
    assert a.offer(forged) is Verdict.ACCEPTED
    assert a.offer(Sample(g[9].t_s + 0.1, 0, 0, 10, 1010.0, 1, 7)) is Verdict.OUT_OF_ORDER
    assert a.offer(Sample(g[9].t_s + 0.2, 0, 0, 11, 1011.0, 1, 7)) is Verdict.OUT_OF_ORDER
    assert a.missed[0, 0] == 0


# -- any short hostile burst -------------------------------------------------------------


@dataclass(frozen=True)
class Burst:
    genuine: list[Sample]
    hostile: list[tuple[int, Sample]]  # (position among the genuine, sample)


@st.composite
def bursts(draw: st.DrawFn) -> Burst:
    n = draw(st.integers(30, 80))
    period = draw(st.floats(0.05, 0.5))
    seq0 = draw(st.integers(0, 10**6))
    t0 = draw(st.floats(0.0, 1e5))
    g = genuine(n, seq0=seq0, t0=t0, period=period)
    span = n * period
    seqs = st.one_of(st.integers(0, 2**53 - 1), st.integers(max(0, seq0 - 100), seq0 + n + 100))
    times = st.one_of(st.floats(-1e12, 1e12), st.floats(t0 - 100.0, t0 + span + 100.0), st.just(t0))
    hostile = draw(
        st.lists(
            st.tuples(
                st.integers(1, n - 10),
                st.builds(
                    Sample,
                    times,
                    st.just(0),
                    st.just(0),
                    seqs,
                    st.floats(-500.0, 500.0),
                    st.sampled_from([0, 1, 2]),
                    st.sampled_from([0, 7, 8, 9]),
                ),
            ),
            min_size=1,
            max_size=K,
        )
    )
    return Burst(g, sorted(hostile, key=lambda h: h[0]))


@settings(max_examples=100, deadline=None)
@given(bursts())
def test_no_burst_of_k_samples_makes_later_genuine_samples_unacceptable(burst: Burst) -> None:
    a = StreamAligner(1, 1, POLICY)
    offered: list[tuple[bool, Sample]] = []
    hostile = list(burst.hostile)
    for i, s in enumerate(burst.genuine):
        while hostile and hostile[0][0] == i:
            offered.append((False, hostile.pop(0)[1]))
        offered.append((True, s))
    verdicts, released = feed(a, [s for _, s in offered])
    released += a.flush()
    end = max(k for k, (real, _) in enumerate(offered) if not real)
    t_ref = max(s.t_s for real, s in offered[:end] if real)
    after = [(s, v) for (real, s), v in zip(offered[end:], verdicts[end:], strict=True) if real]
    # a genuine sample after the burst is accepted, or too late for what the forged
    # samples got applied: at most max_step_s ahead of the genuine times
    for s, v in after:
        assert v in ACCEPTED or (v is Verdict.TOO_LATE and s.t_s < t_ref + POLICY.max_step_s), (
            s,
            v,
        )
    # the genuine samples keep their own times
    genuine_out = {s.seq: s.t_s for s in released if s.value >= 1000.0}
    for s, v in after:
        if v in ACCEPTED:
            assert genuine_out[s.seq] == s.t_s
    # every sample has one verdict; no counter exceeds what was offered
    assert sum(a.counts[v.value] for v in Verdict) == len(offered)
    assert sum(a.counts[v.value] for v in REJECTED) <= len(offered)
    for name in ("restart", "takeover", "reanchor"):
        assert a.counts[name] <= len(offered)
    for per_stream in (a.jumps, a.reanchors, a.restarts, a.takeovers, a.foreign):
        assert 0 <= int(per_stream.sum()) <= len(offered)
    # the genuine stream has no gaps: what is missed is the forged samples' doing, bounded
    assert 0 <= int(a.missed.sum()) <= len(burst.hostile) * POLICY.max_seq_ahead


def test_a_batch_of_hostile_samples_is_judged_as_offered_singly() -> None:
    rng = np.random.default_rng(3)
    g = genuine(300)
    forged = [
        Sample(float(rng.uniform(0, 40)), 0, 0, int(rng.integers(0, 400)), -1.0, int(s), int(e))
        for s, e in zip(rng.integers(0, 3, 60), rng.integers(6, 9, 60), strict=True)
    ]
    order = rng.permutation(len(g) + len(forged))
    samples = [(g + forged)[k] for k in order]
    one, many = StreamAligner(1, 1, POLICY), StreamAligner(1, 1, POLICY)
    singly = [one.offer(s) for s in samples]
    codes = many.offer_many(
        np.zeros(len(samples), dtype=np.int64),
        np.zeros(len(samples), dtype=np.int64),
        np.array([s.t_s for s in samples]),
        np.array([s.seq for s in samples], dtype=np.int64),
        np.array([s.value for s in samples]),
        np.array([s.source for s in samples], dtype=np.int64),
        np.array([s.epoch for s in samples], dtype=np.int64),
    )
    assert singly == [CODES[c] for c in codes]
    assert one.counts == many.counts


def test_a_boiler_whose_stream_keeps_jumping_raises_feed_jumps_and_it_clears() -> None:
    """The twin raises FEED_JUMPS (a sensor alarm, high) while one of a boiler's streams
    keeps jumping: its gateway re-numbered three times, 20 samples apart. Steady again,
    the alarm returns to normal."""
    from twin_core.model.rating import SIGNALS
    from twin_core.twin.fleet import FleetTwin

    twin = FleetTwin(1)
    p = SIGNALS.index("drum_pressure")
    raised: list[tuple[str, str]] = []
    t, seq = 0.0, 0
    for jump in range(4):
        for _ in range(20):
            twin.offer(0, p, t, seq, 16.0)
            raised += [(tr.alarm, tr.state) for tr in twin.advance().transitions]
            t, seq = t + 0.1, seq + 1
        if jump < 3:
            seq += 1_000_000  # re-numbered
    assert twin.aligner.jumping[0, p]
    assert ("FEED_JUMPS", "unack") in raised, raised
    for _ in range(POLICY.steady_after + 5):
        twin.offer(0, p, t, seq, 16.0)
        raised += [(tr.alarm, tr.state) for tr in twin.advance().transitions]
        t, seq = t + 0.1, seq + 1
    assert not twin.aligner.jumping[0, p]
    assert any(a == "FEED_JUMPS" and s in ("rtn_unack", "normal") for a, s in raised), raised
