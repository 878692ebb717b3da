"""Every fault kind as a subscriber in another process sees it on the bus, with its ground
truth, and every sample of a run delivered: ``boiler-twin sensors`` as a child process on
real zenoh sessions (loopback only), half of the faults from its command line, half
injected at runtime over zenoh.

One run of 17 identical boilers (``--spread 0``: the same coefficients, independent
noise), seed model at steady state with a fixed feed valve, so that a process fault shows
against the healthy boiler b1 without a feed governor hiding it; the steam demand steps
up at 30 s so that a stuck steam valve shows. The test's session listens and the service
connects to it: the subscriber is there before the first sample, so every sample the
service counts must arrive, in order, at its sensor's rate.
"""

from __future__ import annotations

import json
import signal
import threading

import numpy as np
import pytest
import zenoh

from services.bus import BoilerId, DecodeError, FaultCommand, FaultTruth, KeySpace, SensorSample
from services.bus.zenoh_config import decode_sample, embedded_config, put_json
from tests.test_sensors_service import RATE_HZ, Collector, Service, free_port
from tests.zenoh_helpers import wait_until
from twin_core.model.rating import SIGNALS

KEYS = KeySpace()
DURATION_S = 60.0
ONSET_S = 10.0  # the faults from the command line
STEP_S = 30.0  # the steam demand steps from 0.3 to 0.35

SCENARIO = {
    "name": "fixed_feed",
    "description": "seed model at steady state, fuel governed, feed valve fixed",
    "model": "seed",
    "duration_s": 600,
    "dt_s": 0.01,
    "initial": {"phi_k": 1.0, "phi_y": 1.0},
    "inputs": {
        "mu_p": {"kind": "step", "at_s": STEP_S, "before": 0.3, "after": 0.35},
        "mu_g": {"kind": "pid", "setpoint": 1.0, "kp": 3.0, "ki": 0.08, "integral": 0.672},
        "mu_v": {"kind": "constant", "value": 0.34},  # b1 + b3·μP: level steady at 0.3
    },
}

# boiler → fault; b1 is healthy. b2 … b9 from the command line, b10 … b17 over zenoh.
CLI_FAULTS = {
    "b2": "stuck:level_b",
    "b3": "drift:level_b,magnitude=2",  # mm/s
    "b4": "bias:steam_flow,magnitude=2",  # t/h
    "b5": "gain:feed_valve,magnitude=1.1",
    "b6": "noise:level_b,magnitude=20",  # mm
    "b7": "spike:level_b,magnitude=100",  # mm
    "b8": "dropout:level_a,end=30",
    "b9": "nan:steam_flow",
}
RUNTIME_FAULTS = {
    "b10": FaultCommand(fault_id="leak", kind="steam_leak", target="steam", start_s=0.0,
                        magnitude=0.05),
    "b11": FaultCommand(fault_id="pump", kind="feed_pump", target="feed", start_s=0.0,
                        magnitude=0.5),
    "b12": FaultCommand(fault_id="flame", kind="flame_failure", target="fuel", start_s=0.0,
                        magnitude=1.0),
    "b13": FaultCommand(fault_id="fuel", kind="fuel_loss", target="fuel", start_s=0.0,
                        magnitude=0.5),
    "b14": FaultCommand(fault_id="foul", kind="fouling", target="fuel", start_s=0.0,
                        magnitude=20.0),  # per hour
    "b15": FaultCommand(fault_id="feedleak", kind="leak", target="feed", start_s=0.0,
                        magnitude=0.1),
    "b16": FaultCommand(fault_id="valve", kind="actuator_stuck", target="steam", start_s=0.0),
    "b17": FaultCommand(fault_id="vbias", kind="actuator_bias", target="feed", start_s=0.0,
                        magnitude=0.1),
}  # fmt: skip
BOILERS = 17


