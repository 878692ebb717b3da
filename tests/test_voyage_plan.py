"""Voyage plans as a live input: the plan document, its reading into the core's plans,
and over real zenoh on 127.0.0.1 (``boiler-twin sensors`` → ``boiler-twin twin`` ←
``boiler-twin api``, three processes): a plan put on the bus changes the next forecast's
assumption and values, a delete clears it, a malformed one is counted and the twin lives,
REST sets, reads and clears one."""

from __future__ import annotations

import threading
from collections.abc import Callable, Iterator
from dataclasses import dataclass

import httpx
import numpy as np
import pytest
import zenoh

from services.bus import BoilerId, DecodeError, KeySpace, decode, encode
from services.bus.schemas import Forecast, VoyagePlan
from services.bus.zenoh_config import JSON, embedded_config
from services.sensors.service import build
from services.sensors.settings import SensorSettings
from services.twin.plans import core_plan
from tests.processes import START_S, BoilerTwin, free_port
from tests.test_api_support import AUTH, KEY, ApiServer, wait_for
from twin_core.plant.onboard import scheduled_inputs, true_values

pytestmark = pytest.mark.timeout(240)

KEYS = KeySpace()
B1, B2 = BoilerId("aurora", "b1"), BoilerId("aurora", "b2")


# -- the document and its reading ------------------------------------------------------


@pytest.mark.parametrize(
    ("doc", "problem"),
    [
        (b'{"schema":"boiler-twin/plan/1","source":"x","t_s":[2.0,1.0],"steam_valve":[1,2]}',
         "strictly increasing"),
        (b'{"schema":"boiler-twin/plan/1","source":"x","t_s":[1.0],"steam_valve":[1.0,2.0]}',
         "1 times and steam_valve 2 values"),
        (b'{"schema":"boiler-twin/plan/1","source":"x","t_s":[1.0],"steam_valve":[101.0]}',
         "steam_valve"),
        (b'{"schema":"boiler-twin/plan/1","source":"x","t_s":[1.0],"steam_valve":[NaN]}',
         "NaN"),
        (b'{"schema":"boiler-twin/plan/1","source":"","t_s":[],"steam_valve":[]}', "source"),
        (b'{"schema":"boiler-twin/plan/1","source":"x","t_s":[5.0],"steam_valve":[1.0],'
         b'"valid_until_t_s":5.0}', "valid_until_t_s"),
    ],
)  # fmt: skip
def test_a_bad_plan_is_refused_naming_what_is_wrong(doc: bytes, problem: str) -> None:
    with pytest.raises(DecodeError, match=problem):
        decode(doc, VoyagePlan)


def test_too_long_a_plan_is_refused() -> None:
    n = 10_001
    with pytest.raises(ValueError, match="10000"):
        VoyagePlan(source="x", t_s=[float(i) for i in range(n)], steam_valve=[1.0] * n)


def test_the_plan_read_from_the_issue_time() -> None:
    plan = VoyagePlan(source="x", t_s=[100.0, 130.4, 130.6, 400.0], steam_valve=[40, 60, 70, 90])
    # before the plan: the valve held where it is, then the plan's values, a change taking
    # effect at the governors' first sample at or after it; of two in one step, the last
    assert core_plan(plan, 50.0, 33.0, 120.0) == {
        "steam_valve": ([0.0, 50.0, 81.0], [33.0, 40.0, 70.0])
    }
    assert core_plan(plan, 100.0, 33.0, 120.0) == {"steam_valve": ([0.0, 31.0], [40.0, 70.0])}
    # past its last point the last value holds
    assert core_plan(plan, 500.0, 33.0, 120.0) == {"steam_valve": ([0.0], [90.0])}
    # expired, or empty: no plan
    until = plan.model_copy(update={"valid_until_t_s": 200.0})
    assert core_plan(until, 199.0, 33.0, 120.0) is not None
    assert core_plan(until, 200.0, 33.0, 120.0) is None
    assert core_plan(VoyagePlan(source="clear"), 0.0, 33.0, 120.0) is None


def test_a_plan_that_may_be_off_in_time_spreads_each_change() -> None:
    """timing_s = 20: a step from 40 to 80 % at 100 s is the expected position under a
    uniform error of ±20 s, a ramp from 80 s to 120 s, sampled every governor step."""
    plan = VoyagePlan(source="x", t_s=[0.0, 100.0], steam_valve=[40.0, 80.0], timing_s=20.0)
    got = core_plan(plan, 70.0, 33.0, 60.0)
    assert got is not None
    leads, values = (np.array(a) for a in got["steam_valve"])
    at = dict(zip(leads.tolist(), values.tolist(), strict=True))
    assert at[0.0] == 40.0 and leads[1] == 11.0  # the ramp starts at 80 s (lead 10)
    assert abs(at[30.0] - 60.0) < 1e-9 and at[50.0] == 80.0 and leads[-1] == 50.0
    assert np.all(np.diff(values) > 0) and np.allclose(np.diff(values), 1.0)
    # a change whose spread began before the issue time is partly done at lead 0
    later = core_plan(plan, 110.0, 33.0, 60.0)
    assert later is not None and abs(later["steam_valve"][1][0] - 70.0) < 1e-9


