"""The alarm core: definitions as data, the ISA-18.2 lifecycle (properties with
Hypothesis), deadband and delays against chattering, operator commands, first-out,
restore, and the alarm-performance figures."""

from __future__ import annotations

import json
from importlib import resources
from typing import Any

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from services.bus.schemas import ALARM_STATES
from twin_core.twin import alarms as al
from twin_core.twin.diagnostics import CONDITIONS
from twin_core.twin.step import CONDITIONS as ALL_CONDITIONS
from twin_core.twin.step import SYSTEM_CONDITIONS


def one_alarm(**kw: Any) -> al.AlarmSet:
    body = {
        "tag": "LAL",
        "kind": "process",
        "signal": "level",
        "comparison": "<",
        "setpoint": -100.0,
        "priority": "high",
        "message": "low level {value:.0f} mm (limit {limit:.0f})",
    }
    body.update(kw)
    return al.parse_alarm_set({"model": "test", "alarms": [body]})


def two_alarms() -> al.AlarmSet:
    return al.parse_alarm_set(
        {
            "model": "test",
            "first_out_window_s": 30,
            "alarms": [
                {
                    "tag": "LAL",
                    "kind": "process",
                    "signal": "level",
                    "comparison": "<",
                    "setpoint": -100,
                    "priority": "medium",
                    "message": "low",
                    "suppress_when_secured": True,
                },
                {
                    "tag": "PAL",
                    "kind": "process",
                    "signal": "pressure",
                    "comparison": "<",
                    "setpoint": 10,
                    "priority": "high",
                    "message": "low pressure",
                },
            ],
        }
    )


def step(
    table: al.AlarmTable,
    bank: al.AlarmBank,
    values: list[list[float]],
    t: float,
    secured: list[bool] | None = None,
) -> tuple[al.AlarmBank, list[al.Transition]]:
    sec = None if secured is None else np.array(secured)
    return al.evaluate(table, bank, np.array(values, dtype=float), t, sec)


def states(bank: al.AlarmBank) -> list[list[str]]:
    return [[al.STATES[c] for c in row] for row in bank.published()]


# -- definitions ------------------------------------------------------------------------


@pytest.mark.parametrize("model", ["seed", "bell_astrom"])
def test_the_builtin_definitions_load_and_read_only_what_diagnostics_produce(model: str) -> None:
    s = al.builtin_alarm_set(model)
    assert len(s.defs) > 40
    assert set(s.signals) <= set(CONDITIONS) | set(SYSTEM_CONDITIONS)
    # the system's (COMM_LOSS, JOURNAL_FAULT) read only what the shell watches
    system = {d.signal for d in s.defs if d.kind == "system"}
    assert system <= set(SYSTEM_CONDITIONS)
    # and every condition outside the diagnostics is read (FEED_JUMPS, a sensor alarm,
    # reads the aligner's count of jumping streams)
    assert {d.signal for d in s.defs if d.signal in SYSTEM_CONDITIONS} == set(SYSTEM_CONDITIONS)
    kinds = {d.kind for d in s.defs}
    assert kinds == {"process", "predictive", "sensor", "diagnostic", "system"}
    for tag in ("LAL_A", "LALL_A", "LAL_B", "LALL_B", "LAL_EST", "LALL_EST", "LAH", "LAHH"):
        assert tag in s.tags
    for d in s.defs:
        assert "{" not in d.text(1.0, 2.0)  # every template fills in
    assert al.alarm_table(s, 3, ALL_CONDITIONS).setpoint.shape == (3, len(s.defs))


def test_the_schema_states_are_the_cores() -> None:
    assert al.STATES == ALARM_STATES