class Run:
    """What the subscriber received, by boiler and signal, as numpy arrays."""

    def __init__(self, data: dict[str, list[SensorSample]], truths: list[tuple[str, FaultTruth]]):
        self.data = data
        self.truths = truths

    def samples(self, boiler: str, signal: str) -> list[SensorSample]:
        return self.data[f"fleet/aurora/{boiler}/sensor/{signal}"]

    def series(self, boiler: str, signal: str) -> tuple[np.ndarray, np.ndarray]:
        got = self.samples(boiler, signal)
        return np.array([m.t_s for m in got]), np.array([m.value for m in got])

    def diff(self, boiler: str, signal: str) -> tuple[np.ndarray, np.ndarray]:
        """boiler − b1 on the samples both have (same sensor clock, same times)."""
        t, v = self.series(boiler, signal)
        t1, v1 = self.series("b1", signal)
        common, i, j = np.intersect1d(t, t1, return_indices=True)
        return common, v[i] - v1[j]

    def truth_of(self, boiler: str) -> list[FaultTruth]:
        return [t for b, t in self.truths if b == boiler]

    def onset(self, boiler: str) -> float:
        return next(t.t_s for t in self.truth_of(boiler) if t.active)


def mean_between(t: np.ndarray, v: np.ndarray, lo: float, hi: float = np.inf) -> float:
    window = (t >= lo) & (t < hi)
    assert window.sum() >= 5, f"no samples in [{lo}, {hi})"
    return float(v[window].mean())


def slope_after(t: np.ndarray, v: np.ndarray, start: float) -> float:
    after = t >= start
    return float(np.polyfit(t[after], v[after], 1)[0])


@pytest.fixture(scope="module")
def run(tmp_path_factory: pytest.TempPathFactory) -> Run:
    scenario = tmp_path_factory.mktemp("stream") / "fixed_feed.json"
    scenario.write_text(json.dumps(SCENARIO))
    collector = Collector()
    truths: list[tuple[str, FaultTruth]] = []
    lock = threading.Lock()

    def on_truth(sample: zenoh.Sample) -> None:
        try:
            truth = decode_sample(sample, FaultTruth)
        except DecodeError as err:
            collector.rejects.record(err)
            return
        with lock:
            truths.append((str(sample.key_expr).split("/")[2], truth))

    port = free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    cli = [f"--fault={spec},start={ONSET_S},boiler={b}" for b, spec in CLI_FAULTS.items()]
    with zenoh.open(embedded_config(listen=[endpoint])) as session:
        session.declare_subscriber(KEYS.sensors(), collector.on_sample)
        session.declare_subscriber(KEYS.truths(), on_truth)
        service = Service("--boilers", str(BOILERS), "--spread", "0", "--seed", "5",
                          "--speed", "20", "--duration", str(DURATION_S),
                          "--scenario", str(scenario), "--json-summary",
                          "--connect", endpoint, *cli)  # fmt: skip
        try:
            service.ready()
            # at runtime, over zenoh: each acts from when it arrives
            for boiler, command in RUNTIME_FAULTS.items():
                put_json(session, KEYS.fault(BoilerId("aurora", boiler)), command)
            assert service.proc.wait(timeout=60) == 0, "\n".join(service.stderr)
            rc = service.stop(signal.SIGTERM)
        finally:
            service.kill()
        assert rc == 0
        summary = service.summary()
        # every sample counted by the service has come (BLOCK: none dropped on the way)
        total = sum(summary["samples"].values())
        assert wait_until(lambda: sum(map(len, collector.snapshot().values())) >= total, 10.0)
        n_truths = summary["truths_published"]
        assert wait_until(lambda: len(truths) >= n_truths, 5.0)
    assert collector.rejects.total == 0 and collector.mismatched == 0
    assert summary["stopped_by"] == "duration"
    assert summary["sensor_time_s"] == pytest.approx(DURATION_S)
    assert summary["commands_accepted"] == len(RUNTIME_FAULTS)
    data = collector.snapshot()
    for s in SIGNALS:
        assert sum(len(v) for k, v in data.items() if k.endswith(f"/{s}")) == summary["samples"][s]
    with lock:
        return Run(data, list(truths))


# -- the stream -----------------------------------------------------------------------


