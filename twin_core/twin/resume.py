"""What the twin has learned, as plain arrays, and how a restarted twin resumes from it.

A twin restarted on the same journal gets its alarms back from the journal's rows; what
its detectors and its filter had learned it gets back from a *snapshot*:

    learned = learned_of(state)          the filter, the detectors' memory, the sensors
                                         left out of the estimate, each boiler's start, the
                                         last sample time of each signal, each boiler's
                                         stream (source and epoch)
    arrays = to_arrays(learned)          {"filter.s": …, "diagnostics.balances.baseline": …}
    learned = from_arrays(arrays, like)  back, checked leaf by leaf against ``like`` (the
                                         restarted twin's own): SnapshotError if not alike
    key = fingerprint(params, names)     the fleet's configuration the snapshot belongs to

The stream aligner is not in it: a restarted twin takes every stream as new.

``Restart`` is what a restarted twin keeps about it (``TwinState.restart``): the
snapshot's learned state for the boilers not heard from since, and each boiler's
warm-up. At a boiler's first samples after the restart (``start``):

- **resumed** when the snapshot holds it, its samples come from the same stream (the
  same source and epoch) and the first one lies within ``max_gap_s`` of sensor time after
  the snapshot's time of that boiler: its rows are the snapshot's (``merge_rows``), the
  filter's states start again from the samples with the snapshot's disturbance
  estimates (twin_core.twin.step._initialize), and the detectors' clocks go on; the
  twin's own downtime does not age a signal nor count as a frozen one (each signal's
  last sample time, and its last change, move on by the gap);
- **started afresh** otherwise (a restarted gateway, a snapshot too old, missing or
  refused): initialized from its samples as at a first start, with a warm-up of
  ``warmup_s`` sensor seconds during which its detectors learn but do not judge (their
  condition values are NaN, so every alarm stays as the journal left it), except the
  transmitters' own readings (the level and pressure limit alarms, which have no memory).

Pure: arrays in, arrays out; the shell (services/twin/loop.py) reads and writes them.
"""

from __future__ import annotations

import dataclasses
import hashlib
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, replace
from typing import TYPE_CHECKING, Any, TypeVar

import numpy as np

from twin_core.model.terms import FloatArray
from twin_core.twin.diagnostics import DiagnosticState
from twin_core.twin.estimation import FilterState

if TYPE_CHECKING:
    from twin_core.twin.step import TwinParams

LAYOUT = "boiler-twin/snapshot/1"
"""The snapshot's layout; part of the fingerprint."""

T = TypeVar("T")


class SnapshotError(ValueError):
    """A snapshot that does not fit this twin; the message says why, in one line."""


@dataclass(frozen=True)
class Learned:
    """What the twin has learned of each boiler, every array over the boilers (b, …).

    filter: the estimate; diagnostics: the detectors' memory; exclude (b, signals): the
    sensors left out of the estimate; initialized, since_s (b,): each boiler's start;
    last_t (b, signals): the sensor time of each signal's last sample (−inf: none);
    source, epoch (b,): the stream the boiler's latest sample came from (the aligner's
    source code, and the gateway's boot id).
    """

    filter: FilterState
    diagnostics: DiagnosticState
    exclude: np.ndarray
    initialized: np.ndarray
    since_s: FloatArray
    last_t: FloatArray
    source: np.ndarray
    epoch: np.ndarray


@dataclass(frozen=True)
class Restart:
    """What a restarted twin keeps about its restart (``TwinState.restart``).

    learned: the snapshot's (None: none, or refused); waiting (b,): boilers not heard
    from since the restart; max_gap_s, warmup_s: the resume policy (module docstring);
    judge_from_s (b,): the sensor time from which each boiler's detectors judge (−inf:
    always); heard_s (b, signals): each signal's last sample time before the restart,
    moved on by the downtime (−inf: none); resumed, fresh (b,): how each boiler started
    after the restart.
    """

    learned: Learned | None
    waiting: np.ndarray
    max_gap_s: float
    warmup_s: float
    judge_from_s: FloatArray
    heard_s: FloatArray
    resumed: np.ndarray
    fresh: np.ndarray

    @staticmethod
    def none(n: int, n_signals: int) -> Restart:
        """Not restarted: nothing waits, every detector judges."""
        no = np.zeros(n, dtype=bool)
        return Restart(
            None,
            no,
            0.0,
            0.0,
            np.full(n, -np.inf),
            np.full((n, n_signals), -np.inf),
            no.copy(),
            no.copy(),
        )

    def armed(self, learned: Learned | None, max_gap_s: float, warmup_s: float) -> Restart:
        """Every boiler waiting for its first samples, ``learned`` to resume from."""
        for name, v in (("max_gap_s", max_gap_s), ("warmup_s", warmup_s)):
            if not (np.isfinite(v) and v >= 0):
                raise ValueError(f"restart {name} must be a non-negative number, got {v}")
        return replace(
            self,
            learned=learned,
            waiting=np.ones_like(self.waiting),
            max_gap_s=float(max_gap_s),
            warmup_s=float(warmup_s),
        )

    def start(
        self,
        fresh: np.ndarray,
        times: FloatArray,
        owner: np.ndarray,
        epoch: np.ndarray,
    ) -> tuple[Restart, np.ndarray]:
        """The boilers ``fresh`` (b,) heard for the first time, at ``times`` (b,), from the
        streams ``owner``/``epoch`` (b,; −1: a boiler whose streams disagree): which of
        them resume from the snapshot (b,), and the restart with them started."""
        starting = fresh & self.waiting
        if not starting.any():
            return self, np.zeros_like(fresh)
        lr = self.learned
        if lr is None:
            resume = np.zeros_like(fresh)
        else:
            gap = times - lr.filter.t_s
            same = (owner == lr.source) & (epoch == lr.epoch)
            resume = starting & lr.initialized & same & (gap >= 0.0) & (gap <= self.max_gap_s)
        afresh = starting & ~resume
        heard = self.heard_s
        if lr is not None and resume.any():
            # the twin's downtime does not age a signal: its last sample moves on by the gap
            gap2 = (times - lr.filter.t_s)[:, None]
            heard = np.where(resume[:, None], lr.last_t + gap2, heard)
        new = replace(
            self,
            waiting=self.waiting & ~fresh,
            judge_from_s=np.where(afresh, times + self.warmup_s, self.judge_from_s),
            heard_s=heard,
            resumed=self.resumed | resume,
            fresh=self.fresh | afresh,
        )
        return new, resume