@pytest.mark.parametrize(
    ("change", "field"),
    [
        ({"comparison": "=="}, "comparison"),
        ({"priority": "urgent"}, "priority"),
        ({"deadband": -1.0}, "deadband"),
        ({"colour": "red"}, "colour"),
        ({"message": "{nope}"}, "alarms.0"),
        ({"tag": "has space"}, "tag"),
        ({"message": "{why}", "evidence": {"because": "x"}}, "alarms.0"),
        ({"evidence": {"value": "x"}}, "alarms.0"),
        ({"evidence": {"not a name": "x"}}, "alarms.0"),
    ],
)
def test_a_bad_definition_is_an_error_naming_its_field(change: dict[str, Any], field: str) -> None:
    with pytest.raises(al.AlarmError) as err:
        one_alarm(**change)
    assert field in str(err.value)


def test_duplicate_tags_and_unknown_family_set_points_are_refused() -> None:
    base = json.loads(resources.files("twin_core").joinpath("data/alarms/seed.json").read_text())
    base["alarms"].append(base["alarms"][0])
    with pytest.raises(al.AlarmError, match="defined twice"):
        al.parse_alarm_set(base)
    fam = {"for_each": {"a": "A"}, "setpoints": {"b": 1.0}, "alarm": {}}
    with pytest.raises(al.AlarmError, match="not in for_each"):
        al.parse_alarm_set({"model": "m", "alarms": [], "families": [fam]})


@pytest.mark.parametrize("model", ["seed", "bell_astrom"])
def test_a_predictive_alarm_no_longer_forecast_says_so_not_a_question_mark(model: str) -> None:
    defs = {d.tag: d for d in al.builtin_alarm_set(model).defs}
    d = defs["PRED_PAL"]
    assert d.text(42.0, 120.0) == (
        "Low steam pressure expected in 42 s if nothing changes (forecast of the twin)"
    )
    for unknown in (None, float("inf"), float("nan")):
        text = d.text(unknown, 120.0)
        assert "?" not in text and text.startswith("Low steam pressure no longer expected")
    # an alarm without one keeps the question mark where its value is unknown
    assert "?" in defs["PAL"].text(None, 5.0) or "{value" not in defs["PAL"].message


def test_a_message_shows_its_evidence_at_the_change_and_in_lists() -> None:
    """An alarm's message shows the other condition values its ``evidence`` names, as they
    were at the evaluation: in the transition, in a list of states, and "?" unknown."""
    s = one_alarm(
        message="low level {value:.0f} mm, feed {feed:.0f} %, steam {steam:.1f}",
        evidence={"feed": "feed_pct", "steam": "steam_t_h"},
    )
    assert s.signals == ("level", "feed_pct", "steam_t_h")
    table = al.alarm_table(s, 2, ("steam_t_h", "level", "feed_pct"))
    bank = al.initial_bank(table)
    bank, trs = step(table, bank, [[12.5, -120.0, 40.0], [float("nan"), -50.0, 3.0]], 1.0)
    assert [(t.boiler, t.message) for t in trs] == [(0, "low level -120 mm, feed 40 %, steam 12.5")]
    bank, trs = step(table, bank, [[12.5, -90.0, 41.0], [float("nan"), -130.0, 3.0]], 2.0)
    by = {t.boiler: t.message for t in trs}
    assert by == {
        0: "low level -90 mm, feed 41 %, steam 12.5",
        1: "low level -130 mm, feed 3 %, steam ?",
    }
    assert al.statuses(table, bank, 1)[0].message == by[1]
    # an alarm set whose messages show a value the table lacks is refused, naming it
    with pytest.raises(al.AlarmError, match="steam_t_h"):
        al.alarm_table(s, 1, ("level", "feed_pct"))


def test_limits_are_overridable_per_boiler() -> None:
    table = al.alarm_table(one_alarm(), 2, overrides={1: {"LAL": {"setpoint": -50.0}}})
    bank = al.initial_bank(table)
    bank, trs = step(table, bank, [[-70.0], [-70.0]], 1.0)
    assert states(bank) == [["normal"], ["unack"]]
    assert trs[0].boiler == 1 and trs[0].limit == -50.0
    assert trs[0].message == "low level -70 mm (limit -50)"
    with pytest.raises(al.AlarmError, match=r"overrides\.0\.LAL\.colour"):
        al.alarm_table(one_alarm(), 2, overrides={0: {"LAL": {"colour": 1.0}}})
    with pytest.raises(al.AlarmError, match="no alarm"):
        al.alarm_table(one_alarm(), 2, overrides={0: {"NOPE": {"setpoint": 1.0}}})


