"""Putting asynchronous sensor samples in time order, with a defined treatment for each case.

Samples arrive at different rates, late, out of order, duplicated, from a restarted
gateway, from a second sender, or forged. The twin advances on sensor time, not wall
time; each boiler's clock is the newest (mapped, see below) measurement time accepted
from it. Each (boiler, signal) is a *stream*, judged against its own history. A sample is

- **accepted** and applied in time order once its boiler's clock has passed it by the
  lateness window (``release``), even if it arrived out of order;
- **duplicate**: the same (seq, time, value) was seen already: dropped and counted
  (a sample with a seen ``seq`` but other content is not a duplicate: it is accepted);
- **too late**: older than what has been applied for its boiler: rejected and counted,
  since applying it would rewrite the past;
- **future**: more than ``max_step_s`` ahead of its stream's recent times, or more than
  ``max_future_s`` ahead of the boiler's clock: rejected and counted;
- **seq jump**: its ``seq`` runs further ahead of the stream's recent ones than its rate
  could produce in the elapsed time plus a margin, or lies a whole duplicate window
  behind the newest: rejected and counted;
- **foreign source**: from a source other than the stream's owner: rejected and counted.

Jumps. A stream's *recent* seq and time are the medians of its last 2K+1 accepted
samples (K = ``reanchor_after``), so K samples, whatever they hold, cannot move them: a
burst of at most K forged samples cannot make the stream's later genuine samples look
like jumps, and whatever it gets accepted lies at most ``max_step_s`` ahead of the
genuine times. A real jump (a clock correction, a gateway restarted without an epoch)
is a run of rejections that agree with each other: after K of them in a row, the next
that agrees re-anchors the stream there (accepted, counted as ``reanchor``). A stream
that keeps jumping is flagged (``jumping``) for the twin to raise a sensor alarm from.

Identity. A sample carries its source's name (interned as a code, ``source_code``) and
the source's epoch (a boot id chosen at each start). The first source of a stream owns
it; another source's samples are rejected as ``foreign_source`` until it has sent
``takeover_after`` samples in a row with none from the owner between (the owner silent
for that long), when it takes the stream over (counted as ``takeover``). A new epoch
from the owner is a restarted gateway: a new stream, accepted at once; the old epoch's
sequence bookkeeping ends there (counted as ``restart``).

Time mapping. A restarted gateway's sensor time may start again from 0 while the twin's
estimate of the boiler is far ahead. A stream that restarts, is taken over or re-anchors
at a time that does not continue its boiler's timeline is given an offset so that it
continues at the boiler's clock; released samples carry mapped times, so that a boiler's
times never run backwards. A stream that continues (the usual case) has offset 0.

Counters stay bounded by what happened: every sample gets exactly one verdict; a gap
counted as ``missed`` is at most the duplicate window per accepted sample and is taken
back when the missing sample arrives.

Between samples each signal holds its last value and ages; past ``stale_after_s`` it is
marked stale. ``quality`` gives ages and stale flags for the state to carry.

This is bookkeeping, not numerics: a small class with its state inside, no clock, no
I/O (time is an argument, as everywhere in the core).
"""

from __future__ import annotations

import math
from collections import Counter
from dataclasses import dataclass
from enum import Enum

import numpy as np

from twin_core.model.terms import FloatArray


class Verdict(Enum):
    ACCEPTED = "accepted"
    OUT_OF_ORDER = "out_of_order"  # accepted, arrived after a newer sample of its signal
    DUPLICATE = "duplicate"
    TOO_LATE = "too_late"
    FUTURE = "future"
    SEQ_JUMP = "seq_jump"
    FOREIGN_SOURCE = "foreign_source"


REJECTED = frozenset(
    {Verdict.DUPLICATE, Verdict.TOO_LATE, Verdict.FUTURE, Verdict.SEQ_JUMP, Verdict.FOREIGN_SOURCE}
)
JUMPS = frozenset({Verdict.FUTURE, Verdict.SEQ_JUMP})
"""Rejections that count towards re-anchoring a stream."""
EVENTS = ("restart", "takeover", "reanchor")
"""Stream events counted in ``StreamAligner.counts`` beside the verdicts (and "released")."""

SEQ_WINDOW = 64
"""Sequence numbers remembered per signal behind the newest, for duplicate detection."""


