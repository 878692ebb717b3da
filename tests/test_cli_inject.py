"""``boiler-twin inject``: a fault into running sensors from the command line."""

from __future__ import annotations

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