# -- the lifecycle ----------------------------------------------------------------------


def test_active_ack_clear_and_returned_unacknowledged() -> None:
    table = al.alarm_table(one_alarm(), 1)
    bank = al.initial_bank(table)
    bank, trs = step(table, bank, [[-120.0]], 1.0)
    assert [(t.previous, t.state, t.cause) for t in trs] == [("normal", "unack", "condition")]
    assert trs[0].is_activation and trs[0].first_out
    bank, tr = al.command(table, bank, 0, "LAL", "ack", "c.engineer", 2.0, comment="seen")
    assert (tr.previous, tr.state, tr.user, tr.comment) == ("unack", "acked", "c.engineer", "seen")
    bank, trs = step(table, bank, [[-90.0]], 3.0)
    assert [(t.previous, t.state) for t in trs] == [("acked", "normal")]
    # unacknowledged, it returns to normal as rtn_unack, and comes back as unack
    bank, _ = step(table, bank, [[-120.0]], 4.0)
    bank, trs = step(table, bank, [[-90.0]], 5.0)
    assert trs[0].state == "rtn_unack"
    bank, trs = step(table, bank, [[-130.0]], 6.0)
    assert (trs[0].previous, trs[0].state) == ("rtn_unack", "unack") and trs[0].is_activation
    bank, _ = step(table, bank, [[-90.0]], 7.0)
    bank, tr = al.command(table, bank, 0, "LAL", "ack", "c.engineer", 8.0)
    assert (tr.previous, tr.state) == ("rtn_unack", "normal")


def test_deadband_and_delays() -> None:
    table = al.alarm_table(one_alarm(deadband=10.0, on_delay_s=2.0, off_delay_s=3.0), 1)
    bank = al.initial_bank(table)
    bank, trs = step(table, bank, [[-101.0]], 0.0)
    bank, trs2 = step(table, bank, [[-99.0]], 1.0)  # back before the on-delay: nothing
    bank, trs3 = step(table, bank, [[-101.0]], 1.5)
    bank, trs4 = step(table, bank, [[-101.0]], 3.4)
    assert trs == trs2 == trs3 == trs4 == []
    bank, trs = step(table, bank, [[-101.0]], 3.5)
    assert trs[0].state == "unack"
    # inside the deadband it stays active; past it, only after the off-delay
    bank, trs = step(table, bank, [[-95.0]], 10.0)
    bank, trs2 = step(table, bank, [[-89.0]], 11.0)
    bank, trs3 = step(table, bank, [[-89.0]], 13.9)
    assert trs == trs2 == trs3 == []
    bank, trs = step(table, bank, [[-89.0]], 14.0)
    assert trs[0].state == "rtn_unack"


def test_a_nan_value_keeps_the_state() -> None:
    table = al.alarm_table(one_alarm(), 1)
    bank, _ = step(table, al.initial_bank(table), [[-120.0]], 1.0)
    bank, trs = step(table, bank, [[float("nan")]], 2.0)
    assert trs == [] and states(bank) == [["unack"]]
    assert trs == [] and "?" not in bank.operators


