"""Scenario documents: the catalogue runs, bad documents get an error naming the field."""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from tests.conftest import scenario_doc
from twin_core.model.scenario import (
    ScenarioError,
    Table,
    builtin,
    builtin_names,
    evaluate_schedule,
    parse_scenario,
    resolve,
)
from twin_core.model.simulate import SimulationError, simulate

REQUIRED = {"paper", "load_step_up", "load_step_down", "feed_pump_trip", "fuel_trip"}


def test_the_catalogue_has_the_required_scenarios_and_a_bell_astrom_steam_valve_step() -> None:
    names = set(builtin_names())
    assert names >= REQUIRED
    assert any(builtin(n).model == "bell_astrom" and "steam_valve" in n for n in names)


@pytest.mark.parametrize("name", builtin_names())
def test_every_built_in_scenario_runs_and_stays_finite(name: str) -> None:
    tr = simulate(builtin(name))
    assert np.isfinite(tr.values).all()
    assert tr.time_s[-1] == pytest.approx(builtin(name).duration_s)


@pytest.mark.parametrize(
    ("change", "field"),
    [
        (lambda d: d.update(unknown=1), "unknown"),
        (lambda d: d.update(dt_s="0.01"), "dt_s"),
        (lambda d: d.update(dt_s=-1), "dt_s"),
        (lambda d: d.update(duration_s=0), "duration_s"),
        (lambda d: d.update(dt_s=1000), "dt_s"),
        (lambda d: d.update(model="steam_engine"), "model"),
        (lambda d: d["params"].update(ta1=-3), "ta1"),
        (lambda d: d["params"].update(zeta=1), "zeta"),
        (lambda d: d["initial"].update(x1=1), "initial.x1"),
        (lambda d: d["inputs"].pop("mu_g"), "inputs.mu_g"),
        (lambda d: d["inputs"].update(u9={"kind": "constant", "value": 1}), "inputs.u9"),
        (lambda d: d["inputs"]["mu_p"].update(end_s=100), "end_s"),
        (lambda d: d["inputs"]["mu_p"].update(start_s=900), "inputs.mu_p"),
        (lambda d: d["inputs"]["mu_g"].update(limits=[1, 0]), "limits"),
        (lambda d: d["inputs"]["mu_g"].update(measured="phi_q"), "measured"),
        (lambda d: d["inputs"]["mu_g"].update(kind="bang_bang"), "kind"),
        (lambda d: d["inputs"]["mu_v"].update(kp=math.nan), "kp"),
        (lambda d: d["inputs"]["mu_v"].update(ki=math.inf), "ki"),
        (lambda d: d.update(dt_s=0.03), "whole number of dt_s"),
        (lambda d: d.update(output_dt_s=0.025), "output_dt_s"),
        (lambda d: d.update(output_dt_s=1000.0), "output_dt_s"),
        (lambda d: d.update(name=".."), "name"),
        (lambda d: d["inputs"]["mu_p"].update(amplitude=1e308), "inputs.mu_p"),
        (lambda d: d["inputs"]["mu_p"].update(base=-0.5), "inputs.mu_p"),
        (lambda d: d["inputs"]["mu_g"].update(limits=[0, 2]), "inputs.mu_g.limits"),
        (lambda d: d["initial"].update(phi_k=1e9), "initial.phi_k"),
        (lambda d: d["params"].update(ta1=1e-300), "params.ta1"),
        (lambda d: d["inputs"].update(mu_p={"kind": "pid", "setpoint": 1, "kp": 1}), "mu_p"),
        (
            lambda d: d["inputs"].update(
                mu_p={"kind": "table", "times_s": [0, 2, 1], "values": [0, 1, 0]}
            ),
            "times_s",
        ),
        (
            lambda d: d["inputs"].update(mu_p={"kind": "table", "times_s": [0, 1], "values": [0]}),
            "times_s",
        ),
    ],
)
def test_bad_documents_get_an_error_that_names_the_field(change: Any, field: str) -> None:
    doc = scenario_doc("paper", params={})
    change(doc)
    with pytest.raises(ScenarioError, match=field.replace(".", r"\.")):
        parse_scenario(doc)


