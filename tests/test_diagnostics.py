"""Diagnostics on seeded runs of the simulated fleet (twin_core.plant.onboard) with injected
faults and their ground truth: each fault kind raises the alarm that names it, and
nothing else that its effect on the boiler does not explain; no alarm in a nominal
voyage; the transmitter not believed is the faulty one; the balances tell a leak, a
feed loss and a fuel loss apart."""

from __future__ import annotations

import dataclasses
from collections.abc import Callable

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from bench.diagnostics import CASES, Run, _is_false, run_batch, suite_faults
from services.sensors.service import build
from services.sensors.settings import SensorSettings, parse_fault_spec
from tests.diagnostics_reference import PATH as REFERENCE
from tests.diagnostics_reference import Summary
from tests.twin_truth import fed_scans
from twin_core.model.fault_kinds import FAULT_KINDS
from twin_core.model.rating import SIGNALS
from twin_core.plant.faults import make_fault
from twin_core.twin import diagnostics as dg
from twin_core.twin.diagnostics.rates import balances, explain
from twin_core.twin.fleet import FleetTwin, TwinConfig

ONSET_S = 40.0
DURATION_S = 240.0
# one case per fault kind (and the out-of-range bias) but fouling, which needs the estimate
# settled for 10 minutes: bench/diagnostics.py shows it, and a synthetic test below; and
# the pressure transmitter's drift, found by the balances after minutes (256 s at
# 0.005 bar/s): bench/diagnostics.py, and tests/test_diagnostic_families.py's unexplained
_SKIP = {
    ("bias", "drum_pressure"),
    ("drift", "drum_pressure"),
    ("feed_pump", "feed", 1.0),
    ("actuator_stuck", "fuel"),
}
TEST_CASES = tuple(
    c
    for c in CASES
    if (c.kind, c.target) not in _SKIP
    and (c.kind, c.target, c.magnitude) not in _SKIP
    and c.kind != "fouling"
)


@dataclasses.dataclass
class Suite:
    activations: list[list[tuple[float, str]]]
    believed: np.ndarray
    exclude: np.ndarray
    trusted_share: np.ndarray
    run: Run
    summary: Summary


def run_suite(on_tick: Callable[[float, dg.Output], None]) -> Run:
    """The fault suite's run: one boiler per case of TEST_CASES, the last without fault."""
    batch = len(TEST_CASES) + 1
    faults = [
        make_fault(
            f"f{i}", c.kind, c.target, i, ONSET_S, None, c.magnitude, signals=SIGNALS, batch=batch
        )
        for i, c in enumerate(TEST_CASES)
    ]
    return run_batch(
        "in_port", batch, DURATION_S, faults, seed=11, forecast_every_s=np.inf, on_tick=on_tick
    )


@pytest.fixture(scope="module")
def suite() -> Suite:
    batch = len(TEST_CASES) + 1  # the last boiler has no fault
    last: dict[str, np.ndarray] = {}
    trusted = np.zeros(batch)
    summary = Summary()

    def tick(t: float, out: dg.Output) -> None:
        last["believed"], last["exclude"] = out.believed, out.exclude
        trusted[:] += out.trusted
        summary.add(t, out)

    run = run_suite(tick)
    return Suite(
        run.activations,
        last["believed"],
        last["exclude"],
        trusted / round(DURATION_S / 0.1),
        run,
        summary,
    )


def test_the_outputs_are_the_stored_reference(suite: Suite) -> None:
    """The composed step gives, over the whole fault suite, what the single-function step
    it was split from gave (tests/diagnostics_reference.py)."""
    ref = np.load(REFERENCE, allow_pickle=False)
    got = suite.summary.arrays()
    assert tuple(ref["conditions"]) == dg.CONDITIONS
    assert int(ref["ticks"]) == int(got["ticks"])
    for name in ref.files:
        if name in ("conditions", "ticks"):
            continue
        np.testing.assert_allclose(got[name], ref[name], rtol=1e-9, atol=1e-9, err_msg=name)


def test_every_fault_kind_is_covered() -> None:
    assert {c.kind for c in TEST_CASES} == set(FAULT_KINDS) - {"fouling"}
    assert {c.kind for c in CASES} == set(FAULT_KINDS)