def test_shelving_expires_and_re_annunciates_an_active_alarm() -> None:
    table = al.alarm_table(one_alarm(), 1)
    bank, _ = step(table, al.initial_bank(table), [[-120.0]], 1.0)
    with pytest.raises(al.AlarmError, match="comment"):
        al.command(table, bank, 0, "LAL", "shelve", "op", 2.0, shelve_s=60.0)
    with pytest.raises(al.AlarmError, match="shelve_s"):
        al.command(table, bank, 0, "LAL", "shelve", "op", 2.0, comment="x", shelve_s=1e9)
    bank, tr = al.command(
        table, bank, 0, "LAL", "shelve", "op", 2.0, comment="known", shelve_s=60.0
    )
    assert (tr.previous, tr.state, tr.shelved_until_s) == ("unack", "shelved", 62.0)
    bank, tr = al.command(table, bank, 0, "LAL", "shelve", "op", 3.0, comment="more", shelve_s=60.0)
    assert (tr.previous, tr.state, tr.shelved_until_s) == ("shelved", "shelved", 63.0)
    bank, trs = step(table, bank, [[-120.0]], 30.0)
    assert trs == []
    bank, trs = step(table, bank, [[-120.0]], 63.0)
    assert [(t.previous, t.state, t.cause) for t in trs] == [("shelved", "unack", "shelve_expired")]
    # unshelving a cleared alarm brings it back to normal
    bank, _ = al.command(table, bank, 0, "LAL", "shelve", "op", 64.0, comment="x", shelve_s=60.0)
    bank, _ = step(table, bank, [[0.0]], 65.0)
    bank, tr = al.command(table, bank, 0, "LAL", "unshelve", "op", 66.0)
    assert (tr.previous, tr.state) == ("shelved", "normal")


def test_suppression_by_design_while_secured() -> None:
    table = al.alarm_table(two_alarms(), 1)
    bank, trs = step(table, al.initial_bank(table), [[-200.0, 5.0]], 1.0, secured=[True])
    assert states(bank) == [["suppressed", "unack"]]
    assert {(t.alarm, t.state, t.cause) for t in trs} == {
        ("LAL", "suppressed", "suppress"),
        ("PAL", "unack", "condition"),
    }
    with pytest.raises(al.AlarmError, match="nothing to acknowledge"):
        al.command(table, bank, 0, "LAL", "ack", "op", 2.0)
    bank, trs = step(table, bank, [[-200.0, 5.0]], 3.0, secured=[False])
    assert [(t.alarm, t.previous, t.state, t.cause) for t in trs] == [
        ("LAL", "suppressed", "unack", "unsuppress")
    ]


def _predicted_and_limit() -> al.AlarmSet:
    body = {"kind": "process", "comparison": "<", "priority": "high", "message": "m"}
    return al.parse_alarm_set(
        {
            "model": "test",
            "alarms": [
                {**body, "tag": "PAL", "signal": "pressure", "setpoint": 10},
                {**body, "tag": "PRED_PAL", "signal": "pal_s", "comparison": "<=",
                 "setpoint": 120, "suppressed_by": ["PAL"]},
            ],
        }
    )  # fmt: skip


def test_a_prediction_is_suppressed_while_its_limit_alarm_is_active() -> None:
    """PRED_PAL ("PAL expected in 0 s") says nothing once PAL itself is active: suppressed
    by design while it is (two boilers: only boiler 0's pressure is below the limit)."""
    table = al.alarm_table(_predicted_and_limit(), 2)
    bank, _ = step(table, al.initial_bank(table), [[12.0, 60.0], [12.0, 60.0]], 1.0)
    assert states(bank) == [["normal", "unack"], ["normal", "unack"]]
    bank, trs = step(table, bank, [[9.0, 0.0], [12.0, 30.0]], 2.0)
    assert states(bank) == [["unack", "suppressed"], ["normal", "unack"]]
    assert ("PRED_PAL", "suppressed", "suppress") in {(t.alarm, t.state, t.cause) for t in trs}
    bank, trs = step(table, bank, [[12.0, 200.0], [12.0, 200.0]], 3.0)  # recovered
    assert states(bank)[0] == ["rtn_unack", "normal"]
    assert [(t.alarm, t.cause) for t in trs if t.boiler == 0 and t.alarm == "PRED_PAL"] == [
        ("PRED_PAL", "unsuppress")
    ]


