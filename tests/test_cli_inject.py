"""``boiler-twin inject``: a fault into running sensors from the command line."""

from __future__ import annotations

import io
import threading
import time

import zenoh

from services.bus.codec import encode
from services.bus.keys import KeySpace
from services.bus.zenoh_config import bound_endpoints, embedded_config
from services.sensors.inject import commands, main
from tests.processes import BoilerTwin, free_port


def test_a_fault_is_injected_into_running_sensors_and_answered_per_boiler() -> None:
    ep = f"tcp/127.0.0.1:{free_port()}"
    with BoilerTwin("sensors", "--boilers", "2", "--listen", ep, "--status-every", "0") as sensors:
        sensors.wait_for("sensors: ready")
        with BoilerTwin(
            "inject", "steam_leak,start=0,magnitude=0.05,boiler=b2", "--connect", ep
        ) as inject:
            assert inject.wait(30.0) == 0, inject.output()
        assert "fleet/aurora/b2/sim/fault: steam_leak steam" in inject.output()
        assert "accepted" in inject.output()
        with BoilerTwin("inject", "steam_leak,magnitude=-1,boiler=b1", "--connect", ep) as bad:
            assert bad.wait(30.0) == 2
        assert "magnitude" in bad.output() and "Traceback" not in bad.output()
        assert sensors.stop() == 0


def test_a_simulator_answering_late_is_not_reported_as_a_rejection() -> None:
    """A loaded simulator answers after inject's timeout: zenoh ends the query with its
    own "Timeout" error reply, which is no rejection (the fault may have been applied)."""
    sim = zenoh.open(embedded_config(listen=["tcp/127.0.0.1:0"], admin_space=True))
    replied = threading.Event()

    def answer_late(query: zenoh.Query) -> None:
        def later() -> None:
            time.sleep(1.5)
            with query:  # dropped here: the query ends
                query.reply(query.key_expr, encode(command))
            replied.set()

        threading.Thread(target=later, daemon=True).start()

    ((key, command),) = commands("steam_leak,magnitude=0.05,boiler=b1", "aurora", KeySpace())
    queryable = sim.declare_queryable(key, answer_late)
    try:
        out = io.StringIO()
        config = embedded_config(connect=[bound_endpoints(sim)[0]])
        assert main(config, [(key, command)], timeout_s=0.5, out=out) == 1
        line = out.getvalue()
        assert "no answer in time: it may still be applied" in line and "rejected" not in line
        assert replied.wait(10.0)  # the simulator did answer, late
    finally:
        queryable.undeclare()
        sim.close()