def test_every_sample_of_every_signal_arrives_in_order_at_its_rate(run: Run) -> None:
    expected = {f"fleet/aurora/b{n}/sensor/{s}" for n in range(1, BOILERS + 1) for s in SIGNALS}
    assert set(run.data) == expected
    for key, samples in run.data.items():
        signal = key.rsplit("/", 1)[-1]
        period = 1.0 / RATE_HZ[signal]
        seqs = [m.seq for m in samples]
        assert seqs == list(range(len(seqs))), key  # from 0, none missing, none repeated
        times = np.array([m.t_s for m in samples])
        if key == "fleet/aurora/b8/sensor/level_a":  # the dropout, 10 s to 30 s
            assert len(samples) == round((DURATION_S - 20.0) / period)
            continue
        assert len(samples) == round(DURATION_S / period), key
        np.testing.assert_allclose(np.diff(times), period, atol=1e-6, err_msg=key)
        assert all(m.unit for m in samples)


def test_the_ground_truth_of_every_fault_is_published(run: Run) -> None:
    for boiler, spec in CLI_FAULTS.items():
        kind, _, rest = spec.partition(":")
        target = rest.split(",")[0]
        reports = run.truth_of(boiler)
        assert {(t.kind, t.target, t.start_s) for t in reports} == {(kind, target, ONSET_S)}
        # announced inactive at the start, then reported active at its onset
        assert [t.active for t in reports][:2] == [False, True], boiler
        assert reports[0].t_s == 0.0 and reports[1].t_s == pytest.approx(ONSET_S)
    assert [(t.active, t.t_s) for t in run.truth_of("b8")][1:] == [(True, ONSET_S), (False, 30.0)]
    for boiler, command in RUNTIME_FAULTS.items():
        (report,) = run.truth_of(boiler)
        assert report.active and report.t_s > 0.0
        assert (report.fault_id, report.kind, report.target, report.magnitude) == (
            command.fault_id,
            command.kind,
            command.target,
            command.magnitude,
        )
    assert not run.truth_of("b1")


# -- sensor faults ----------------------------------------------------------------------


def test_a_stuck_sensor_is_constant_at_its_last_value(run: Run) -> None:
    t, v = run.series("b2", "level_b")
    after = v[t >= ONSET_S]
    assert len(after) > 400 and (after == v[t < ONSET_S][-1]).all()
    assert len(np.unique(run.series("b1", "level_b")[1][t >= ONSET_S])) > 5


def test_a_drift_grows_at_its_rate(run: Run) -> None:
    t, d = run.diff("b3", "level_b")
    assert abs(mean_between(t, d, 0.0, ONSET_S)) < 3.0
    assert slope_after(t, d, ONSET_S) == pytest.approx(2.0, rel=0.05)  # mm/s
    assert mean_between(t, d, DURATION_S - 5) == pytest.approx(2.0 * (DURATION_S - 2.5 - ONSET_S),
                                                                abs=5.0)  # fmt: skip


def test_a_bias_offsets_and_a_gain_scales(run: Run) -> None:
    t, d = run.diff("b4", "steam_flow")
    assert mean_between(t, d, ONSET_S) == pytest.approx(2.0, abs=0.1)
    assert abs(mean_between(t, d, 0.0, ONSET_S)) < 0.1
    t, v = run.series("b5", "feed_valve")
    assert mean_between(t, v, ONSET_S) == pytest.approx(1.1 * 34.0, abs=0.2)
    assert mean_between(t, v, 0.0, ONSET_S) == pytest.approx(34.0, abs=0.2)


def test_a_noise_burst_widens_the_noise(run: Run) -> None:
    t, d = run.diff("b6", "level_b")
    before, after = d[t < ONSET_S], d[t >= ONSET_S + 1]
    assert np.std(before) < 8.0  # two transmitters of ±4 mm
    assert np.std(after) == pytest.approx(np.hypot(20.0, np.std(before)), rel=0.15)


def test_spikes_are_outliers_the_first_at_the_onset(run: Run) -> None:
    t, d = run.diff("b7", "level_b")
    outliers = t[np.abs(d) > 50.0]
    assert outliers.min() == pytest.approx(ONSET_S)
    n_after = int((t >= ONSET_S).sum())
    assert 0.02 * n_after < len(outliers) < 0.1 * n_after  # about 5 %