def test_suppressed_by_names_another_alarm_of_the_set() -> None:
    doc = {"tag": "PRED_PAL", "signal": "s", "comparison": "<", "setpoint": 1.0}
    doc |= {"priority": "high", "kind": "process", "message": "m", "suppressed_by": ["PAL"]}
    with pytest.raises(al.AlarmError, match=r"PRED_PAL\.suppressed_by.*'PAL'"):
        al.parse_alarm_set({"model": "test", "alarms": [doc]})


def test_out_of_service_and_back() -> None:
    table = al.alarm_table(one_alarm(), 1)
    bank = al.initial_bank(table)
    with pytest.raises(al.AlarmError, match="comment"):
        al.command(table, bank, 0, "LAL", "remove_from_service", "tech", 1.0)
    bank, tr = al.command(table, bank, 0, "LAL", "remove_from_service", "tech", 1.0, comment="LT")
    assert tr.state == "out_of_service"
    bank, trs = step(table, bank, [[-300.0]], 2.0)
    assert trs == []
    with pytest.raises(al.AlarmError, match="out of service cannot be shelved"):
        al.command(table, bank, 0, "LAL", "shelve", "op", 3.0, comment="x", shelve_s=10.0)
    bank, tr = al.command(table, bank, 0, "LAL", "return_to_service", "tech", 4.0)
    assert (tr.previous, tr.state) == ("out_of_service", "unack")


@pytest.mark.parametrize(
    ("args", "match"),
    [
        ((0, "LAL", "ack", "op"), "nothing to acknowledge"),
        ((0, "LAL", "ack", " "), "named user"),
        ((0, "LAL", "dance", "op"), "unknown action"),
        ((0, "NOPE", "ack", "op"), "no alarm"),
        ((5, "LAL", "ack", "op"), "no boiler"),
        ((0, "LAL", "unshelve", "op"), "not shelved"),
        ((0, "LAL", "return_to_service", "op"), "not out of service"),
    ],
)
def test_a_refused_command_names_the_field(args: tuple[Any, ...], match: str) -> None:
    table = al.alarm_table(one_alarm(), 1)
    with pytest.raises(al.AlarmError, match=match):
        al.command(table, al.initial_bank(table), *args, t_s=1.0)


def test_first_out_marks_the_first_alarm_of_an_upset() -> None:
    table = al.alarm_table(two_alarms(), 2)
    bank = al.initial_bank(table)
    # boiler 0: both at once, the higher priority is first-out; boiler 1: LAL first
    bank, trs = step(table, bank, [[-200.0, 5.0], [-200.0, 20.0]], 1.0)
    first = {(t.boiler, t.alarm) for t in trs if t.first_out}
    assert first == {(0, "PAL"), (1, "LAL")}
    bank, trs = step(table, bank, [[-200.0, 5.0], [-200.0, 5.0]], 10.0)
    assert [(t.boiler, t.alarm, t.first_out) for t in trs] == [(1, "PAL", False)]
    # once every alarm has cleared and the window has passed, a new upset has its own
    bank, _ = step(table, bank, [[0.0, 20.0], [0.0, 20.0]], 20.0)
    for i in range(2):
        for tag in ("LAL", "PAL"):
            bank, _ = al.command(table, bank, i, tag, "ack", "op", 21.0)
    assert not bank.first_out.any()
    bank, trs = step(table, bank, [[0.0, 5.0], [0.0, 20.0]], 100.0)
    assert [(t.alarm, t.first_out) for t in trs] == [("PAL", True)]