@dataclass(frozen=True)
class StreamPolicy:
    """How long to wait for late samples, when a signal is stale, what is too far ahead,
    and how a stream's jumps, restarts and second sources are treated."""

    lateness_s: float = 0.5
    stale_after_s: float = 2.0
    max_future_s: float = 60.0
    max_step_s: float = 5.0
    """A sample further ahead of its stream's recent time [s] is a jump (``future``)."""
    seq_margin: int = 8
    """Sequence numbers a sample may run ahead of its stream's recent ones, beyond what
    ``max_rate_hz`` produces in the elapsed time."""
    max_rate_hz: float = 50.0
    """The fastest a stream may produce samples [1/s]."""
    reanchor_after: int = 3
    """K: a burst of K samples cannot move a stream; after K agreeing jumps, the next
    agreeing one re-anchors it."""
    takeover_after: int = 20
    """Samples in a row from a second source, none from the owner between, to take over."""
    steady_after: int = 100
    """Accepted samples in a row after which a stream's past jumps are forgotten."""

    def __post_init__(self) -> None:
        for name in ("lateness_s", "stale_after_s", "max_future_s", "max_step_s", "max_rate_hz"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                raise ValueError(f"stream policy {name} must be a non-negative number, got {v}")
        if not 1 <= self.reanchor_after <= 15:
            raise ValueError(
                f"stream policy reanchor_after must be 1…15, got {self.reanchor_after}"
            )
        if not 0 <= self.seq_margin < SEQ_WINDOW:
            raise ValueError(f"stream policy seq_margin must be 0…{SEQ_WINDOW - 1}")
        for name in ("takeover_after", "steady_after"):
            if getattr(self, name) <= self.reanchor_after:
                raise ValueError(f"stream policy {name} must exceed reanchor_after")

    @property
    def ring(self) -> int:
        """Accepted samples a stream's recent seq and time are the medians of (2K+1)."""
        return 2 * self.reanchor_after + 1

    @property
    def max_seq_ahead(self) -> int:
        """Most a sample's seq may run ahead of the recent one, so that the newest stays
        within the duplicate window of every genuine sample after it."""
        return SEQ_WINDOW - self.ring - 1


@dataclass(frozen=True, order=True)
class Sample:
    """One measurement of a boiler's signal, in sensor time; ``source`` is the code of
    its sender (``StreamAligner.source_code``, 0: unnamed) and ``epoch`` its boot id."""

    t_s: float
    boiler: int
    signal: int
    seq: int
    value: float
    source: int = 0
    epoch: int = 0


CODES: tuple[Verdict, ...] = tuple(Verdict)
"""Verdict of each code ``offer_many`` returns (its index in this tuple)."""
_ACC, _OOO, _DUP, _LATE, _FUT, _SEQ, _FOREIGN = (CODES.index(v) for v in Verdict)

# odd 64-bit constants mixing seq, time and value into one word (duplicate detection)
_MIX = (np.uint64(0x9E3779B97F4A7C15), np.uint64(0xC2B2AE3D27D4EB4F), np.uint64(0x165667B19E3779F9))


def _content(q: np.ndarray, t: FloatArray, v: FloatArray) -> np.ndarray:
    """A 64-bit digest of each sample's (seq, time, value); equal for a resent sample."""
    h: np.ndarray = (
        (q.astype(np.uint64) * _MIX[0])
        ^ (np.ascontiguousarray(t, dtype=np.float64).view(np.uint64) * _MIX[1])
        ^ (np.ascontiguousarray(v, dtype=np.float64).view(np.uint64) * _MIX[2])
    )
    return h


@dataclass(frozen=True)
class Released:
    """Samples released together, as arrays in time order (ties: boiler, signal, seq;
    when all have one time, their arrival order)."""

    t_s: FloatArray
    boiler: np.ndarray
    signal: np.ndarray
    seq: np.ndarray
    value: FloatArray

    def __len__(self) -> int:
        return len(self.t_s)

    def samples(self) -> list[Sample]:
        return [
            Sample(t, b, j, q, v)
            for t, b, j, q, v in zip(
                self.t_s.tolist(),
                self.boiler.tolist(),
                self.signal.tolist(),
                self.seq.tolist(),
                self.value.tolist(),
                strict=True,
            )
        ]


def _first_of_each(keys: np.ndarray, n_keys: int) -> np.ndarray:
    """Positions of the first occurrence of each key, in order: O(n), no sort."""
    pos = np.arange(len(keys))
    first = np.full(n_keys, len(keys))
    np.minimum.at(first, keys, pos)
    out: np.ndarray = pos[first[keys] == pos]
    return out


def _last_of_each(keys: np.ndarray, n_keys: int) -> np.ndarray:
    """Positions of the last occurrence of each key, in order: O(n), no sort."""
    pos = np.arange(len(keys))
    last = np.full(n_keys, -1)
    np.maximum.at(last, keys, pos)
    out: np.ndarray = pos[last[keys] == pos]
    return out


# columns of a stream's integer bookkeeping (StreamAligner._ints); the last 2K+1 accepted
# seqs follow them from _C_QRING
(
    _C_LAST_SEQ,  # the newest seq seen (−1: none)
    _C_OWNER,  # the owning source's code (−1: none yet)
    _C_EPOCH,  # the owner's epoch
    _C_QN,  # accepted seqs written to the ring since it was reset
    _C_TN,  # accepted times written to the ring since it was reset
    _C_CAND_Q,  # the run of agreeing jumps: its last seq
    _C_CAND_N,  # … and its length
    _C_RIVAL,  # a second source's run of samples with none from the owner between
    _C_RIVAL_N,  # … and its length
    _C_RESTARTED,  # 1: started by a restart or takeover
    _C_STEADY,  # accepted in a row
    _C_UNSTEADY,  # jumps since last steady
    _C_MISSED,
    _C_JUMPS,
    _C_REANCHORS,
    _C_RESTARTS,
    _C_TAKEOVERS,
    _C_FOREIGN,
    _C_QRING,
) = range(19)
_C_INITIAL_INTS = {_C_LAST_SEQ: -1, _C_OWNER: -1, _C_RIVAL: -1}
# columns of a stream's float bookkeeping (StreamAligner._floats); the last 2K+1 accepted
# (mapped) times follow them from _C_TRING
_C_OFFSET, _C_CAND_T, _C_TRING = range(3)  # the time offset; the jump run's last (raw) time


class _Column:
    """A per-stream column of a StreamAligner's bookkeeping, read as (boilers, signals)."""

    def __init__(self, block: str, col: int) -> None:
        self.block, self.col = block, col

    def __get__(self, aligner: StreamAligner, owner: type | None = None) -> np.ndarray:
        return aligner._column(self.block, self.col)


class StreamAligner:
    """Time ordering and data quality for a fleet's sensor samples.

    The bookkeeping is in arrays with a row per (boiler, signal) stream, a column per
    item, so a whole batch of samples is judged in a few numpy operations
    (``offer_many``): the batch's rows are gathered once, judged column by column and
    written back once. ``offer`` takes one. Samples of one stream are judged one after
    the other, as if offered singly; the boilers' clocks move once per pass over a
    batch's streams, as before.

    Per stream (arrays (boilers, signals)), for the twin to report: ``missed`` (sequence
    gaps), ``jumps`` (samples rejected as jumps), ``reanchors``, ``restarts``,
    ``takeovers``, ``foreign`` (samples of a second source rejected) and ``jumping`` (a
    stream that keeps jumping).

    As a value: ``offered`` and ``released`` return a new aligner and leave this one as
    it was, copying only the arrays they change (offering does not change what was
    released, releasing does not change the streams' bookkeeping).
    """

    last_seq = _Column("_ints", _C_LAST_SEQ)
    owner = _Column("_ints", _C_OWNER)  # the owning source's code (−1: none yet)
    epoch = _Column("_ints", _C_EPOCH)
    offset_s = _Column("_floats", _C_OFFSET)  # 0: the stream's times continue its boiler's
    missed = _Column("_ints", _C_MISSED)
    jumps = _Column("_ints", _C_JUMPS)
    reanchors = _Column("_ints", _C_REANCHORS)
    restarts = _Column("_ints", _C_RESTARTS)
    takeovers = _Column("_ints", _C_TAKEOVERS)
    foreign = _Column("_ints", _C_FOREIGN)

    def __init__(self, n_boilers: int, n_signals: int, policy: StreamPolicy | None = None):
        self.policy = p = policy or StreamPolicy()
        self.n_boilers, self.n_signals = n_boilers, n_signals
        streams = n_boilers * n_signals
        self.clock_s = np.full(n_boilers, -np.inf)  # newest (mapped) time per boiler
        self.applied_s = np.full(n_boilers, -np.inf)  # time up to which samples were released
        self.last_t = np.full((n_boilers, n_signals), -np.inf)
        self.last_value = np.full((n_boilers, n_signals), np.nan)
        self._ints = np.zeros((streams, _C_QRING + p.ring), dtype=np.int64)
        for col, v in _C_INITIAL_INTS.items():
            self._ints[:, col] = v
        self._floats = np.zeros((streams, _C_TRING + p.ring))
        # bit k set: sequence number last_seq − k has been seen; its content digest is
        # kept in slot seq mod SEQ_WINDOW
        self._window = np.zeros(streams, dtype=np.uint64)
        self._digest = np.zeros((streams, SEQ_WINDOW), dtype=np.uint64)
        self._sources: dict[str, int] = {"": 0}
        self._pending: list[tuple[FloatArray, np.ndarray, np.ndarray, np.ndarray, FloatArray]] = []
        self._n_pending = 0
        self.counts: Counter[str] = Counter()

    def source_code(self, name: str) -> int:
        """The code of a source's name for ``offer_many`` (interned; "" is 0)."""
        code = self._sources.get(name)
        if code is None:
            code = self._sources[name] = len(self._sources)
        return code

    # -- per stream, (boilers, signals) ------------------------------------------------------

    def _column(self, block: str, col: int) -> np.ndarray:
        """One column of the bookkeeping as (boilers, signals), read-only."""
        out: np.ndarray = getattr(self, block)[:, col].reshape(self.n_boilers, self.n_signals)
        out.flags.writeable = False
        return out

    @property
    def jumping(self) -> np.ndarray:
        """(boilers, signals): streams that jumped more than one re-anchor's worth since
        they were last steady for ``steady_after`` samples."""
        flags: np.ndarray = self._column("_ints", _C_UNSTEADY) > self.policy.reanchor_after + 1
        return flags

    # -- as a value ------------------------------------------------------------------------

    def _clone(self, changed: tuple[str, ...]) -> StreamAligner:
        """A copy sharing every array but ``changed`` (copied), with its own list of held
        samples (whose arrays are replaced whole, never changed), counts and sources."""
        out = object.__new__(StreamAligner)
        out.__dict__.update(self.__dict__)
        for name in changed:
            setattr(out, name, getattr(self, name).copy())
        out._pending = list(self._pending)
        out.counts = Counter(self.counts)
        out._sources = dict(self._sources)
        return out

    def offered(
        self,
        boiler: np.ndarray,
        signal: np.ndarray,
        t_s: FloatArray,
        seq: np.ndarray,
        value: FloatArray,
        source: np.ndarray | int | None = None,
        epoch: np.ndarray | int | None = None,
    ) -> tuple[StreamAligner, np.ndarray]:
        """``offer_many`` on a new aligner; this one stays as it was."""
        new = self._clone(("_ints", "_floats", "_window", "_digest", "clock_s"))
        return new, new.offer_many(boiler, signal, t_s, seq, value, source, epoch)

    def released(self, fleet_clock_s: float | None = None) -> tuple[StreamAligner, Released]:
        """``release_arrays`` on a new aligner; this one stays as it was."""
        new = self._clone(("applied_s", "last_t", "last_value"))
        return new, new.release_arrays(fleet_clock_s)

    # -- offering --------------------------------------------------------------------------

    def offer(self, s: Sample) -> Verdict:
        """Take one arriving sample; returns what was done with it (and counts it)."""
        code = self.offer_many(
            np.array([s.boiler]),
            np.array([s.signal]),
            np.array([s.t_s]),
            np.array([s.seq]),
            np.array([s.value]),
            np.array([s.source]),
            np.array([s.epoch]),
        )
        return CODES[int(code[0])]

    def offer_many(
        self,
        boiler: np.ndarray,
        signal: np.ndarray,
        t_s: FloatArray,
        seq: np.ndarray,
        value: FloatArray,
        source: np.ndarray | int | None = None,
        epoch: np.ndarray | int | None = None,
    ) -> np.ndarray:
        """Take arriving samples, in arrival order; the verdict code of each (see CODES).

        ``source`` (codes from ``source_code``) and ``epoch``: per sample or one for all;
        None: 0, an unnamed source without epochs. Samples of the same (boiler, signal)
        are judged one after the other, as if offered singly; different signals are
        judged together.
        """
        boiler = np.asarray(boiler, dtype=np.int64)
        signal = np.asarray(signal, dtype=np.int64)
        t_s = np.asarray(t_s, dtype=np.float64)
        seq = np.asarray(seq, dtype=np.int64)
        value = np.asarray(value, dtype=np.float64)
        n = len(t_s)
        src, ep = _per_sample(source, n), _per_sample(epoch, n)
        flat = boiler * self.n_signals + signal
        streams = self.n_boilers * self.n_signals
        if n and (flat.min() < 0 or flat.max() >= streams):
            raise IndexError(
                f"offered samples: a boiler or signal outside {self.n_boilers}×{self.n_signals}"
            )
        codes = np.empty(n, dtype=np.int8)
        mapped = np.empty(n)
        todo = np.arange(n)
        if n and np.bincount(flat).max() == 1:  # the usual batch: one sample per stream
            codes[:], mapped[:] = self._judge(flat, boiler, t_s, seq, value, src, ep)
            todo = todo[:0]
        while len(todo):
            # the first remaining sample of each (boiler, signal) goes in this pass
            first = _first_of_each(flat[todo], streams)
            now = todo[first] if len(first) < len(todo) else todo
            codes[now], mapped[now] = self._judge(
                flat[now], boiler[now], t_s[now], seq[now], value[now], src[now], ep[now]
            )
            if len(first) == len(todo):
                break
            mask = np.ones(len(todo), dtype=bool)
            mask[first] = False
            todo = todo[mask]
        # held in arrival order, as if offered singly (a release at one time keeps it)
        take = np.flatnonzero((codes == _ACC) | (codes == _OOO))
        if len(take):
            self._pending.append((mapped[take], boiler[take], signal[take], seq[take], value[take]))
            self._n_pending += len(take)
        tally = np.bincount(codes, minlength=len(CODES))
        for k, count in enumerate(tally.tolist()):
            if count:
                self.counts[CODES[k].value] += count
        return codes

    # -- judging: on the rows of a pass's streams (distinct), gathered ----------------------

    def _anchor(self, b: np.ndarray) -> FloatArray:
        """Where a stream that does not continue its boiler's timeline is put: the
        boiler's clock (or what was applied, if later); NaN for a boiler not heard yet."""
        a: FloatArray = np.fmax(self.clock_s[b], self.applied_s[b])
        return np.where(np.isfinite(a), a, np.nan)

    def _median(self, ring: np.ndarray) -> np.ndarray:
        """The middle of each row of a ring (a filled ring: copies until 2K+1 came)."""
        out: np.ndarray = np.sort(ring, axis=1)[:, self.policy.reanchor_after]
        return out

    def _allow(self, elapsed_s: FloatArray) -> np.ndarray:
        """How far a seq may run ahead after ``elapsed_s`` of the stream's time."""
        p = self.policy
        rate = np.ceil(p.max_rate_hz * np.minimum(np.maximum(elapsed_s, 0.0), p.max_step_s))
        out: np.ndarray = np.minimum(p.seq_margin + rate, p.max_seq_ahead).astype(np.int64)
        return out

    def _start(
        self,
        r: _Rows,
        s: np.ndarray,
        t: FloatArray,
        q: np.ndarray,
        src: np.ndarray,
        ep: np.ndarray,
        fresh: np.ndarray,
    ) -> None:
        """New streams on the rows ``s``: new owner or epoch, sequence bookkeeping from q."""
        p = self.policy
        ints, floats, b = r.ints, r.floats, r.b[s]
        ints[s, _C_OWNER], ints[s, _C_EPOCH] = src[s], ep[s]
        # the time base continues if it lies near the stream's recent time (the
        # boiler's clock for a stream never heard); else it is mapped onto the clock
        has_t = ints[s, _C_TN] > 0
        ref = np.where(has_t, self._median(floats[s, _C_TRING:]), self.clock_s[b])
        keep = ~np.isfinite(ref) | (np.abs(t[s] - ref) <= p.max_step_s) | fresh[s]
        anchor = self._anchor(b)
        floats[s, _C_OFFSET] = np.where(keep | np.isnan(anchor), 0.0, anchor - t[s])
        ints[s, _C_LAST_SEQ] = q[s] - 1
        r.window[s] = 0
        ints[s, _C_QN] = 0
        ints[s, _C_CAND_N] = 0
        ints[s & fresh, _C_TN] = 0
        ints[s, _C_RESTARTED] = ~fresh[s]

    def _identify(
        self,
        r: _Rows,
        t: FloatArray,
        q: np.ndarray,
        src: np.ndarray,
        ep: np.ndarray,
    ) -> tuple[np.ndarray, np.ndarray]:
        """Sources and epochs: (foreign, started) flags; starts the new streams."""
        p = self.policy
        ints = r.ints
        owner, epoch = ints[:, _C_OWNER].copy(), ints[:, _C_EPOCH].copy()
        if np.array_equal(src, owner) and np.array_equal(ep, epoch):
            # the usual case: every stream goes on as it was
            ints[:, _C_RIVAL_N] = 0
            none = np.zeros(len(q), dtype=bool)
            return none, none
        fresh = owner < 0
        mine = fresh | (src == owner)
        # a second source's samples count in a run, broken by any from the owner
        rival_n = np.where(~mine & (ints[:, _C_RIVAL] == src), ints[:, _C_RIVAL_N] + 1, 1)
        takeover = ~mine & (rival_n >= p.takeover_after)
        other = ~mine
        ints[other, _C_RIVAL] = src[other]
        ints[:, _C_RIVAL_N] = np.where(other & ~takeover, rival_n, 0)
        restart = mine & ~fresh & (ep != epoch)
        start = fresh | restart | takeover
        if start.any():
            self._start(r, start, t, q, src, ep, fresh)
        for name, flags, col in (
            ("restart", restart, _C_RESTARTS),
            ("takeover", takeover, _C_TAKEOVERS),
        ):
            if flags.any():
                ints[flags, col] += 1
                self.counts[name] += int(np.count_nonzero(flags))
        foreign = ~mine & ~takeover
        ints[foreign, _C_FOREIGN] += 1
        return foreign, start

    def _judge(
        self,
        f: np.ndarray,
        b: np.ndarray,
        t: FloatArray,
        q: np.ndarray,
        v: FloatArray,
        src: np.ndarray,
        ep: np.ndarray,
    ) -> tuple[np.ndarray, FloatArray]:
        """Verdicts and mapped times of samples of distinct streams ``f`` (rows), and the
        bookkeeping."""
        p = self.policy
        r = _Rows(f, b, self._ints[f], self._floats[f], self._window[f])
        ints, floats = r.ints, r.floats
        foreign, start = self._identify(r, t, q, src, ep)
        tm: FloatArray = t + floats[:, _C_OFFSET]
        newest = ints[:, _C_LAST_SEQ].copy()
        behind = newest - q  # ≥ 0: at or before the newest
        in_window = (behind >= 0) & (behind < SEQ_WINDOW)
        shift = np.minimum(np.maximum(behind, 0), SEQ_WINDOW - 1).astype(np.uint64)
        seen = in_window & ((r.window >> shift) & np.uint64(1)).astype(bool)
        digest = _content(q, t, v)
        slot = np.mod(q, SEQ_WINDOW)
        dup = ~foreign & seen & (self._digest[f, slot] == digest)
        judged = ~foreign & ~dup
        # seq: within what the rate allows ahead of the recent seq, and not a whole
        # window behind the newest
        has_q, has_t = ints[:, _C_QN] > 0, ints[:, _C_TN] > 0
        q_mid, t_mid = self._median(ints[:, _C_QRING:]), self._median(floats[:, _C_TRING:])
        allow = self._allow(np.where(has_t, tm - t_mid, 0.0))
        seq_jump = judged & ((behind >= SEQ_WINDOW) | (has_q & (q - q_mid > allow)))
        late = judged & ~seq_jump & (tm < self.applied_s[b])
        clock = self.clock_s[b]
        ahead = (has_t & ~start & (tm - t_mid > p.max_step_s)) | (
            np.isfinite(clock) & (tm > clock + p.max_future_s)
        )
        future = judged & ~seq_jump & ~late & ahead
        jump = seq_jump | future
        reanchor = jump  # all False when nothing jumped
        if jump.any():
            # a restarted stream not yet established (fewer than K+1 samples since it
            # started) starts again at a jump: its first samples may have been a forger's
            young = jump & (ints[:, _C_RESTARTED] != 0) & (ints[:, _C_QN] <= p.reanchor_after)
            if young.any():
                y = young
                self._start(r, y, t, q, src, ep, np.zeros(len(q), dtype=bool))
                tm[y] = t[y] + floats[y, _C_OFFSET]
                newest = np.where(y, q - 1, newest)
                ints[y, _C_RESTARTS] += 1
                self.counts["restart"] += int(np.count_nonzero(y))
                seq_jump &= ~y
                future &= ~y
                jump &= ~y
            reanchor = self._run(r, t, q, jump)
            if reanchor.any():
                tm[reanchor] = self._reanchor(r, reanchor, tm)
                newest = np.where(reanchor, q - 1, newest)
        ok = (judged & ~jump & ~late) | reanchor
        codes = np.where(ok & (q <= newest), _OOO, _ACC).astype(np.int8)
        if not ok.all():  # the first that holds of foreign, dup, seq jump, late, future
            for flags, code in (
                (future & ~reanchor, _FUT),
                (late, _LATE),
                (seq_jump & ~reanchor, _SEQ),
                (dup, _DUP),
                (foreign, _FOREIGN),
            ):
                codes[flags] = code
        if ok.any():
            self._keep(r, ok, tm, q, newest, seen, digest, slot)
        if jump.any():
            ints[jump & ~reanchor, _C_JUMPS] += 1
            ints[jump, _C_STEADY] = 0
            ints[jump, _C_UNSTEADY] += 1
        self._ints[f], self._floats[f], self._window[f] = ints, floats, r.window
        return codes, tm

    def _run(self, r: _Rows, t: FloatArray, q: np.ndarray, jump: np.ndarray) -> np.ndarray:
        """Jumps join the stream's run of agreeing jumps; which re-anchor it."""
        p = self.policy
        ints, floats = r.ints, r.floats
        k = ints[:, _C_CAND_N]
        dt = t - floats[:, _C_CAND_T]
        dq = q - ints[:, _C_CAND_Q]
        agree = jump & (k > 0) & (dq > 0) & (dq <= self._allow(dt)) & (dt >= 0)
        agree &= dt <= p.max_step_s
        run = np.where(agree, k + 1, 1)
        reanchor = jump & (run > p.reanchor_after)
        ints[jump, _C_CAND_Q] = q[jump]
        floats[jump, _C_CAND_T] = t[jump]
        ints[jump, _C_CAND_N] = np.where(reanchor[jump], 0, run[jump])
        # any accepted sample of the stream breaks the run (see _keep)
        return reanchor

    def _reanchor(self, r: _Rows, s: np.ndarray, tm: FloatArray) -> FloatArray:
        """Re-anchor the streams of rows ``s`` at their jumps' samples; the samples'
        mapped times."""
        p = self.policy
        b, tms = r.b[s], tm[s]
        # the jump's time is taken as it is unless it is already past or beyond
        # max_future_s of the clock, when it is mapped onto the clock
        hi = self.clock_s[b] + p.max_future_s
        fits = (tms >= self.applied_s[b]) & (~np.isfinite(hi) | (tms <= hi))
        anchor = self._anchor(b)
        new: FloatArray = np.where(fits | np.isnan(anchor), tms, anchor)
        r.floats[s, _C_OFFSET] += new - tms
        r.window[s] = 0
        r.ints[s, _C_QN] = 0
        r.ints[s, _C_TN] = 0
        r.ints[s, _C_REANCHORS] += 1
        self.counts["reanchor"] += len(b)
        return new

    def _keep(
        self,
        r: _Rows,
        ok: np.ndarray,
        tm: FloatArray,
        q: np.ndarray,
        newest: np.ndarray,
        seen: np.ndarray,
        digest: np.ndarray,
        slot: np.ndarray,
    ) -> None:
        """The bookkeeping of the accepted samples, rows ``ok``."""
        p = self.policy
        ints, floats, window = r.ints, r.floats, r.window
        newer = ok & (q > newest)
        older = ok & ~newer
        # newer: shift the window up and count the gap as missed
        if newer.any():
            n = _rows(newer)
            up = np.minimum(np.maximum(q[n] - newest[n], 0), SEQ_WINDOW).astype(np.uint64)
            moved = np.where(
                up >= SEQ_WINDOW,
                np.uint64(0),
                window[n] << np.minimum(up, np.uint64(SEQ_WINDOW - 1)),
            )
            window[n] = moved | np.uint64(1)
            ints[n, _C_LAST_SEQ] = q[n]
            # a stream's first accepted sample since it started counts no gap: its seq was
            # not judged against recent ones (a restart whose own sample was rejected
            # would count the whole way from that sample's seq)
            judged_seq = ints[n, _C_QN] > 0
            ints[n, _C_MISSED] += np.where(judged_seq, np.maximum(q[n] - newest[n] - 1, 0), 0)
        # older, inside the window: set its bit; unseen, it fills a gap counted as missed
        if older.any():
            shift = (newest[older] - q[older]).astype(np.uint64)
            window[older] |= np.uint64(1) << shift
            fills = older & ~seen
            ints[fills, _C_MISSED] = np.maximum(0, ints[fills, _C_MISSED] - 1)
        k = _rows(ok)
        self._digest[r.f[k], slot[k]] = digest[k]
        rows = np.flatnonzero(ok)
        _push(ints, _C_QRING, ints[k, _C_QN], rows, q[k])
        _push(floats, _C_TRING, ints[k, _C_TN], rows, tm[k])
        ints[k, _C_QN] += 1
        ints[k, _C_TN] += 1
        ints[k, _C_CAND_N] = 0
        ints[k, _C_STEADY] += 1
        calm = ok & (ints[:, _C_STEADY] >= p.steady_after)
        if calm.any():
            ints[calm, _C_UNSTEADY] = 0
        np.maximum.at(self.clock_s, r.b[k], tm[k])

    # -- releasing -----------------------------------------------------------------------

    def release(self, fleet_clock_s: float | None = None) -> list[Sample]:
        """Samples whose clock has passed them by the lateness window, in time order.

        The clock is each boiler's own, or with ``fleet_clock_s`` one for the whole fleet
        (a twin that advances every boiler together): then everything up to
        ``fleet_clock_s − lateness_s`` is released and anything older arriving later is
        too late.
        """
        return self.release_arrays(fleet_clock_s).samples()

    def release_arrays(self, fleet_clock_s: float | None = None) -> Released:
        """``release`` as arrays."""
        if fleet_clock_s is None:
            return self._release(self.clock_s - self.policy.lateness_s)
        horizon = np.full(self.n_boilers, fleet_clock_s - self.policy.lateness_s)
        out = self._release(horizon)
        self.applied_s = np.maximum(self.applied_s, horizon)
        return out

    def flush(self) -> list[Sample]:
        """Everything still held, in time order (at shutdown)."""
        return self._release(np.full(self.n_boilers, np.inf)).samples()

    def _release(self, horizon: FloatArray) -> Released:
        if not self._pending:
            empty = np.zeros(0, dtype=np.int64)
            return Released(np.zeros(0), empty, empty, empty, np.zeros(0))
        t, b, j, q, v = (np.concatenate(parts) for parts in zip(*self._pending, strict=True))
        due = t <= horizon[b]
        if due.all():
            self._pending, self._n_pending = [], 0
        else:
            keep = ~due
            self._pending = [(t[keep], b[keep], j[keep], q[keep], v[keep])] if keep.any() else []
            self._n_pending = int(np.count_nonzero(keep))
            t, b, j, q, v = t[due], b[due], j[due], q[due], v[due]
        if len(t) and t.min() != t.max():  # one time (the usual release): arrival order
            order = np.lexsort((q, j, b, t))
            t, b, j, q, v = t[order], b[order], j[order], q[order], v[order]
        if len(t):
            np.maximum.at(self.applied_s, b, t)
            # the last in time order of each (boiler, signal) is its newest value
            flat = b * self.n_signals + j
            last = _last_of_each(flat, self.n_boilers * self.n_signals)
            self.last_t[b[last], j[last]] = t[last]
            self.last_value[b[last], j[last]] = v[last]
        self.counts["released"] += len(t)
        return Released(t, b, j, q, v)

    def quality(self, now_s: float | FloatArray) -> tuple[FloatArray, np.ndarray]:
        """Age of each signal's last applied value at ``now_s`` (per boiler), and stale flags."""
        now = np.broadcast_to(np.asarray(now_s, dtype=float), (self.n_boilers,))[:, None]
        age: FloatArray = now - self.last_t
        stale = ~(age <= self.policy.stale_after_s)  # never seen: infinite age, stale
        return age, stale

    @property
    def pending(self) -> int:
        return self._n_pending


@dataclass
class _Rows:
    """The bookkeeping rows of a pass's streams (distinct), gathered: judged in place,
    then written back."""

    f: np.ndarray  # the streams' rows (boiler · n_signals + signal)
    b: np.ndarray  # their boilers
    ints: np.ndarray
    floats: np.ndarray
    window: np.ndarray


def _rows(mask: np.ndarray) -> np.ndarray | slice:
    """The rows a mask selects: all of them as a slice (cheaper to index with)."""
    return slice(None) if mask.all() else mask


def _per_sample(x: np.ndarray | int | None, n: int) -> np.ndarray:
    """A source or epoch per sample, from one per sample, one for all, or None (0)."""
    if x is None:
        return np.zeros(n, dtype=np.int64)
    out: np.ndarray = np.asarray(x, dtype=np.int64)
    return out if out.shape == (n,) else np.broadcast_to(out, n)


def _push(block: np.ndarray, col: int, count: np.ndarray, rows: np.ndarray, x: np.ndarray) -> None:
    """Write x into the ring at ``block[rows, col:]`` (``count`` written before); the
    first after a reset fills it."""
    ring = block.shape[1] - col
    block[rows, col + count % ring] = x
    first = count == 0
    if first.any():
        block[rows[first], col:] = x[first][:, None]
