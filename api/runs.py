"""Scenario runs started over REST: limits, a process pool, status and their files.

``RunManager`` checks a scenario against the configured limits (duration, steps,
output samples, runs at once), hands it to a worker process (``api.worker``), follows
its progress through a shared array, and keeps the finished runs' directories until
they are older than ``run_retention_s`` or more than ``max_kept_runs`` are kept.

Nothing outlives the server: its workers die with it (``api.worker.die_with_parent``),
and its temporary work directory, ``boiler-twin-api-{pid}-…``, holds a lock file the
server keeps locked while it lives, so the next server to start removes the directories
whose lock is free (``sweep_work_dirs``) when the last one was killed before removing
its own.
"""

from __future__ import annotations

import asyncio
import fcntl
import multiprocessing
import os
import shutil
import tempfile
import time
import uuid
from collections.abc import Callable
from concurrent.futures import Future, ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import IO, Any, Literal

from api import worker
from api.errors import ApiError, limit_exceeded
from api.settings import ApiSettings
from twin_core.model.scenario import Scenario

RunState = Literal["queued", "running", "succeeded", "failed", "cancelled"]
ACTIVE: tuple[RunState, ...] = ("queued", "running")
FILES = {
    "result": "result.json",
    "csv": "trajectory.csv",
    "recording": "recording.rrd",
    "calibration": "calibration.json",
}


@dataclass(frozen=True)
class CalibrationJob:
    """A calibration of the API's voyage store (services.calibrate): which run, vessel
    and boilers, and the fit's options."""

    store: Path
    run: str | None = None
    vessel: str | None = None
    boilers: tuple[str, ...] = ()
    tolerance: float = 0.05
    hold: tuple[str, ...] = ()


@dataclass
class Run:
    """One run as the server knows it: a scenario's, or a calibration's (``calibration``
    set, ``scenario`` None)."""

    run_id: str
    scenario: Scenario | None
    created_unix_s: float
    state: RunState = "queued"
    progress: float = 0.0
    slot: int | None = None
    future: Future[dict[str, Any]] | None = None
    started_unix_s: float | None = None
    finished_unix_s: float | None = None
    error: str | None = None
    figures: dict[str, Any] = field(default_factory=dict)
    cancel_requested: bool = False
    calibration: CalibrationJob | None = None