def test_statuses_and_restore_round_trip() -> None:
    table = al.alarm_table(two_alarms(), 2)
    bank = al.initial_bank(table)
    bank, _ = step(table, bank, [[-200.0, 5.0], [0.0, 5.0]], 1.0)
    bank, _ = al.command(table, bank, 0, "PAL", "ack", "c.engineer", 2.0, comment="ok")
    bank, _ = al.command(table, bank, 1, "LAL", "shelve", "op", 3.0, comment="x", shelve_s=99.0)
    rows = [
        al.Restored(
            s.boiler,
            s.alarm,
            s.state,
            s.since_s,
            s.first_out,
            s.shelved_until_s,
            s.acked_by,
            s.comment,
            "ack" if s.acked_by else None,
        )
        for i in range(2)
        for s in al.statuses(table, bank, i)
    ]
    back = al.restore(table, rows)

    def key(b: al.AlarmBank) -> list[tuple[Any, ...]]:
        return [
            (
                s.boiler,
                s.alarm,
                s.state,
                s.since_s,
                s.active,
                s.first_out,
                s.shelved_until_s,
                s.acked_by,
            )
            for i in range(2)
            for s in al.statuses(table, b, i)
        ]

    assert key(back) == key(bank)
    first = al.statuses(table, bank, 0)
    assert [s.alarm for s in first] == ["PAL", "LAL"]  # highest priority first
    assert first[0].acked_by == "c.engineer" and first[0].state == "acked"


# -- properties -------------------------------------------------------------------------

commands = st.tuples(
    st.integers(0, 1),
    st.sampled_from(["LAL", "PAL"]),
    st.sampled_from(al.ACTIONS),
    st.sampled_from([None, "why"]),
    st.sampled_from([None, 5.0, 50.0]),
)
ticks = st.tuples(
    st.lists(st.sampled_from([-300.0, -95.0, -105.0, 0.0, float("nan")]), min_size=2, max_size=2),
    st.lists(st.sampled_from([5.0, 9.9, 10.1, 20.0, float("nan")]), min_size=2, max_size=2),
    st.lists(st.booleans(), min_size=2, max_size=2),
    st.floats(0.05, 20.0),
    st.lists(commands, max_size=2),
)


def check_invariants(bank: al.AlarmBank) -> None:
    pub = bank.published()
    assert np.isin(pub, np.arange(len(al.STATES))).all()
    hidden = bank.shelved | bank.out_of_service | bank.suppressed
    assert (bank.state[hidden] == al.NORMAL).all()
    # unack and acked mean an active condition; rtn_unack a cleared one
    assert bank.active[(bank.state == al.UNACK) | (bank.state == al.ACKED)].all()
    assert not bank.active[bank.state == al.RTN_UNACK].any()
    assert not (bank.first_out & (bank.state == al.NORMAL) & ~hidden).any()


@settings(max_examples=150, deadline=None)
@given(st.lists(ticks, min_size=1, max_size=25), st.sampled_from([0.0, 2.0]))
def test_no_sequence_of_conditions_and_commands_reaches_an_undefined_state(
    seq: list[Any], delay: float
) -> None:
    alarms = two_alarms()
    defs = tuple(d.model_copy(update={"on_delay_s": delay, "deadband": 3.0}) for d in alarms.defs)
    table = al.alarm_table(al.AlarmSet("test", defs, 30.0), 2)
    bank = al.initial_bank(table)
    t = 0.0
    for level, pressure, secured, dt, cmds in seq:
        t += dt
        before = bank.published()
        bank, trs = al.evaluate(table, bank, np.array([level, pressure]).T, t, np.array(secured))
        changed = np.argwhere(before != bank.published())
        assert {(int(i), table.alarms.tags[j]) for i, j in changed} == {
            (tr.boiler, tr.alarm) for tr in trs
        }
        for tr in trs:
            assert tr.state in al.STATES and tr.previous in al.STATES and tr.state != tr.previous
        check_invariants(bank)
        for i, tag, action, comment, shelve_s in cmds:
            try:
                bank, tr = al.command(table, bank, i, tag, action, "op", t, comment, shelve_s)
            except al.AlarmError:
                continue
            assert tr.state in al.STATES
            check_invariants(bank)