@pytest.mark.parametrize("i", range(len(TEST_CASES)), ids=[c.name for c in TEST_CASES])
def test_each_fault_raises_its_alarm_and_no_false_one(suite: Suite, i: int) -> None:
    c = TEST_CASES[i]
    acts = suite.activations[i]
    assert not [tag for t, tag in acts if t < ONSET_S], "an alarm before the fault"
    raised = {tag for _, tag in acts}
    if c.expected == {"-"}:
        assert raised == set()  # the twin sees a consistent boiler: nothing to say
        return
    assert raised & c.expected, f"{c.name}: raised {sorted(raised)}"
    assert raised <= c.expected | c.consequences, sorted(raised - c.expected - c.consequences)


def test_the_boiler_without_fault_raises_nothing(suite: Suite) -> None:
    assert suite.activations[-1] == []
    # its balances are judged all along, but for the first baseline_init_s (its offset)
    untrusted = dg.DiagnosticParams.baseline_init_s / DURATION_S
    assert suite.trusted_share[-1] > 0.99 - untrusted


def test_the_bench_judges_predictive_alarms_against_the_true_boiler(suite: Suite) -> None:
    """The suite's truth: a flame failure takes the true pressure below PAL's set point
    after the onset, not before; the boiler without fault is never beyond a limit; a
    predictive alarm counts as borne out only with the truth beyond its limit soon after."""
    run, names = suite.run, [c.name for c in TEST_CASES]
    pal = dg.FORECAST_LIMITS.index("PAL")
    i = names.index("flame_failure fuel 1")
    k_onset = round(ONSET_S / run.dt_s)
    assert not run.beyond[:k_onset, i].any()
    crossed = k_onset + int(np.argmax(run.beyond[k_onset:, i, pal]))
    assert run.beyond[crossed, i, pal], "the true pressure never fell below PAL"
    assert not run.beyond[:, -1].any()
    t_cross = run.t_s0 + crossed * run.dt_s
    assert run.confirmed(i, t_cross - 100.0, "PRED_PAL")
    assert not run.confirmed(i, t_cross - 200.0, "PRED_PAL")  # more than CONFIRM_S before
    assert not run.confirmed(i, t_cross, "PRED_PAH")
    assert not run.confirmed(i, t_cross, "PAL")  # only predictive alarms are judged so
    assert not run.confirmed(len(TEST_CASES), 10.0, "PRED_LALL")


def test_the_bench_judges_governor_saturation_against_the_true_boiler(suite: Suite) -> None:
    """A flame failure drives the true fuel valve to 100 % while the true pressure falls:
    its FUEL_GOV_SAT is borne out; before the onset, and on the boiler without fault, no
    true valve is saturated, and an activation there would not be."""
    run, names = suite.run, [c.name for c in TEST_CASES]
    i = names.index("flame_failure fuel 1")
    fuel = list(dg.GOVERNED).index("fuel_valve")
    assert not run.saturated[: round(ONSET_S / run.dt_s), i].any()
    assert not run.saturated[:, -1].any()
    raised = [t for t, tag in suite.activations[i] if tag == "FUEL_GOV_SAT"]
    assert raised and run.confirmed(i, raised[0], "FUEL_GOV_SAT")
    assert run.saturated[:, i, fuel].any()
    assert not run.confirmed(i, ONSET_S, "FUEL_GOV_SAT")
    assert not run.confirmed(len(TEST_CASES), raised[0], "FUEL_GOV_SAT")


def test_what_the_truth_can_judge_is_false_unless_borne_out_even_as_a_consequence(
    suite: Suite,
) -> None:
    """The flame failure lists FUEL_GOV_SAT and PAL as consequences: its FUEL_GOV_SAT
    counts only where the truth bears it out (not before the fault); PAL, which the bench
    does not judge by the truth, counts by the list, and PT_BIAS, not listed, is false."""
    run, names = suite.run, [c.name for c in TEST_CASES]
    i = names.index("flame_failure fuel 1")
    case = TEST_CASES[i]
    assert {"FUEL_GOV_SAT", "PAL"} <= case.consequences and "PT_BIAS" not in case.consequences
    raised = [t for t, tag in suite.activations[i] if tag == "FUEL_GOV_SAT"]
    assert raised and not _is_false(run, i, case, raised[0], "FUEL_GOV_SAT")
    assert _is_false(run, i, case, ONSET_S - 10.0, "FUEL_GOV_SAT")
    assert not _is_false(run, i, case, ONSET_S, "PAL")
    assert _is_false(run, i, case, raised[0], "PT_BIAS")
    assert not _is_false(run, i, case, ONSET_S, "FLAME_FAILURE")