class RunManager:
    """Starts runs in worker processes and answers for their status and files."""

    def __init__(self, settings: ApiSettings, loop: asyncio.AbstractEventLoop) -> None:
        self.settings = settings
        self.loop = loop
        self._own_dir = settings.work_dir is None
        self._lock_file: IO[bytes] | None = None
        if settings.work_dir is None:
            # the temporary directories of servers that died without removing theirs go
            # first; this one's is named for this pid and locked while this process lives
            sweep_work_dirs(Path(tempfile.gettempdir()))
            self.root = Path(tempfile.mkdtemp(prefix=f"{WORK_DIR_PREFIX}{os.getpid()}-"))
            self._lock_file = _hold_lock(self.root / LOCK_NAME)
        else:
            self.root = settings.work_dir
        self.root.mkdir(parents=True, exist_ok=True)
        n = settings.max_concurrent_runs
        self._ctx = multiprocessing.get_context("spawn")
        self._shared: Any = self._ctx.RawArray("d", worker.SLOT * n)
        self._free = list(range(n))
        self._executor: ProcessPoolExecutor | None = None
        self._runs: dict[str, Run] = {}

    def _pool(self) -> ProcessPoolExecutor:
        if self._executor is None:
            self._executor = ProcessPoolExecutor(
                max_workers=self.settings.max_concurrent_runs,
                mp_context=self._ctx,
                initializer=worker.init_worker,
                initargs=(self._shared, os.getpid()),  # workers die with this process
            )
        return self._executor

    # -- limits -----------------------------------------------------------------------

    def check_limits(self, s: Scenario) -> None:
        cfg = self.settings
        if s.duration_s > cfg.max_duration_s:
            raise limit_exceeded(
                "max_duration_s",
                cfg.max_duration_s,
                f"duration_s = {s.duration_s:g} s",
                field="body.duration_s",
            )
        if s.n_steps > cfg.max_steps:
            raise limit_exceeded(
                "max_steps",
                cfg.max_steps,
                f"duration_s / dt_s = {s.n_steps} steps",
                field="body.dt_s",
            )
        samples = s.n_steps // s.output_stride + 1
        if samples > cfg.max_output_samples:
            raise limit_exceeded(
                "max_output_samples",
                cfg.max_output_samples,
                f"{samples} output samples (raise output_dt_s)",
                field="body.output_dt_s",
            )

    # -- lifecycle --------------------------------------------------------------------

    def submit(self, scenario: Scenario) -> Run:
        """Start a run, or ApiError naming the limit it breaks."""
        self.check_limits(scenario)
        doc = scenario.model_dump(mode="json", by_alias=True, exclude_none=True)
        return self._start(Run(uuid.uuid4().hex, scenario, time.time()), worker.execute, doc)

    def submit_calibration(self, job: CalibrationJob) -> Run:
        """Start a calibration of the store, or ApiError (429) if every slot is busy."""
        run = Run(uuid.uuid4().hex, None, time.time(), calibration=job)
        return self._start(run, worker.calibrate, asdict(job))

    def _start(self, run: Run, fn: Callable[..., dict[str, Any]], doc: dict[str, Any]) -> Run:
        self._prune()
        active = sum(r.state in ACTIVE for r in self._runs.values())
        if active >= self.settings.max_concurrent_runs or not self._free:
            raise limit_exceeded(
                "max_concurrent_runs",
                self.settings.max_concurrent_runs,
                f"{active} runs are active; one more",
                field=None,
                status=429,
            ).with_headers({"Retry-After": "5"})
        slot = self._free.pop()
        base = worker.SLOT * slot
        self._shared[base + worker.PROGRESS] = worker.PROGRESS_QUEUED
        self._shared[base + worker.STOP_FLAG] = 0.0
        self._shared[base + worker.STARTED] = 0.0
        run.slot = slot
        args = (run.run_id, doc, str(self.root / run.run_id), slot, self.settings.max_run_wall_s)
        try:
            fut = self._pool().submit(fn, *args)
        except (BrokenProcessPool, RuntimeError):
            self._executor = None
            fut = self._pool().submit(fn, *args)
        run.future = fut
        self._runs[run.run_id] = run
        fut.add_done_callback(lambda f: self.loop.call_soon_threadsafe(self._finish, run, f))
        return run

    def _worker_start(self, slot: int) -> float | None:
        """When the worker took the slot's run (Unix seconds), if it has."""
        t = float(self._shared[worker.SLOT * slot + worker.STARTED])
        return t if t > 0.0 else None

    def _finish(self, run: Run, fut: Future[dict[str, Any]]) -> None:
        run.finished_unix_s = time.time()
        if run.slot is not None and run.started_unix_s is None:  # ended before seen running
            run.started_unix_s = self._worker_start(run.slot)
        if fut.cancelled():
            run.state, run.error = "cancelled", "cancelled before it started"
        else:
            exc = fut.exception()
            if exc is None:
                run.state, run.progress, run.figures = "succeeded", 1.0, fut.result()
                run.started_unix_s = run.started_unix_s or run.figures.get("started_unix_s")
            elif isinstance(exc, worker.RunStoppedError):
                run.state, run.error = "cancelled", str(exc)
            elif isinstance(exc, ValueError):
                run.state, run.error = "failed", str(exc)
            elif isinstance(exc, BrokenProcessPool):
                run.state, run.error = "failed", "the worker process died"
                self._executor = None
            else:
                run.state, run.error = "failed", f"{type(exc).__name__}: {exc}"
        if run.state != "succeeded":
            shutil.rmtree(self.root / run.run_id, ignore_errors=True)
        if run.slot is not None:
            self._free.append(run.slot)
            run.slot = None

    def refresh(self, run: Run) -> Run:
        """Update a running run's progress from its worker."""
        if run.state in ACTIVE and run.slot is not None:
            p = float(self._shared[worker.SLOT * run.slot + worker.PROGRESS])
            if p >= 0.0:
                if run.state == "queued":
                    run.state = "running"
                    run.started_unix_s = self._worker_start(run.slot) or time.time()
                run.progress = max(run.progress, min(p, 1.0))
        return run

    def get(self, run_id: str, calibration: bool = False) -> Run:
        """A scenario's run (``calibration``: a calibration's), or ApiError 404."""
        run = self._runs.get(run_id)
        if run is None or (run.calibration is not None) != calibration:
            what = "calibration" if calibration else "run"
            raise ApiError(404, f"unknown_{what}", f"no {what} {run_id!r}", field="path.run_id")
        return self.refresh(run)

    def runs(self, calibration: bool = False) -> list[Run]:
        """The scenarios' runs (``calibration``: the calibrations), oldest first."""
        self._prune()
        mine = (r for r in self._runs.values() if (r.calibration is not None) == calibration)
        return [self.refresh(r) for r in sorted(mine, key=_created)]

    def active(self) -> int:
        return sum(r.state in ACTIVE for r in self._runs.values())

    def cancel_or_delete(self, run_id: str, calibration: bool = False) -> Run:
        """Cancel an active run (it stops at its next progress report), or forget a
        finished one and delete its files."""
        run = self.get(run_id, calibration)
        if run.state in ACTIVE:
            run.cancel_requested = True
            if run.future is not None and run.future.cancel():
                return run
            if run.slot is not None:
                self._shared[worker.SLOT * run.slot + worker.STOP_FLAG] = worker.STOP
            return run
        self._runs.pop(run_id, None)
        shutil.rmtree(self.root / run_id, ignore_errors=True)
        return run

    def file(self, run_id: str, kind: str) -> Path:
        """A finished run's output file, or ApiError 409 if it has none (yet)."""
        run = self.get(run_id, kind == "calibration")
        if run.state in ACTIVE:
            raise ApiError(
                409,
                "run_not_finished",
                f"run {run_id} is {run.state} ({100 * run.progress:.0f} %); ask again later",
                headers={"Retry-After": "1"},
            )
        if run.state != "succeeded":
            raise ApiError(409, f"run_{run.state}", f"run {run_id} {run.state}: {run.error}")
        path = self.root / run_id / FILES[kind]
        if not path.is_file():
            raise ApiError(404, "no_such_file", f"run {run_id} has no {FILES[kind]}")
        return path

    def _prune(self) -> None:
        now = time.time()
        done = sorted(
            (r for r in self._runs.values() if r.state not in ACTIVE), key=_created, reverse=True
        )
        for i, run in enumerate(done):
            finished = run.finished_unix_s or now
            if i >= self.settings.max_kept_runs or now - finished > self.settings.run_retention_s:
                self._runs.pop(run.run_id, None)
                shutil.rmtree(self.root / run.run_id, ignore_errors=True)

    def close(self) -> None:
        for i in range(self.settings.max_concurrent_runs):
            self._shared[worker.SLOT * i + worker.STOP_FLAG] = worker.STOP
        if self._executor is not None:
            self._executor.shutdown(wait=True, cancel_futures=True)
        if self._own_dir:
            shutil.rmtree(self.root, ignore_errors=True)
        if self._lock_file is not None:
            self._lock_file.close()
            self._lock_file = None