# -- a generic walk over the frozen dataclasses of a state -----------------------------


def _fields(x: object) -> list[tuple[str, Any]]:
    return [(f.name, getattr(x, f.name)) for f in dataclasses.fields(x)]  # type: ignore[arg-type]


def _is_record(x: object) -> bool:
    return dataclasses.is_dataclass(x) and not isinstance(x, type)


def merge_rows(mask: np.ndarray, a: T, b: T) -> T:
    """Boilers of ``a`` where ``mask`` (b,), of ``b`` elsewhere, every leaf of two frozen
    dataclasses of one type (nested ones too): an array leaf is over the boilers first
    (ValueError if not); a scalar leaf is fleet-wide, ``a``'s if any row is taken from it;
    a None leaf stays None where either is."""
    mask = np.asarray(mask, dtype=bool)
    if _is_record(a):
        if type(a) is not type(b):
            raise ValueError(f"merge_rows: {type(a).__name__} with {type(b).__name__}")
        out = {name: merge_rows(mask, va, getattr(b, name)) for name, va in _fields(a)}
        return replace(a, **out)  # type: ignore[type-var]
    if a is None or b is None:
        return None  # type: ignore[return-value]
    if isinstance(a, np.ndarray) and a.ndim > 0:
        bb = np.asarray(b)
        if a.shape[0] != len(mask) or bb.shape != a.shape:
            raise ValueError(f"merge_rows: arrays {a.shape} and {bb.shape} over {len(mask)}")
        picked: Any = np.where(mask.reshape((-1,) + (1,) * (a.ndim - 1)), a, bb)
        return picked
    return a if mask.any() else b


def to_arrays(learned: Learned) -> dict[str, np.ndarray]:
    """Every leaf of ``learned`` by its path ("filter.s", "diagnostics.t_s", …); a scalar
    as a 0-d array, a None leaf left out."""
    out: dict[str, np.ndarray] = {}

    def walk(x: object, path: str) -> None:
        if _is_record(x):
            for name, v in _fields(x):
                walk(v, f"{path}.{name}" if path else name)
        elif x is not None:
            out[path] = np.asarray(x)

    walk(learned, "")
    return out


def from_arrays(arrays: Mapping[str, np.ndarray], like: Learned) -> Learned:
    """The Learned of ``arrays`` (``to_arrays``), shaped as ``like``: every leaf of
    ``like`` there with its shape and kind of number, and nothing else; SnapshotError
    naming the first leaf that is not."""
    left = set(arrays)

    def build(x: Any, path: str) -> Any:
        if _is_record(x):
            parts = {n: build(v, f"{path}.{n}" if path else n) for n, v in _fields(x)}
            return replace(x, **parts)
        if x is None:
            if path in arrays:
                raise SnapshotError(f"snapshot has {path}, which this twin does not keep")
            return None
        if path not in arrays:
            raise SnapshotError(f"snapshot has no {path}")
        left.discard(path)
        got, want = np.asarray(arrays[path]), np.asarray(x)
        if got.shape != want.shape or got.dtype.kind != want.dtype.kind:
            raise SnapshotError(
                f"snapshot's {path} is {got.dtype}{list(got.shape)}, "
                f"this twin keeps {want.dtype}{list(want.shape)}"
            )
        if want.ndim == 0:
            return type(x)(got.item()) if isinstance(x, int | float | bool) else got
        return got.astype(want.dtype, copy=True)

    out: Learned = build(like, "")
    if left:
        raise SnapshotError(f"snapshot has {sorted(left)[0]}, which this twin does not keep")
    return out


def fingerprint(params: TwinParams, names: Sequence[str]) -> str:
    """A digest of what a snapshot belongs to: the boilers' names, the model, its
    parameters per boiler, the sensors' scaling, noise and known offsets, the alarm set and the
    snapshot's layout. Two twins with the same fingerprint can take each other's."""
    h = hashlib.sha256()

    def put(*parts: object) -> None:
        for p in parts:
            if isinstance(p, np.ndarray):
                a = np.ascontiguousarray(p, dtype=np.float64)
                h.update(repr(a.shape).encode())
                h.update(a.tobytes())
            else:
                h.update(repr(p).encode())
            h.update(b"\x00")

    fp = params.fp
    put(LAYOUT, list(names), params.n, params.model.name)
    for name in sorted(fp.am.coeffs):
        put(name, np.asarray(fp.am.coeffs[name]))
    put(fp.gain, fp.offset, fp.R, fp.input_var)
    if params.pressure_offset.any():  # (left out when none, so older snapshots still fit)
        put("pressure_offset", np.asarray(params.pressure_offset))
    put(params.table.defs, params.table.setpoint)
    return h.hexdigest()