# -- over the bus ------------------------------------------------------------------------


@dataclass
class Live:
    endpoint: str
    twin: BoilerTwin
    session: zenoh.Session
    client: httpx.Client
    forecasts: dict[str, list[Forecast]]
    lock: threading.Lock

    def latest(self, boiler: BoilerId) -> Forecast | None:
        with self.lock:
            got = self.forecasts.get(KEYS.forecast(boiler))
            return got[-1] if got else None

    def until(self, boiler: BoilerId, ok: Callable[[Forecast], bool]) -> Forecast:
        """The boiler's first latest forecast that is ``ok``, within 30 s."""
        found: list[Forecast] = []

        def check() -> bool:
            fc = self.latest(boiler)
            if fc is not None and ok(fc):
                found.append(fc)
                return True
            return False

        assert wait_for(check, timeout_s=30.0), self.twin.output()[-3000:]
        return found[-1]


@pytest.fixture(scope="module")
def live() -> Iterator[Live]:
    ep = f"tcp/127.0.0.1:{free_port()}"
    quiet = ("--status-every", "0")
    twin_args = ("--boilers", "2", "--listen", ep, "--horizon", "120", "--json-summary")
    with BoilerTwin("twin", *twin_args, *quiet) as twin:
        twin.wait_for("twin: ready", START_S)
        sensors = ("--boilers", "2", "--connect", ep, "--speed", "10", "--duration", "3600")
        with (
            BoilerTwin("sensors", *sensors, *quiet),
            ApiServer("--connect", ep, key=KEY, query_timeout_s=5.0) as api,
            zenoh.open(embedded_config(connect=[ep])) as session,
        ):
            forecasts: dict[str, list[Forecast]] = {}
            lock = threading.Lock()

            def on_forecast(sample: zenoh.Sample) -> None:
                fc = decode(sample.payload.to_bytes(), Forecast)
                with lock:
                    forecasts.setdefault(str(sample.key_expr), []).append(fc)

            session.declare_subscriber(KEYS.forecasts(vessel="aurora"), on_forecast)
            out = Live(ep, twin, session, api.client, forecasts, lock)
            ready = wait_for(
                lambda: all(
                    (fc := out.latest(b)) is not None and fc.issued_t_s > 60 for b in (B1, B2)
                ),
                timeout_s=60.0,
            )
            assert ready, twin.output()[-3000:]
            yield out


def _steam(fc: Forecast) -> tuple[np.ndarray, np.ndarray]:
    lead = np.round(np.array(fc.t_s) - fc.issued_t_s, 6)
    return lead, np.array(fc.signals["steam_valve"].mean)


def test_a_plan_on_the_bus_sets_the_next_forecasts_demand_and_a_delete_clears_it(
    live: Live,
) -> None:
    before = live.latest(B1)
    assert before is not None and before.assumption == "governors"
    assert before.demand_std_1min_pct is not None and before.plan_source is None
    now = before.issued_t_s
    held = float(before.signals["steam_valve"].mean[0])
    planned = 20.0 if held > 50.0 else 90.0  # far from where the valve is
    plan = VoyagePlan(source="bridge: test passage", t_s=[now + 60.0], steam_valve=[planned])
    live.session.put(KEYS.plan(B1), encode(plan), encoding=JSON)

    fc = live.until(B1, lambda fc: fc.assumption == "voyage_plan")
    assert fc.plan_source == "bridge: test passage" and fc.demand_std_1min_pct is None
    lead, steam = _steam(fc)
    change = now + 60.0 - fc.issued_t_s  # the plan's change, as a lead from this issue
    if change > 1.0:  # the valve holds where it is until the plan's time
        assert abs(steam[0] - held) < 5.0, (steam[0], held)
    assert np.allclose(steam[lead >= np.ceil(change)], planned)
    # the plan moves the forecast's pressure: more (less) steam drawn than the valve's now
    unplanned = live.latest(B2)
    assert unplanned is not None and unplanned.assumption == "governors"
    assert unplanned.demand_std_1min_pct is not None  # the other boiler as today
    p = np.array(fc.signals["drum_pressure"].mean)
    assert (p[-1] < p[0]) == (planned > held), (p[0], p[-1], held, planned)
    # a delete on the bus clears it: forecasts as today again
    live.session.delete(KEYS.plan(B1))

    live.until(B1, lambda fc: fc.assumption == "governors")
    assert live.twin.wait_for("plan of aurora/b1 cleared (deleted on the bus)", 5.0)
    # a plan that says its times may be off: followed, and the bands keep the demand's walk
    loose = plan.model_copy(update={"source": "bridge: rough", "timing_s": 30.0})
    live.session.put(KEYS.plan(B1), encode(loose), encoding=JSON)

    fc = live.until(B1, lambda fc: fc.plan_source == "bridge: rough")
    assert fc.assumption == "voyage_plan"
    assert fc.demand_std_1min_pct is not None and fc.demand_std_1min_pct > 0
    live.session.delete(KEYS.plan(B1))