def _created(run: Run) -> float:
    return run.created_unix_s


WORK_DIR_PREFIX = "boiler-twin-api-"
"""The temporary work directories: ``boiler-twin-api-{pid}-{random}`` in the temp dir."""
LOCK_NAME = ".lock"
"""In each: a file its server holds an exclusive flock on while it lives."""


def _hold_lock(path: Path) -> IO[bytes]:
    """Hold an exclusive lock on ``path`` (created) as long as the file stays open."""
    f = path.open("ab")
    fcntl.flock(f.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
    return f


def sweep_work_dirs(tmp: Path) -> list[Path]:
    """Remove the work directories in ``tmp`` whose server has died (its lock is free:
    the kernel drops a flock with its holder, however it ends); the ones removed."""
    swept = []
    for d in tmp.glob(f"{WORK_DIR_PREFIX}*"):
        if not d.is_dir() or d.is_symlink():
            continue
        try:
            with (d / LOCK_NAME).open("rb") as f:
                fcntl.flock(f.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            continue  # its server lives
        except OSError:
            # no lock (yet, or from a version before it): it goes only if the pid in its
            # name is one and no longer runs
            pid = _pid_in_name(d.name)
            if pid is None or _alive(pid):
                continue
        shutil.rmtree(d, ignore_errors=True)
        swept.append(d)
    return swept


def _pid_in_name(name: str) -> int | None:
    head = name.removeprefix(WORK_DIR_PREFIX).split("-", 1)[0]
    return int(head) if head.isdigit() else None


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True
