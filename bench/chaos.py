"""The fault-and-attack table (issue 13, "Show"): the twin, its gateway and the API as
processes over real zenoh on 127.0.0.1, hurt one case after another; one table of what
was expected, what happened, samples lost, time to detect and time to recover.

    .venv/bin/python bench/chaos.py --quick     # ~3 min on 2 busy cores: 3 feed trials
    .venv/bin/python bench/chaos.py             # ~10-15 min: 20 feed trials

Exit status 1 if any case fails. One twin (2 boilers, journal on an 8 MB tmpfs when the
mount is allowed) serves most cases in turn; the bench's own zenoh session listens, so the
gateway connects to it too and the bench hears the genuine samples it then forges from.
The twin restarted during a fault (snapshot resume, 0 false alarms in 10 restarts) is
bench/restart.py's case, not repeated here. Case helpers come from the tests
(tests/processes.py, tests/test_failsafe_feed.py, tests/test_failsafe_io.py,
tests/test_api_support.py): the same processes and the same checks, timed.
"""

from __future__ import annotations

import argparse
import contextlib
import os
import signal
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from functools import partial
from pathlib import Path
from typing import Any

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

import httpx  # noqa: E402
import zenoh  # noqa: E402

from services.bus import BoilerId, KeySpace, decode  # noqa: E402
from services.bus.codec import DecodeError  # noqa: E402
from services.bus.schemas import SensorSample, WhatIfRequest  # noqa: E402
from services.bus.zenoh_config import JSON, embedded_config  # noqa: E402
from services.journal import Journal  # noqa: E402
from tests.conftest import scenario_doc  # noqa: E402
from tests.processes import BoilerTwin, free_port  # noqa: E402
from tests.test_api_support import AUTH, KEY, ApiServer  # noqa: E402
from tests.test_failsafe_feed import Bus  # noqa: E402
from tests.test_failsafe_io import _children, _running, fill  # noqa: E402
from tests.zenoh_helpers import wait_until  # noqa: E402

KEYS = KeySpace()


class Api(ApiServer):
    """tests' ApiServer, given more than 30 s to come up on a busy machine."""

    def _wait_healthy(self, timeout_s: float) -> None:
        super()._wait_healthy(max(timeout_s, 180.0))


B1 = BoilerId("aurora", "b1")
RSS_TOLERANCE_MB = 32.0
"""Flat: the twin's RSS after a second flood within this of its RSS after the first."""


@dataclass
class Row:
    case: str
    expected: str
    happened: str
    lost: str = "0"
    detect: str = "-"
    recover: str = "-"
    ok: bool = False


def ms(seconds: float | None) -> str:
    return "never" if seconds is None else f"{seconds:.2f} s"


def p99(values: list[float]) -> float:
    """The nearest-rank 99th percentile (of fewer than 100 values: the largest)."""
    v = sorted(values)
    return v[min(len(v) - 1, int(0.99 * len(v)))]


def spread(values: list[float]) -> str:
    """p50 / p99 / max of the trials' figures."""
    if not values:
        return "never"
    return (
        f"p50 {statistics.median(values):.2f} / p99 {p99(values):.2f} / "
        f"max {max(values):.2f} s (n={len(values)})"
    )


class Samples:
    """The genuine sensor samples the bench hears: per epoch, the wall time of the first,
    and the last of each (boiler, signal)."""

    def __init__(self) -> None:
        self.lock = threading.Lock()
        self.first: dict[int, float] = {}
        self.count: dict[int, int] = {}
        self.last: dict[tuple[str, str], SensorSample] = {}

    def on_sample(self, sample: zenoh.Sample) -> None:
        try:
            msg = decode(sample.payload.to_bytes(), SensorSample)
        except DecodeError:
            return
        if msg.source.startswith("chaos") or msg.value == -300.0 or msg.seq > 10**11:
            return
        boiler = str(sample.key_expr).split("/")[2]
        with self.lock:
            self.first.setdefault(msg.epoch, time.monotonic())
            self.count[msg.epoch] = self.count.get(msg.epoch, 0) + 1
            self.last[(boiler, msg.signal)] = msg

    def total(self) -> int:
        with self.lock:
            return sum(self.count.values())

    def new_epoch_after(self, t: float) -> float | None:
        with self.lock:
            times = [w for w in self.first.values() if w > t]
        return min(times) if times else None