def test_a_malformed_plan_is_counted_and_the_twin_lives(live: Live) -> None:
    live.session.put(KEYS.plan(B2), b"{not json", encoding=JSON)
    bad = b'{"schema":"boiler-twin/plan/1","source":"x","t_s":[3.0,2.0],"steam_valve":[1,2]}'
    live.session.put(KEYS.plan(B2), bad, encoding=JSON)
    live.twin.wait_for("plan on fleet/aurora/b2/plan/demand rejected: invalid_json", 10.0)
    live.twin.wait_for("strictly increasing", 10.0)
    after = live.latest(B2)
    assert after is not None
    # still forecasting, as without a plan
    fc = live.until(B2, lambda fc: fc.issued_t_s > after.issued_t_s)
    assert fc.assumption == "governors"
    # asked of the twin: it holds none for b2
    (reply,) = list(live.session.get(KEYS.plan(B2), timeout=5.0))
    assert decode(reply.ok.payload.to_bytes(), VoyagePlan).clears


def test_rest_puts_reads_and_clears_the_plan(live: Live) -> None:
    client = live.client
    path = "/v1/vessels/aurora/boilers/b2/plan"
    assert client.get(path).status_code == 404
    body = {"source": "REST test", "t_s": [1e7], "steam_valve": [55.0]}
    assert client.put(path, json=body).status_code == 401  # a write needs the key
    refused = client.put(path, json={**body, "t_s": [2.0, 1.0]}, headers=AUTH)
    assert refused.status_code == 422 and "t_s" in refused.text
    put = client.put(path, json=body, headers=AUTH)
    assert put.status_code == 200, put.text
    expected = {**body, "schema": "boiler-twin/plan/1", "valid_until_t_s": None, "timing_s": 0.0}
    assert put.json() == expected
    got = client.get(path)
    assert got.status_code == 200 and got.json() == put.json()
    # the bus sees the same plan in the twin
    (reply,) = list(live.session.get(KEYS.plan(B2), timeout=5.0))
    assert decode(reply.ok.payload.to_bytes(), VoyagePlan).source == "REST test"
    assert client.delete(path).status_code == 401
    cleared = client.delete(path, headers=AUTH)
    assert cleared.status_code == 200 and cleared.json()["t_s"] == [], cleared.text
    assert client.get(path).status_code == 404


def test_the_simulator_publishes_its_own_schedule_as_the_plan(live: Live) -> None:
    """``sensors --publish-plan`` (on a bus of its own): each boiler's plan is the steam
    valve's schedule the simulator runs."""
    got: list[VoyagePlan] = []
    ep = f"tcp/127.0.0.1:{free_port()}"
    run = ("--boilers", "1", "--vessel", "borealis", "--seed", "3", "--voyage-scale", "0.05")
    with zenoh.open(embedded_config(listen=[ep])) as session:
        session.declare_subscriber(
            KEYS.plans(vessel="borealis"),
            lambda s: got.append(decode(s.payload.to_bytes(), VoyagePlan)),
        )
        with BoilerTwin(
            "sensors", *run, "--connect", ep, "--speed", "50", "--duration", "1800",
            "--publish-plan", "--status-every", "0", "--deaf-after", "0",
        ) as sensors:  # fmt: skip
            assert wait_for(lambda: bool(got), timeout_s=30.0), sensors.output()
            sensors.stop()
    plan = got[0]
    assert plan.source == "simulator: its own steam schedule (seed 3)"
    assert plan.valid_until_t_s == 1800.0 and len(plan.t_s) > 10
    setup = build(SensorSettings(boilers=1, seed=3, voyage_scale=0.05, duration_s=1800.0))
    col = setup.fleet.bank.signals.index("steam_valve")
    grid = np.arange(0.0, 1800.0, 1.0)
    truth = np.array(
        [
            true_values(setup.fleet, setup.state.plant, scheduled_inputs(setup.fleet, t))[0, col]
            for t in grid
        ]
    )
    at = np.searchsorted(np.array(plan.t_s), grid, side="right") - 1
    planned = np.array(plan.steam_valve)[at]
    # sampled every second (at each second's middle): within what the schedule passes
    # through over the second either side (a ramp shorter than that is a step)
    near = np.stack([np.roll(truth, k) for k in (-1, 0, 1)])[:, 1:-1]
    inside = planned[1:-1]
    assert np.ptp(truth) > 10.0  # a voyage whose demand moves
    assert np.all(inside >= near.min(axis=0) - 0.1) and np.all(inside <= near.max(axis=0) + 0.1)
    assert np.median(np.abs(planned - truth)) < 0.1


def test_the_summary_counts_the_plans(live: Live) -> None:
    assert live.twin.stop() == 0
    summary = live.twin.summary()
    assert summary["plans"]["accepted"] >= 2 and summary["plans"]["cleared"] >= 2
    assert summary["plans_rejected"] == {"invalid_json": 1, "invalid_value": 1}