def test_a_dropout_sends_nothing_and_keeps_the_sequence_gapless(run: Run) -> None:
    t, _ = run.series("b8", "level_a")
    assert not ((t >= ONSET_S) & (t < 30.0)).any()
    assert (t >= 30.0).sum() == 300 and (t < ONSET_S).sum() == 100


def test_a_nan_goes_out_flagged_bad(run: Run) -> None:
    for m in run.samples("b9", "steam_flow"):
        if m.t_s >= ONSET_S:
            assert m.quality == ["bad"] and m.value == 0.0
        else:
            assert m.quality == [] and m.value > 0.0


# -- process faults -------------------------------------------------------------------


def test_a_steam_leak_makes_the_level_fall_with_the_valves_unchanged(run: Run) -> None:
    onset = run.onset("b10")
    t, d = run.diff("b10", "level_a")
    # dφY/dt falls by b3·leak/Ta2 = 0.8·0.05/20 /s, × 500 mm: −1 mm/s
    assert slope_after(t, d, onset + 5.0) == pytest.approx(-1.0, rel=0.15)
    assert mean_between(t, d, DURATION_S - 5) < -30.0
    for name in ("feed_valve", "steam_valve", "steam_flow"):
        t, d = run.diff("b10", name)
        assert abs(mean_between(t, d, onset)) < 0.2, name  # within the sensors' noise


def test_a_failing_feed_pump_and_a_feed_leak_drain_the_drum_with_the_feed_valve_open(
    run: Run,
) -> None:
    for boiler, slope in (("b11", -0.5 * 0.34 / 20 * 500), ("b15", -0.1 / 20 * 500)):
        onset = run.onset(boiler)
        t, d = run.diff(boiler, "level_b")
        assert slope_after(t, d, onset + 5.0) == pytest.approx(slope, rel=0.15), boiler
        t, d = run.diff(boiler, "feed_valve")
        assert abs(mean_between(t, d, onset)) < 0.2, boiler


def test_a_flame_failure_or_a_fuel_loss_drops_the_pressure_as_the_fuel_valve_opens(
    run: Run,
) -> None:
    for boiler in ("b12", "b13"):
        t, p = run.series(boiler, "drum_pressure")
        t1, p1 = run.series("b1", "drum_pressure")
        assert mean_between(t, p, DURATION_S - 5) < mean_between(t1, p1, DURATION_S - 5) - 1.0
        t, v = run.series(boiler, "fuel_valve")
        assert mean_between(t, v, DURATION_S - 5) == pytest.approx(100.0, abs=0.5), boiler


def test_fouling_makes_the_fuel_valve_open_ever_further(run: Run) -> None:
    onset = run.onset("b14")
    t, d = run.diff("b14", "fuel_valve")
    early, late = mean_between(t, d, onset, onset + 10), mean_between(t, d, DURATION_S - 10)
    assert early < late and late > 5.0
    # the PI governor lags behind the falling effect: the pressure sags ever further
    t, d = run.diff("b14", "drum_pressure")
    assert mean_between(t, d, DURATION_S - 10) < mean_between(t, d, onset, onset + 10) - 0.2


def test_actuator_faults_show_on_the_valve_position_sensors(run: Run) -> None:
    t, v = run.series("b16", "steam_valve")
    t1, v1 = run.series("b1", "steam_valve")
    assert mean_between(t1, v1, STEP_S + 1) == pytest.approx(35.0, abs=0.2)
    assert mean_between(t, v, STEP_S + 1) == pytest.approx(30.0, abs=0.2)  # stuck before the step
    t, d = run.diff("b17", "feed_valve")
    assert mean_between(t, d, run.onset("b17")) == pytest.approx(10.0, abs=0.2)


def test_the_healthy_boilers_sensors_agree_with_each_other(run: Run) -> None:
    _, a = run.series("b1", "level_a")
    _, b = run.series("b1", "level_b")
    assert np.std(a - b) == pytest.approx(np.hypot(4.0, 4.0), rel=0.2)  # independent noise