@settings(max_examples=3, deadline=None)
@given(st.integers(0, 2**31 - 1), st.sampled_from(["<", ">"]))
def test_deadband_and_delays_stop_chattering_at_the_limit(seed: int, comparison: str) -> None:
    """A noisy signal sitting on the set point, on 8 boilers at once: raw, it chatters;
    with a deadband of 3σ and 1 s delays it activates at most once in 3 minutes."""
    rng = np.random.default_rng(seed)
    sigma, n, b = 2.0, 1800, 8  # 10 Hz for 3 minutes
    values = -100.0 + sigma * rng.standard_normal((n, b, 1))
    results = []
    for deadband, delay in ((0.0, 0.0), (3 * sigma, 1.0)):
        alarm = one_alarm(
            comparison=comparison, deadband=deadband, on_delay_s=delay, off_delay_s=delay
        )
        table = al.alarm_table(alarm, b)
        bank = al.initial_bank(table)
        times: list[list[float]] = [[] for _ in range(b)]
        for k in range(n):
            bank, trs = al.evaluate(table, bank, values[k], 0.1 * k)
            for tr in trs:
                if tr.is_activation:
                    times[tr.boiler].append(tr.t_s)
        perf = [al.performance(t, ["LAL"] * len(t), 0.0, 180.0) for t in times]
        results.append(([len(t) for t in times], [p.chattering for p in perf]))
    (raw_n, raw_chatter), (kept_n, kept_chatter) = results
    assert min(raw_n) > 50 and all(c and c[0][1] >= 3 for c in raw_chatter)
    assert max(kept_n) <= 1 and all(c == () for c in kept_chatter)


def test_a_batch_evaluates_as_its_boilers_do_alone() -> None:
    rng = np.random.default_rng(3)
    table = al.alarm_table(two_alarms(), 4)
    singles = [al.alarm_table(two_alarms(), 1) for _ in range(4)]
    bank = al.initial_bank(table)
    alone = [al.initial_bank(s) for s in singles]
    for k in range(200):
        v = np.stack([rng.normal(-100, 20, 4), rng.normal(10, 2, 4)], axis=1)
        sec = rng.random(4) < 0.1
        bank, trs = al.evaluate(table, bank, v, float(k), sec)
        for i in range(4):
            alone[i], tri = al.evaluate(
                singles[i], alone[i], v[i : i + 1], float(k), sec[i : i + 1]
            )
            assert [(t.alarm, t.state) for t in trs if t.boiler == i] == [
                (t.alarm, t.state) for t in tri
            ]
            np.testing.assert_array_equal(bank.published()[i], alone[i].published()[0])


# -- performance ------------------------------------------------------------------------


def test_performance_figures() -> None:
    # a flood of 12 in 5 minutes, a chattering alarm, one stale alarm
    times = [100.0 + 25.0 * k for k in range(12)] + [5000.0, 5010.0, 5020.0, 9000.0]
    sources = [f"A{k % 4}" for k in range(12)] + ["CH", "CH", "CH", "A0"]
    p = al.performance(times, sources, 0.0, 3 * 86400.0, [("OLD", 0.0), ("NEW", 3 * 86400.0 - 5)])
    assert p.activations == 16
    assert p.rate_per_10min == pytest.approx(16 / (3 * 86400 / 600))
    assert p.peak_per_10min == 12
    assert [(f.start_s, f.end_s, f.activations) for f in p.floods] == [(100.0, 375.0, 12)]
    assert p.chattering == (("CH", 3),)
    assert p.stale == (("OLD", 0.0),)
    assert p.most_frequent[0] == ("A0", 4, 0.25)
    empty = al.performance([], [], 0.0, 600.0)
    assert (empty.activations, empty.peak_per_10min, empty.floods) == (0, 0, ())
    with pytest.raises(al.AlarmError, match="window"):
        al.performance([], [], 10.0, 0.0)


def test_every_action_has_its_handler_and_every_exported_name_resolves() -> None:
    """The package's parts behind ``al``: each operator action is handled, and every name
    of ``al.__all__`` is importable from it."""
    from twin_core.twin.alarms import commands

    assert tuple(commands._ACTIONS) == al.ACTIONS
    for name in al.__all__:
        assert getattr(al, name) is not None, name