@pytest.mark.timeout(300)  # 40 s at a load of 3, 90 s at 5
def test_a_boiler_asked_for_more_fuel_than_its_valve_passes_is_truly_saturated() -> None:
    """A nominal voyage boiler whose true coefficients (within the fleet's ±5 %) need
    102.4 % fuel at the sea demand it meets at 436 s: its fuel valve sits at 100 % and its
    true pressure falls below the band, so its FUEL_GOV_SAT is true, and the bench counts
    it borne out, not false (seeds 104 and 106 of bench/diagnostics.py's 8-boiler voyage,
    at 1614 s and 1447 s, are such boilers: they need 102.4 % and 106.4 %). An activation
    while the truth is not saturated, or of the other governor, is not borne out."""
    run = run_batch(
        "in_port", 1, 480.0, (), seed=1488, voyage=True, voyage_scale=0.05,
        forecast_every_s=np.inf,
    )  # fmt: skip
    assert [tag for _, tag in run.activations[0]] == ["FUEL_GOV_SAT"]
    t = run.activations[0][0][0]
    assert run.confirmed(0, t, "FUEL_GOV_SAT")
    assert not run.confirmed(0, t, "FEED_GOV_SAT")
    assert not run.confirmed(0, t - 60.0, "FUEL_GOV_SAT")
    k = int(np.argmax(run.saturated[:, 0, list(dg.GOVERNED).index("fuel_valve")]))
    # the alarm says the valve has been at its limit with the pressure out of band for its
    # set point (10 s): it follows the truth by that and a few seconds for the estimate to
    # be beyond the band with confidence (13 s here; 25 s while the detector read the
    # noisy pressure reading, whose noise at the band's edge restarted its timer)
    assert 5.0 <= t - (run.t_s0 + k * run.dt_s) <= 15.0


def test_the_faulty_level_transmitter_is_not_believed_and_left_out(suite: Suite) -> None:
    names = [c.name for c in TEST_CASES]
    for name, faulty in (("bias level_a 40", 0), ("drift level_a 0.5", 0), ("noise level_b 15", 1)):
        i = names.index(name)
        assert suite.believed[i] == 1 - faulty, name
        assert suite.exclude[i, SIGNALS.index(("level_a", "level_b")[faulty])], name
    assert suite.believed[-1] == -1 and not suite.exclude[-1].any()


@pytest.mark.timeout(300)
def test_a_drifting_transmitter_a_is_named_not_the_healthy_one() -> None:
    """Level transmitter A drifts up (0.5 and 1 mm/s) on 16 boilers of seed 11 from 120 s:
    the feed governor follows A, so the true level, which B reads, falls. Each is named
    LT_A_DRIFT and B never blamed. Before the level pair's witness held the disturbances
    from before the two parted, the estimate's feed gain ran away once the filter
    re-acquired each transmitter in turn, the model's level rose, and two of the 16 were
    named LT_B_DRIFT (31 and 61 s after the onset)."""
    drift = next(c for c in CASES if c.name == "drift level_a 0.5")
    cases = [dataclasses.replace(drift, magnitude=m) for m in (0.5, 1.0) for _ in range(8)]
    faults = [
        make_fault(f"f{i}", c.kind, c.target, i, 120.0, None, c.magnitude, signals=SIGNALS,
                   batch=len(cases))
        for i, c in enumerate(cases)
    ]  # fmt: skip
    run = run_batch("in_port", len(cases), 210.0, faults, seed=11, forecast_every_s=np.inf)
    level = {"LT_A_DRIFT", "LT_B_DRIFT", "LT_A_BIAS", "LT_B_BIAS", "LT_DISAGREE"}
    firsts = [next((tag for _, tag in acts if tag in level), None) for acts in run.activations]
    assert firsts == ["LT_A_DRIFT"] * len(cases)


def test_a_nominal_voyage_raises_no_alarm() -> None:
    """Port, manoeuvring and sea legs at 1/20 of their durations and hold times: the
    steam demand changes every few seconds."""
    run = run_batch(
        "in_port", 2, 300.0, (), seed=3, voyage=True, voyage_scale=0.05, forecast_every_s=np.inf
    )
    assert run.activations == [[], []]