class Rig:
    """One twin, its gateway, the bench's session (listening; the others connect to it
    too), the states, alarm events and sensor samples it hears."""

    def __init__(self, work: Path) -> None:
        self.work = work
        self.twin_ep = f"tcp/127.0.0.1:{free_port()}"
        self.bench_ep = f"tcp/127.0.0.1:{free_port()}"
        self.disk = work / "disk"
        self.disk.mkdir()
        self.tmpfs = (
            subprocess.run(
                ["mount", "-t", "tmpfs", "-o", "size=8m", "tmpfs", str(self.disk)],
                capture_output=True,
                check=False,
            ).returncode
            == 0
        )
        self.journal = self.disk / "journal.sqlite"
        self.bus, self.samples, self.forged = Bus(), Samples(), 0
        self.session = zenoh.open(embedded_config(listen=[self.bench_ep]))
        self.session.declare_subscriber(KEYS.states(vessel="aurora"), self.bus.on_state)
        self.session.declare_subscriber(KEYS.alarms(vessel="aurora"), self.bus.on_alarm)
        self.session.declare_subscriber(KEYS.sensors(vessel="aurora"), self.samples.on_sample)
        self.twin = self.start_twin()
        self.gateway = self.start_sensors()

    def start_twin(self) -> BoilerTwin:
        twin = BoilerTwin(
            "twin", "--boilers", "2", "--listen", self.twin_ep, "--connect", self.bench_ep,
            "--journal", str(self.journal), "--status-every", "0", "--json-summary",
            "--max-waiting-forecasts", "8",
        )  # fmt: skip
        twin.wait_for("twin: ready", 180.0)
        return twin

    def start_sensors(self) -> BoilerTwin:
        gateway = BoilerTwin(
            "sensors", "--boilers", "2", "--connect", self.twin_ep, "--connect", self.bench_ep,
            "--speed", "5", "--status-every", "0",
        )  # fmt: skip
        gateway.wait_for("ready", 120.0)
        return gateway

    def first_state(self, boiler: str, after: float, status: str = "ok") -> float | None:
        with self.bus.lock:
            for t, st in self.bus.states.get(boiler, []):
                if t > after and st.status == status:
                    return t
        return None

    def wait_state(self, after: float, status: str = "ok", timeout_s: float = 60.0) -> float | None:
        wait_until(lambda: self.first_state("b1", after, status) is not None, timeout_s)
        return self.first_state("b1", after, status)

    def raised(self, after: float, boiler: str | None = None) -> list[str]:
        """The alarms raised (into unack) after ``after``: 'b1 LALL_A', ..."""
        with self.bus.lock:
            return [
                f"{b} {ev.alarm}"
                for t, b, ev in self.bus.events
                if t > after and ev.state == "unack" and boiler in (None, b)
            ]

    def event(self, alarm: str, state: str, after: float) -> float | None:
        with self.bus.lock:
            for t, _b, ev in self.bus.events:
                if t > after and ev.alarm == alarm and ev.state == state:
                    return t
        return None

    def lost_since(self, t: float) -> bool:
        return self.bus.comm_loss("b1", "unack", t) is not None

    def heard_since(self, t: float) -> bool:
        return self.samples.new_epoch_after(t) is not None

    def rss_mb(self) -> float:
        for line in Path(f"/proc/{self.twin.proc.pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024.0
        raise RuntimeError("no VmRSS")

    def close(self) -> None:
        self.gateway.kill()
        self.twin.kill()
        self.session.close()  # type: ignore[no-untyped-call]
        if self.tmpfs:
            subprocess.run(["umount", "-l", str(self.disk)], check=False)


# -- the cases ------------------------------------------------------------------------------


def twin_restart_idle(rig: Rig) -> Row:
    time.sleep(3.0)  # some states and a forecast first
    killed = time.monotonic()
    rig.twin.kill()
    rig.twin = rig.start_twin()
    ready = time.monotonic() - killed
    back = rig.wait_state(killed, "ok", 60.0)
    time.sleep(10.0)  # the warm-up: any alarm raised here is a false one
    false = rig.raised(killed)
    return Row(
        "twin killed (-9) and restarted, idle",
        "states again once ready; no alarm raised",
        f"ready after {ready:.1f} s (imports, numba cache); first ok state "
        f"{ms(None if back is None else back - killed)} after the kill; raised: "
        f"{', '.join(false) or 'none'} in 10 s after",
        "samples sent while it was down (not replayed: the gateway keeps no history)",
        "-",
        ms(None if back is None else back - killed),
        back is not None and not false,
    )


def feed_trials(rig: Rig, trials: int) -> list[Row]:
    detect, stale, resume, rtn, fails = [], [], [], [], []
    for _ in range(trials):
        if rig.wait_state(time.monotonic() - 1.0, "ok", 60.0) is None:
            fails.append("no ok state before the kill")
            break
        killed = time.monotonic()
        rig.gateway.kill()
        wait_until(partial(rig.lost_since, killed), 15.0)
        lost = rig.bus.comm_loss("b1", "unack", killed)
        if lost is None:
            fails.append("COMM_LOSS never came")
            break
        detect.append(lost - killed)
        st = rig.wait_state(killed, "stale", 10.0)
        if st is not None:
            stale.append(st - killed)
        restarted = time.monotonic()
        rig.gateway = rig.start_sensors()
        wait_until(partial(rig.heard_since, restarted), 30.0)
        heard = rig.samples.new_epoch_after(restarted)
        ok = rig.wait_state(restarted, "ok", 30.0)
        back = rig.bus.comm_loss("b1", "rtn_unack", restarted)
        if heard is None or ok is None:
            fails.append("never resumed")
            break
        resume.append(max(0.0, ok - heard))
        if back is not None:
            rtn.append(back - heard)
    d99 = p99(detect) if detect else 99.0
    r99 = p99(resume) if resume else 99.0
    return [
        Row(
            "sensors killed (-9)",
            "COMM_LOSS (critical) and status stale within 2 s wall",
            f"COMM_LOSS in {trials - len(fails)}/{trials}; stale state {spread(stale)}"
            + (f"; {fails}" if fails else ""),
            "none the twin could have had",
            spread(detect),
            "see next row",
            not fails and d99 <= 2.0,
        ),
        Row(
            "sensors restarted (seq and time from 0)",
            "a new epoch, accepted at once: ok state within 1 s of its first sample",
            f"resumed in {len(resume)}/{trials}; COMM_LOSS rtn {spread(rtn)} after the first "
            "new sample",
            "0 (duplicates: see the verdicts row)",
            "-",
            spread(resume),
            not fails and r99 <= 1.0,
        ),
    ]


def forge(
    rig: Rig, make: Callable[[SensorSample, int], SensorSample], n: int, every_s: float
) -> int:
    """Publish ``n`` forged samples per level signal of b1, built from the last genuine."""
    with rig.samples.lock:
        last = {sig: s for (b, sig), s in rig.samples.last.items() if b == "b1"}
    signals = [sig for sig in last if sig.startswith("level")] or list(last)[:1]
    sent = 0
    for k in range(n):
        for sig in signals:
            forged = make(last[sig], k)
            rig.session.put(
                KEYS.sensor(B1, sig), forged.model_dump_json(by_alias=True), encoding=JSON
            )
            sent += 1
        time.sleep(every_s)
    rig.forged += sent
    return sent


def hostile(rig: Rig, name: str, expected: str, make: Callable[[SensorSample, int], SensorSample],
            n: int, every_s: float) -> Row:  # fmt: skip
    rig.wait_state(time.monotonic() - 1.0, "ok", 30.0)
    heard0, start = rig.samples.total(), time.monotonic()
    sent = forge(rig, make, n, every_s)
    time.sleep(4.0)  # genuine samples after the burst
    with rig.bus.lock:
        after = [st for t, st in rig.bus.states.get("b1", []) if t > start]
    statuses = {st.status for st in after}
    age = max((max(st.input_age_s.values(), default=0.0) for st in after[-20:]), default=99.0)
    raised = rig.raised(start, "b1")
    # a burst of seq jumps is someone on the boiler's keys: FEED_JUMPS is what it raises
    want = ["FEED_JUMPS"] if "seq jump" in name else []
    false = [a for a in raised if "COMM_LOSS" not in a and not any(w in a for w in want)]
    genuine = rig.samples.total() - heard0
    told = all(any(w in a for a in raised) for w in want)
    ok = bool(after) and statuses == {"ok"} and not false and told and age < 1.0
    return Row(
        name,
        expected,
        f"{sent} forged sent; {genuine} genuine heard meanwhile, {len(after)} states after, "
        f"status {sorted(statuses)}, input age ≤ {age:.2f} s; "
        f"raised: {', '.join(raised) or 'none'}",
        "see the verdicts row",
        "-",
        "0 s (never blinded)" if ok else "never",
        ok,
    )


def bounds(rig: Rig, api: ApiServer) -> list[Row]:
    rows = []
    for name, value in (("step_s", 1e-5), ("horizon_s", 1e9)):
        started = time.monotonic()
        answers, good = [], True
        r = api.client.get("/boilers/aurora/b1/forecast", params={name: value})
        body: dict[str, Any] = (
            r.json() if r.headers.get("content-type", "").startswith("application/json") else {}
        )
        answers.append(f"REST GET {r.status_code} {body.get('field')}")
        good &= r.status_code == 422 and body.get("field") == f"query.{name}"
        r = api.client.post("/boilers/aurora/b1/forecast/what-if", json={name: value})
        body = r.json() if r.headers.get("content-type", "").startswith("application/json") else {}
        answers.append(f"REST what-if {r.status_code} {body.get('field')}")
        good &= r.status_code == 422 and body.get("field") == f"body.{name}"
        for what, payload in (
            ("zenoh get", None),
            ("zenoh what-if", f'{{"schema": "{WhatIfRequest.SCHEMA}", "{name}": {value}}}'),
        ):
            selector = KEYS.forecast(B1) + (f"?{name}={value}" if payload is None else "")
            replies = list(rig.session.get(selector, payload=payload, encoding=JSON, timeout=10.0))
            err = replies[0].err if replies else None
            text = err.payload.to_string() if err is not None else "no error reply"
            answers.append(f"{what}: {text[:60]!r}")
            good &= err is not None and f"{name}:" in text  # the field at fault, first
        took = time.monotonic() - started
        alive = rig.wait_state(time.monotonic(), "ok", 10.0) is not None
        rows.append(
            Row(
                f"{'tiny step 1e-5' if name == 'step_s' else 'huge horizon 1e9 s'} (REST, zenoh)",
                f"422 / an error reply naming {name}, never 5xx; the twin goes on",
                "; ".join(answers) + ("; states go on" if alive else "; states stopped"),
                "0",
                f"{took / 4:.2f} s per answer",
                "-",
                good and alive,
            )
        )
    return rows


def flood(rig: Rig, api: ApiServer, n: int) -> Row:
    plan = {"horizon_s": 600, "step_s": 1.0}

    def rest(_: int) -> int:
        with contextlib.suppress(httpx.HTTPError):
            return api.client.post("/boilers/aurora/b1/forecast/what-if", json=plan).status_code
        return -1

    def one_round() -> tuple[dict[int, int], dict[str, int], float]:
        started = time.monotonic()
        handlers = [
            rig.session.get(KEYS.forecast(B1) + f"?horizon_s={600 + k % 7};step_s=1", timeout=60.0)
            for k in range(n)
        ]
        with ThreadPoolExecutor(16) as pool:
            codes = list(pool.map(rest, range(n)))
        zen: dict[str, int] = {}
        for h in handlers:
            rs = list(h)
            err = rs[0].err if rs else None
            text = err.payload.to_string() if err is not None else ""
            kind = (
                "none" if not rs else "ok" if err is None else "busy" if "busy" in text else "error"
            )
            zen[kind] = zen.get(kind, 0) + 1
        rest_codes: dict[int, int] = {}
        for c in codes:
            rest_codes[c] = rest_codes.get(c, 0) + 1
        return rest_codes, zen, time.monotonic() - started

    before = rig.rss_mb()
    r1, z1, t1 = one_round()
    after1 = rig.rss_mb()
    r2, z2, t2 = one_round()
    after2 = rig.rss_mb()
    alive = rig.wait_state(time.monotonic(), "ok", 15.0)
    refused = r1.get(429, 0) + r2.get(429, 0) + z1.get("busy", 0) + z2.get("busy", 0)
    bad = (
        sum(v for c, v in (r1 | r2).items() if c >= 500 or c < 0)
        + z1.get("none", 0)
        + z2.get("none", 0)
    )
    bad += z1.get("error", 0) + z2.get("error", 0)
    flat = after2 - after1 <= RSS_TOLERANCE_MB
    return Row(
        f"what-if flood (2 rounds of {n} REST + {n} zenoh)",
        "429 / busy beyond the queue, never 5xx; RSS flat "
        f"(2nd round within {RSS_TOLERANCE_MB:g} MB)",
        f"REST {r1} then {r2}; zenoh {z1} then {z2}; RSS {before:.0f} -> {after1:.0f} -> "
        f"{after2:.0f} MB; states {'go on' if alive else 'stopped'}",
        "0 (refused ones are told to retry)",
        f"rounds {t1:.1f} s, {t2:.1f} s",
        "-",
        refused > 0 and bad == 0 and flat and alive is not None,
    )


def full_disk(rig: Rig) -> Row:
    if not rig.tmpfs:
        return Row(
            "journal on a full disk", "JOURNAL_FAULT, twin goes on", "no tmpfs here: not run"
        )
    filler = fill(rig.disk)
    killed = time.monotonic()
    rig.gateway.kill()  # COMM_LOSS transitions the journal cannot write
    wait_until(lambda: rig.event("JOURNAL_FAULT", "unack", killed) is not None, 20.0)
    fault = rig.event("JOURNAL_FAULT", "unack", killed)
    first = rig.event("COMM_LOSS", "unack", killed)
    rig.gateway = rig.start_sensors()
    back = rig.wait_state(time.monotonic(), "ok", 30.0)
    alive = rig.twin.proc.poll() is None
    freed = time.monotonic()
    filler.unlink()
    wait_until(lambda: rig.event("JOURNAL_FAULT", "rtn_unack", freed) is not None, 20.0)
    healed = rig.event("JOURNAL_FAULT", "rtn_unack", freed)
    time.sleep(1.0)
    with Journal(rig.journal, readonly=True) as j:
        kept = {
            (e.boiler.split("/")[-1], e.event.alarm, e.event.state, e.event.t_s)
            for e in j.history(limit=10_000)
        }
    with rig.bus.lock:
        seen = {
            (b, ev.alarm, ev.state, ev.t_s)
            for _t, b, ev in rig.bus.events
            if ev.alarm != "JOURNAL_FAULT"
        }
    lost = len(seen - kept)
    return Row(
        "journal on a full disk (8 MB tmpfs, filled)",
        "JOURNAL_FAULT raised, states go on, transitions held and written once there is room",
        f"JOURNAL_FAULT {'raised' if fault else 'never raised'}; "
        f"twin {'running' if alive else 'DEAD'}, "
        f"ok states {'again after the gateway restart' if back else 'stopped'}; rtn "
        f"{'seen' if healed else 'never'}; {len(seen)} transitions on the bus, {len(seen & kept)} "
        "in the journal",
        f"{lost} transitions",
        ms(None if fault is None or first is None else fault - first),
        ms(None if healed is None else healed - freed),
        fault is not None and healed is not None and alive and back is not None and lost == 0,
    )


def corrupt_journal(work: Path) -> Row:
    bad = work / "corrupt.sqlite"
    bad.write_text("minutes of the meeting\n" * 200)
    empty = work / "empty.sqlite"
    empty.touch()
    results = []
    for path in (bad, empty):
        started = time.monotonic()
        proc = BoilerTwin("twin", "--boilers", "1", "--journal", str(path), "--status-every", "0")
        rc = proc.wait(120.0)
        results.append((rc, [ln for ln in proc.stderr if ln.strip()], time.monotonic() - started))
    ok = all(rc == 2 and len(err) == 1 and "Traceback" not in err[0] for rc, err, _ in results)
    said = " / ".join(f"exit {rc}: {err[-1][:70] if err else ''!r}" for rc, err, _ in results)
    return Row(
        "corrupt journal at start (text file; empty file)",
        "one line naming the file, exit 2",
        said,
        "0 (the file is left as it was)",
        " / ".join(f"{t:.1f} s" for _, _, t in results),
        "-",
        ok and bad.read_text().startswith("minutes"),
    )


def api_killed(work: Path) -> Row:
    tmp = work / "api-tmp"
    tmp.mkdir()
    old = os.environ.get("TMPDIR")
    os.environ["TMPDIR"] = str(tmp)
    try:
        first = Api(key=KEY, max_run_wall_s=600, max_steps=2_000_000)
        pid = first.proc.pid
        doc = scenario_doc("steam_valve_step", duration_s=20_000.0, dt_s=0.01, output_dt_s=10.0)
        run = first.client.post("/scenarios/runs", json=doc, headers=AUTH).json()["run_id"]
        wait_until(
            lambda: first.client.get(f"/scenarios/runs/{run}").json()["state"] == "running", 60.0
        )
        workers = _children(pid)
        work_dirs = list(tmp.glob(f"boiler-twin-api-{pid}-*"))
        killed = time.monotonic()
        os.kill(pid, signal.SIGKILL)
        first.proc.wait(10)
        wait_until(lambda: not any(_running(w) for w in workers), 10.0)
        gone = time.monotonic() - killed
        left = [w for w in workers if _running(w)]
        first.stop()
        started = time.monotonic()
        with Api(key=KEY):
            up = time.monotonic() - started
            swept = not any(d.exists() for d in work_dirs)
    finally:
        if old is None:
            os.environ.pop("TMPDIR", None)
        else:
            os.environ["TMPDIR"] = old
    ok = bool(workers) and not left and bool(work_dirs) and swept
    return Row(
        "API killed (-9) during a run",
        "its workers die with it; the next start sweeps its work dir",
        f"{len(workers)} workers, {len(left)} left; work dir {'swept' if swept else 'LEFT'} "
        "at the next start",
        "the run in progress (by design)",
        f"workers gone {gone:.2f} s after",
        f"next API healthy in {up:.1f} s",
        ok,
    )


def verdicts(rig: Rig) -> Row:
    hostile_sent = rig.forged
    rig.gateway.stop(signal.SIGINT)
    rc = rig.twin.stop(signal.SIGINT, 30.0)
    summary = rig.twin.summary()
    v = summary.get("verdicts", {})
    genuine_rejected = {k: n for k, n in v.items() if k not in ("accepted", "out_of_order")}
    hostile_codes = ("seq_jump", "future", "foreign_source", "too_far")
    forged = sum(n for k, n in genuine_rejected.items() if k in hostile_codes)
    other = {k: n for k, n in genuine_rejected.items() if k not in hostile_codes}
    return Row(
        "verdicts of the twin's run (its JSON summary)",
        f"forged rejected by code; {hostile_sent} forged sent; missed counter bounded",
        f"exit {rc}; {v}; missed {summary.get('missed')}",
        f"{sum(other.values())} genuine ({other})",
        "-",
        "-",
        rc == 0 and forged >= hostile_sent * 0.9 and summary.get("missed", 0) < 10**6,
    )


# -- the table -------------------------------------------------------------------------------


HOSTILE: list[tuple[str, str, Callable[[SensorSample, int], SensorSample], int]] = [
    (
        "hostile seq jump (7 x seq 2**53-1, forged as the gateway)",
        "SEQ_JUMP, rejected; genuine samples accepted; FEED_JUMPS raised, nothing else",
        lambda s, k: s.model_copy(update={"seq": 2**53 - 1 - k, "value": -300.0}),
        7,
    ),
    (
        "hostile time jump (3 x 59 s ahead)",
        "FUTURE, rejected; genuine ones not too_late after",
        lambda s, k: s.model_copy(update={"seq": s.seq + 1 + k, "t_s": s.t_s + 59.0 * (k + 1)}),
        3,
    ),
    (
        "takeover stream (seq from 1e12, level -300 mm, 10 Hz for 5 s)",
        "FOREIGN_SOURCE while the owner lives; no LALL",
        lambda s, k: s.model_copy(
            update={
                "seq": 10**12 + k,
                "value": -300.0,
                "source": "chaos@mallory",
                "epoch": 1,
                "t_s": s.t_s + 0.1 * k,
            }
        ),
        50,
    ),
]


def guard(case: str, fn: Callable[..., Row | list[Row]], *args: Any) -> list[Row]:
    """The case's rows, or one failed row saying what it raised."""
    try:
        out = fn(*args)
    except Exception as exc:  # a case that breaks is a failed row, the others still run
        first = (str(exc).strip().splitlines() or [""])[0][:160]
        return [Row(case, "-", f"raised {type(exc).__name__}: {first}")]
    return out if isinstance(out, list) else [out]


def run(trials: int, flood_n: int) -> list[Row]:
    rows: list[Row] = []
    with tempfile.TemporaryDirectory(prefix="chaos-") as tmp:
        work = Path(tmp)
        with ThreadPoolExecutor(1) as side:
            corrupt = side.submit(corrupt_journal, work)  # while the rig starts
            rig = Rig(work)
            try:
                rig.wait_state(0.0, "ok", 120.0)
                rows += guard("twin killed and restarted, idle", twin_restart_idle, rig)
                rows += guard("corrupt journal", corrupt.result)
                rows += guard("sensors killed / restarted", feed_trials, rig, trials)
                for name, expected, make, n in HOSTILE:
                    rows += guard(name, hostile, rig, name, expected, make, n, 0.1 if n > 10 else 0)
                with Api("--connect", rig.twin_ep) as api:
                    rows += guard("tiny step, huge horizon", bounds, rig, api)
                    rows += guard("what-if flood", flood, rig, api, flood_n)
                rows += guard("journal on a full disk", full_disk, rig)
                rows += guard("verdicts", verdicts, rig)
            finally:
                rig.close()
        rows += guard("API killed", api_killed, work)
    rows.append(
        Row(
            "twin killed during a fault, restarted",
            "no false alarm, the fault not forgotten",
            "measured by bench/restart.py (restart branch), not here",
            "-",
            ok=True,
        )
    )
    return rows


def table(rows: list[Row]) -> str:
    lines = [
        "| case | expected | happened | samples lost | time to detect | time to recover | pass |",
        "|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        cells = (
            r.case,
            r.expected,
            r.happened,
            r.lost,
            r.detect,
            r.recover,
            "yes" if r.ok else "NO",
        )
        lines.append("| " + " | ".join(c.replace("|", "/") for c in cells) + " |")
    return "\n".join(lines)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--quick", action="store_true", help="3 feed trials, smaller flood")
    parser.add_argument("--trials", type=int, default=None, help="feed trials (default 20)")
    args = parser.parse_args()
    trials = args.trials or (3 if args.quick else 20)
    started = time.monotonic()
    load = os.getloadavg()
    rows = run(trials, 60 if args.quick else 200)
    print(table(rows))
    print(
        f"\n{time.monotonic() - started:.0f} s wall; load average at the start "
        f"{load[0]:.1f} {load[1]:.1f} {load[2]:.1f} on {os.cpu_count()} cores"
    )
    return 0 if all(r.ok for r in rows) else 1


if __name__ == "__main__":
    sys.exit(main())