def test_schedules_sample_as_specified() -> None:
    t = np.arange(0, 10.01, 0.5)
    table = Table(kind="table", times_s=[0, 4, 8], values=[0, 1, 0], interpolation="previous")
    v = evaluate_schedule(table, t, 0.5)
    assert v[t == 3.5][0] == 0 and v[t == 4][0] == 1 and v[t == 9][0] == 0


json_values = st.recursive(
    st.none() | st.booleans() | st.integers(-1000, 1000) | st.floats() | st.text(max_size=8),
    lambda inner: (
        st.lists(inner, max_size=3) | st.dictionaries(st.text(max_size=8), inner, max_size=3)
    ),
    max_leaves=8,
)


def _paths(doc: Any, prefix: tuple[Any, ...] = ()) -> list[tuple[Any, ...]]:
    out = [prefix]
    if isinstance(doc, dict):
        for k, v in doc.items():
            out += _paths(v, (*prefix, k))
    return out


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(data=st.data())
def test_random_mutations_give_a_scenario_error_or_a_valid_scenario_never_a_traceback(
    data: st.DataObject,
) -> None:
    doc = scenario_doc(data.draw(st.sampled_from(sorted(builtin_names()))))
    path = data.draw(st.sampled_from(_paths(doc)[1:]))
    target = doc
    for key in path[:-1]:
        target = target[key]
    action = data.draw(st.sampled_from(["delete", "replace", "add"]))
    if action == "delete":
        del target[path[-1]]
    elif action == "replace":
        target[path[-1]] = data.draw(json_values)
    elif isinstance(target, dict):
        target[data.draw(st.text(min_size=1, max_size=8))] = data.draw(json_values)
    try:
        s = parse_scenario(doc)
    except ScenarioError as err:
        assert str(err) and "\n" not in str(err)
        return
    # whatever validated must run: shorten it so the property test stays quick
    short = s.model_copy(update={"duration_s": min(s.duration_s, 30.0), "dt_s": max(s.dt_s, 0.05)})
    simulate(short, engine="numpy")


@settings(max_examples=40, deadline=None)
@given(
    steps=st.integers(5, 4000),
    dt=st.sampled_from([0.01, 0.05, 0.2, 0.03]),
    level=st.floats(0, 1),
    kp=st.floats(0, 10),
    ki=st.floats(0, 1),
)
def test_random_valid_scenarios_run(
    steps: int, dt: float, level: float, kp: float, ki: float
) -> None:
    duration = steps * dt
    doc = {
        "name": "random",
        "model": "seed",
        "duration_s": duration,
        "dt_s": dt,
        "inputs": {
            "mu_p": {"kind": "ramp", "start_s": 0, "end_s": duration, "from": 0, "to": level},
            "mu_g": {"kind": "pid", "setpoint": 1.0, "kp": kp, "ki": ki},
            "mu_v": {"kind": "pid", "setpoint": 1.0, "kp": kp, "ki": ki},
        },
    }
    s = parse_scenario(json.loads(json.dumps(doc)))
    tr = simulate(s)
    assert np.isfinite(tr.values).all()


def test_a_diverging_run_is_a_named_error_not_nan_rows() -> None:
    doc = scenario_doc("steam_valve_open_loop", duration_s=2000.0)
    doc["inputs"] = {
        "u1": {"kind": "constant", "value": 0.0},
        "u2": {"kind": "constant", "value": 1.0},
        "u3": {"kind": "constant", "value": 1.0},
    }
    with pytest.raises(SimulationError, match=r"diverged: x1 is not finite at t = \d"):
        simulate(parse_scenario(doc))


def test_per_boiler_parameters_are_validated_each() -> None:
    s = builtin("paper")
    with pytest.raises(ValueError, match=r"params\[boiler 1\]\.ta1"):
        simulate(s, batch=2, params={"ta1": np.array([30.0, -1.0])})
    with pytest.raises(ValueError, match=r"params\[boiler 1\]\.ta1"):
        simulate(s, batch=2, params={"ta1": np.array([30.0, np.nan])})
    with pytest.raises(ValueError, match=r"params\.ta1: expected one number or 2"):
        simulate(s, batch=2, params={"ta1": np.array([30.0, 20.0, 10.0])})


def test_a_built_in_name_wins_over_a_folder_of_that_name(tmp_path: Path, monkeypatch: Any) -> None:
    (tmp_path / "paper").mkdir()
    monkeypatch.chdir(tmp_path)
    assert resolve("paper").name == "paper"