def test_a_load_change_on_off_nominal_boilers_is_no_steam_leak() -> None:
    """30 boilers ±5 % off the model (seed 403, a seed the benches do not judge on) from
    port to sea at 1/20 of the voyage's durations: each boiler's balances follow its load
    (its healthy offset a line in the demand), so the change is no leak. With the offset
    a constant taken in port, boilers 1 and 20 raised STEAM_LEAK at 199.5 and 250.8 s."""
    run = run_batch(
        "in_port", 30, 500.0, (), seed=403, voyage=True, voyage_scale=0.05, forecast_every_s=np.inf
    )
    assert [(i, t, tag) for i, a in enumerate(run.activations) for t, tag in a] == []


def test_a_steam_leak_on_a_small_feed_deficit_is_not_named_a_feed_loss() -> None:
    """A 10 % steam leak from 400 s in port on 24 boilers (seed 504, a seed the benches do
    not judge on): STEAM_LEAK on every one within 40 s, no FEED_LOSS first. With a feed
    deficit below FEED_LOSS's set point isolated before the onset keeping its name as the
    leak grew the balances, boiler 10 raised FEED_LOSS 5.5 s after the onset."""
    case = next(c for c in CASES if c.name == "steam_leak steam 0.1")
    n, onset = 24, 400.0
    run = run_batch(
        "in_port", n, onset + 40.0, suite_faults([case] * n, [onset] * n), seed=504,
        forecast_every_s=np.inf,
    )  # fmt: skip
    process = {"STEAM_LEAK", "FEED_LOSS", "FUEL_LOSS", "FOULING"}
    firsts = [next((tag for _, tag in a if tag in process), None) for a in run.activations]
    assert firsts == ["STEAM_LEAK"] * n


# -- the balances -----------------------------------------------------------------------


@settings(max_examples=60, deadline=None)
@given(
    st.integers(0, 2),
    st.floats(0.02, 1.0),
    st.floats(0.1, 0.9),
    st.floats(0.1, 0.9),
    st.floats(0.1, 0.9),
)
def test_a_single_fault_is_explained_as_itself(
    k: int, amount: float, u_fuel: float, u_feed: float, u_steam: float
) -> None:
    """The signature of one fault, at any valve positions, is classified as that fault,
    with its amount."""
    from twin_core.model.models import get_model
    from twin_core.twin.estimation import filter_params

    fp = filter_params(get_model("seed"), batch=1)
    p = dg.diagnostic_params(fp, _specs(), fp_rating())
    s = np.array([[0.0, 0.0, 0.0, 0.0, 1.0, 1.0]])
    u = np.array([[u_fuel, u_feed, u_steam]])
    _, dirs = balances(p, s, u)
    out = explain(amount * dirs[:, k], dirs)
    expected = np.zeros(3)
    expected[k] = amount
    np.testing.assert_allclose(out[0], expected, rtol=1e-9, atol=1e-12)


def test_the_balances_of_the_estimated_disturbances() -> None:
    """A leak, a feed loss and a fuel loss in the filter's own disturbance states read as
    themselves, in % of rated steam and of the valve's flow."""
    from twin_core.model.models import get_model
    from twin_core.twin.estimation import filter_params

    fp = filter_params(get_model("seed"), batch=3)
    p = dg.diagnostic_params(fp, _specs(), fp_rating())
    s = np.tile([0.0, 0.0, 0.0, 0.0, 1.0, 1.0], (3, 1))
    s[0, 2] = 0.08  # d_leak
    s[1, 5] = 0.6  # g_feed: 40 % of the feed missing
    s[2, 4] = 0.75  # g_fuel: 25 % of the fuel's effect missing
    u = np.tile([0.6, 0.3, 0.4], (3, 1))
    r, dirs = balances(p, s, u)
    np.testing.assert_allclose(
        explain(r, dirs), [[0.08, 0, 0], [0, 0.4, 0], [0, 0, 0.25]], atol=1e-9
    )


def _fouling(started_s: float, seconds: int) -> np.ndarray:
    """The fouling condition (ticks, 3) of three boilers, heard from t = 0 at 1 Hz by
    detectors started at ``started_s``, fed the same estimate but for the fuel's effect
    g_fuel: falling by 30 %/h after 15 minutes; a constant 8 % short (a model mismatch);
    following the steam load up and down."""
    from twin_core.model.models import get_model
    from twin_core.twin.estimation import filter_params

    fp = filter_params(get_model("seed"), batch=3)
    p = dg.diagnostic_params(fp, _specs(), fp_rating())
    state = dg.initial_state(p, started_s)
    n_sig = len(SIGNALS)
    value = np.tile([16.0, 0.0, 0.0, 59.0, 22.0, 15.0, 3.0], (3, 1))
    rows = []
    for k in range(seconds):
        t = float(k)
        load = 0.15 + 0.1 * np.sin(2 * np.pi * t / 600.0)
        g = np.array([1.0 - 0.3 * max(0.0, t - 900.0) / 3600.0, 0.92, 1.0 - 0.4 * (load - 0.15)])
        s = np.zeros((3, 6))
        s[:, 4], s[:, 5] = g, 1.0
        u = np.stack([np.full(3, 0.59), np.full(3, 0.22), np.full(3, load)], axis=1)
        x = dg.TickInputs(
            t,
            value + 0.01 * k % 2,
            np.ones((3, n_sig), bool),
            np.zeros((3, n_sig)),
            np.zeros((3, n_sig), bool),
            *(np.full((3, n_sig), np.nan),) * 3,
            s,
            u,
            np.zeros(3),
            np.full((3, 4), np.inf),
            np.full(3, 16.0),
            np.full(3, 0.01),
            np.full(3, 2.0),
        )
        state, out = dg.step(state, x, p)
        rows.append(out["process.fouling_pct_h"])
    return np.array(rows)


def test_fouling_is_a_trend_of_the_fuel_balance_not_an_offset_or_a_load_change() -> None:
    """Of the three boilers of ``_fouling``, only the first raises the condition."""
    f = np.nan_to_num(_fouling(0.0, 1800))  # 30 minutes
    worst = f.max(axis=0)
    first = np.argmax(f[:, 0] >= 10.0)
    assert f[first, 0] >= 10.0 and first < 1800 and worst[0] > 15.0
    assert worst[1] < 5.0 and worst[2] < 5.0


def test_the_fouling_warm_up_runs_from_a_boilers_first_samples() -> None:
    """Detectors started 1,000 s before the boilers are first heard (a twin restarted
    mid-voyage, a gateway that joins late) still give each its warm-up."""
    warm_up = round(dg.DiagnosticParams.fouling_warmup_s)
    f = _fouling(-1000.0, warm_up + 60)
    assert np.isnan(f[:warm_up]).all()
    assert np.isfinite(f[warm_up:]).all()


@pytest.mark.timeout(300)  # 95 s at a load of 3, over the default 120 s at 5
def test_a_voyage_from_port_to_sea_is_no_fouling_and_a_fouling_on_it_is() -> None:
    """The seed-102 voyage fleet (port, manoeuvring, sea within its first ten minutes),
    fouling of 30 %/h from 120 s on boilers 2–5: FOULING on those four, none on the
    others. Boilers 0 and 6 have a fuel deficit under 1 % in port, 3.4 % and 2.2 % at sea;
    regressed on the steam demand itself (not as the balances follow it), its settling
    read as 18 and 13 %/h, and both raised FOULING at 720 s."""
    fouled = (2, 3, 4, 5)
    faults = [
        make_fault(f"f{i}", "fouling", "fuel", i, 120.0, None, 0.3, signals=SIGNALS, batch=8)
        for i in fouled
    ]
    run = run_batch("in_port", 8, 900.0, faults, seed=102, voyage=True, forecast_every_s=np.inf)
    raised = {i for i, acts in enumerate(run.activations) for _, tag in acts if tag == "FOULING"}
    assert raised == set(fouled), run.activations


def _specs():  # type: ignore[no-untyped-def]
    from twin_core.model.instruments import default_specs

    return default_specs(fp_rating())


def fp_rating():  # type: ignore[no-untyped-def]
    from twin_core.model.rating import Rating

    return Rating()


@settings(max_examples=40, deadline=None)
@given(
    st.lists(
        st.tuples(
            st.lists(
                st.sampled_from([np.nan, 0.0, -600.0, 600.0, 16.0, 55.0, 100.0]),
                min_size=7,
                max_size=7,
            ),
            st.lists(st.booleans(), min_size=7, max_size=7),
            st.lists(st.sampled_from([np.nan, 0.5, 60.0, 1e4]), min_size=4, max_size=4),
            st.sampled_from([0.0, 0.1, 5.0]),
        ),
        min_size=1,
        max_size=30,
    )
)
def test_any_inputs_give_defined_outputs(
    ticks: list[tuple[list[float], list[bool], list[float], float]],
) -> None:
    """Missing, NaN, out-of-range samples and wild innovations never raise; the outputs
    keep their shapes, are finite or NaN, and never leave both transmitters out."""
    from twin_core.model.models import get_model
    from twin_core.twin.estimation import filter_params

    fp = filter_params(get_model("seed"), batch=2)
    p = dg.diagnostic_params(fp, _specs(), fp_rating())
    state = dg.initial_state(p)
    n = len(SIGNALS)
    t = 0.0
    ages = np.zeros((2, n))
    for value, present, nis4, dt in ticks:
        t += dt
        v = np.tile(value, (2, 1))
        pr = np.tile(present, (2, 1))
        ages = np.where(pr, 0.0, ages + dt)
        nis = np.full((2, n), np.nan)
        nis[:, [SIGNALS.index(s) for s in dg.FAST]] = nis4
        s = np.tile([0.0, 0.0, 0.0, 0.0, 1.0, 1.0], (2, 1))
        u = np.tile([0.6, 0.22, 0.15], (2, 1))
        x = dg.TickInputs(
            t, np.where(pr, v, np.nan), pr, ages, np.zeros((2, n), bool),
            np.sqrt(nis), np.ones((2, n)), nis, s, u, np.zeros(2), np.full((2, 4), np.inf),
            np.full(2, 16.0), np.full(2, 0.01), np.full(2, 2.0),
        )  # fmt: skip
        state, out = dg.step(state, x, p)
        assert out.values.shape == (2, len(dg.CONDITIONS))
        assert not np.isinf(
            out.values[
                :, [dg.CONDITIONS.index(c) for c in dg.CONDITIONS if not c.startswith("forecast.")]
            ]
        ).any()
        ia, ib = SIGNALS.index("level_a"), SIGNALS.index("level_b")
        assert not (out.exclude[:, ia] & out.exclude[:, ib]).any()


def test_a_steam_leak_on_a_voyage_is_named_a_steam_leak() -> None:
    """The simulated sensors of `boiler-twin sensors` (a voyage's demand, seed 5), a 10 %
    steam leak from 20 s on b5, through FleetTwin: STEAM_LEAK within 60 s, no FEED_LOSS."""
    n = 6
    leak = parse_fault_spec("steam_leak,start=20,magnitude=0.1,boiler=b5")
    setup = build(SensorSettings(boilers=n, seed=5, faults=(leak,)))
    twin = FleetTwin(n, TwinConfig(lateness_s=0.0))
    raised = set()
    for _, _, upd in fed_scans(twin, setup, 600):
        raised |= {(tr.boiler, tr.alarm) for tr in upd.transitions}
    assert (4, "STEAM_LEAK") in raised and (4, "FEED_LOSS") not in raised, raised


def test_a_steam_leak_is_named_a_steam_leak_on_every_boiler_of_a_fleet() -> None:
    """24 boilers of a voyage's fleet (seed 1), each with its own departures from the
    model, a 10 % steam leak on every one from 30 s: STEAM_LEAK on all within 60 s, no
    other process fault. (With the healthy offset taken at a boiler's first samples, 6 of
    them read the leak as a feed loss: their offset stayed in the balances.)"""
    n, onset = 24, 30.0
    faults = tuple(
        parse_fault_spec(f"steam_leak,start={onset},magnitude=0.1,boiler=b{i + 1}")
        for i in range(n)
    )
    setup = build(SensorSettings(boilers=n, seed=1, faults=faults))
    twin = FleetTwin(n, TwinConfig(lateness_s=0.0))
    first: dict[int, tuple[str, float]] = {}
    for _, s, upd in fed_scans(twin, setup, round((onset + 60.0) / setup.fleet.dt_s)):
        for tr in upd.transitions:
            if tr.state == "unack" and tr.alarm in ("STEAM_LEAK", "FEED_LOSS", "FUEL_LOSS"):
                first.setdefault(tr.boiler, (tr.alarm, float(s.t_s)))
        if len(first) == n:
            break  # every boiler's first process fault is known: later scans cannot change it
    assert {i: a for i, (a, _) in first.items()} == dict.fromkeys(range(n), "STEAM_LEAK")
    assert all(onset < t < onset + 60.0 for _, t in first.values())
